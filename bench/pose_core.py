"""
Pose core benchmark: accuracy vs the Cramér-Rao bound, n = 5, outliers, model focal, speed.

Every figure is a ratio measured in the same run. Writes bench_out/pose_core.json.
"""

import argparse
import os
import sys
import time

from bench.figures import write_figures
import cv2
import numpy as np

from uncal_localizer import solve_pose
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.refine import refine
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SIZE = (640, 480)
FREE = make_camera_model('free')


def _swap_ids(rng, pixels, share=0.3):
    wrong = rng.choice(len(pixels), int(round(share * len(pixels))), replace=False)
    out = pixels.copy()
    out[wrong] = pixels[np.roll(wrong, 1)]
    return out


def accuracy(scenes: int, seed: int) -> dict:
    """Return RMS camera-centre error / RMS CRB and / RMS ML-from-truth error per setting."""
    out = {}
    for n in (8, 12, 30):
        for sigma in (0.5, 1.0, 2.0):
            rng = np.random.default_rng([seed, n, int(10 * sigma)])
            err2, ml2, crb2, failures = [], [], [], 0
            for i in range(scenes):
                scene = random_scene(rng, n)
                pixels = scene.noisy_pixels(rng, sigma)
                truth = scene.truth.camera_position
                crb2.append(cramer_rao_bound(scene.truth, scene.points_world, sigma)
                            .position_rms ** 2)
                ml = refine(scene.points_world, pixels, scene.truth, FREE, tolerance=1e-8)
                ml2.append(np.sum((ml.candidate.camera_position - truth) ** 2))
                try:
                    est = solve_pose(scene.points_world, pixels, image_size=SIZE, rng=i)
                    err2.append(np.sum((est.camera_position - truth) ** 2))
                except ValueError:
                    failures += 1
                    err2.append(np.nan)
            e = np.sqrt(np.nanmean(err2))
            out[f'n={n},sigma={sigma}'] = {
                'rms_error_m': float(e), 'rms_crb_m': float(np.sqrt(np.mean(crb2))),
                'rms_ml_from_truth_m': float(np.sqrt(np.mean(ml2))),
                'error_over_crb': float(e / np.sqrt(np.mean(crb2))),
                'error_over_ml_from_truth': float(e / np.sqrt(np.mean(ml2))),
                'refusals': failures}
    return out


def minimal(scenes: int, seed: int) -> dict:
    """Return the n = 5 noise-free rates: truth among candidates, truth ranked first."""
    rng = np.random.default_rng([seed, 5])
    found = first = 0
    for _ in range(scenes):
        scene = random_scene(rng, 5)
        est = solve_pose(scene.points_world, scene.pixels, image_size=SIZE)
        errors = [np.linalg.norm(e.camera_position - scene.truth.camera_position)
                  for e in (est,) + est.alternatives]
        found += min(errors) < 1e-6
        first += errors[0] < 1e-6
    return {'scenes': scenes, 'truth_among_candidates': found / scenes,
            'first_choice_rate': first / scenes}


def outliers(scenes: int, seed: int) -> dict:
    """Return the gross-error rate (> 10x CRB) with 30 % wrong ids, n = 30, sigma = 1."""
    rng = np.random.default_rng([seed, 30, 3])
    gross = 0
    ratios = []
    for i in range(scenes):
        scene = random_scene(rng, 30)
        pixels = _swap_ids(rng, scene.noisy_pixels(rng, 1.0))
        bound = cramer_rao_bound(scene.truth, scene.points_world, 1.0).position_rms
        try:
            est = solve_pose(scene.points_world, pixels, image_size=SIZE, rng=i)
            ratio = np.linalg.norm(est.camera_position - scene.truth.camera_position) / bound
        except ValueError:
            ratio = np.inf
        ratios.append(ratio)
        gross += ratio > 10.0
    return {'scenes': scenes, 'gross_error_rate': gross / scenes,
            'median_error_over_crb': float(np.median(ratios))}


def focal_model(scenes: int, seed: int, repeats: int) -> dict:
    """
    Return model focal on non-planar box scenes: MAP (principal point under its prior) / held.

    Two truths: the standard camera (principal point 14 px off the centre, aspect 1.026)
    and a centred, square one (where holding the point is the oracle). Figures per
    setting: RMS camera-centre error of the MAP fit over that of the held fit, the NEES
    means of both, and the median warm (from the truth) and cold solve times over the held.
    """
    out = {}
    truths = {'standard': SceneConfig(), 'centred': SceneConfig(
        intrinsics=Intrinsics(800.0, 800.0, 320.0, 240.0))}
    for label, config in truths.items():
        for n in (8, 12, 30):
            for sigma in (0.5, 1.0):
                rng = np.random.default_rng([seed, n, int(10 * sigma), len(label)])
                errors = {True: [], False: []}
                nees = {True: [], False: []}
                times = {(h, w): [] for h in (True, False) for w in (True, False)}
                for i in range(scenes):
                    scene = random_scene(rng, n, config)
                    pixels = scene.noisy_pixels(rng, sigma)
                    truth = scene.truth.camera_position
                    for held in (True, False):
                        try:
                            est = solve_pose(scene.points_world, pixels, model='focal',
                                             image_size=SIZE, rng=i, hold_principal_point=held)
                        except ValueError:
                            continue
                        d = est.camera_position - truth
                        errors[held].append(d @ d)
                        nees[held].append(d @ np.linalg.solve(est.covariance[:3, :3], d))
                        if i < 10 and repeats:
                            for warm in (True, False):
                                times[held, warm].append(_median_ms(
                                    lambda: solve_pose(scene.points_world, pixels,
                                                       model='focal', image_size=SIZE, rng=i,
                                                       prior=scene.truth if warm else None,
                                                       hold_principal_point=held),
                                    repeats if warm else max(3, repeats // 10)))
                entry = {'rms_error_over_held': float(np.sqrt(np.mean(errors[False])
                                                              / np.mean(errors[True]))),
                         'nees_mean': float(np.mean(nees[False])),
                         'held_nees_mean': float(np.mean(nees[True])),
                         'refusals': scenes - len(errors[False]),
                         'held_refusals': scenes - len(errors[True])}
                if repeats:
                    for warm, name in ((True, 'warm'), (False, 'cold')):
                        entry[f'{name}_ms'] = float(np.median(times[False, warm]))
                        entry[f'{name}_over_held'] = entry[f'{name}_ms'] / float(
                            np.median(times[True, warm]))
                out[f'{label},n={n},sigma={sigma}'] = entry
    return out


def _median_ms(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def speed(seed: int, repeats: int) -> dict:
    """Return medians (ms) of warm / cold solves beside OpenCV, over scenes at n = 30."""
    rng = np.random.default_rng([seed, 99])
    warm, refine_only, cold, calib, pnp = [], [], [], [], []
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1
             | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    for i in range(20):
        scene = random_scene(rng, 30)
        pixels = scene.noisy_pixels(rng, 1.0)
        pts, px = scene.points_world, pixels
        warm.append(_median_ms(lambda: solve_pose(pts, px, prior=scene.truth, image_size=SIZE),
                               repeats))
        refine_only.append(_median_ms(lambda: refine(pts, px, scene.truth, FREE), repeats))
        bad = _swap_ids(rng, pixels)
        cold.append(_median_ms(lambda: solve_pose(pts, bad, image_size=SIZE, rng=i),
                               max(3, repeats // 10)))
        guess = np.array([[800.0, 0, 320.0], [0, 800.0, 240.0], [0, 0, 1]])
        obj = [pts.astype(np.float32)]
        img = [px.astype(np.float32)]
        calib.append(_median_ms(lambda: cv2.calibrateCamera(obj, img, SIZE, guess.copy(), None,
                                                            flags=flags), repeats))
        k = scene.truth.intrinsics.matrix
        pnp.append(_median_ms(lambda: cv2.solvePnP(pts, px, k, None), repeats))
    w, c = float(np.median(warm)), float(np.median(cold))
    cal, p = float(np.median(calib)), float(np.median(pnp))
    return {'warm_solve_pose_ms': w, 'warm_refine_only_ms': float(np.median(refine_only)),
            'cold_ransac_30pct_ms': c, 'cv2_calibrateCamera_ms': cal,
            'cv2_solvePnP_true_K_ms': p, 'warm_over_calibrateCamera': w / cal,
            'warm_over_solvePnP': w / p, 'cold_over_calibrateCamera': c / cal}


def main(argv=None) -> int:
    """Run the benchmark, print the figures and write bench_out/pose_core.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--scenes', type=int, default=500, help='scenes per setting')
    parser.add_argument('--seed', type=int, default=2024)
    parser.add_argument('--repeats', type=int, default=50, help='timing repeats per scene')
    parser.add_argument('--out', default='bench_out/pose_core.json')
    args = parser.parse_args(argv)
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    figures = {'scenes': args.scenes, 'seed': args.seed}
    figures['accuracy'] = accuracy(args.scenes, args.seed)
    print('(a) accuracy: RMS camera-centre error / RMS CRB (target <= 1.15), '
          '/ RMS ML-from-truth error (target <= 1.05)')
    for key, v in figures['accuracy'].items():
        print(f"  {key:18s} /CRB {v['error_over_crb']:.3f}   "
              f"/ML {v['error_over_ml_from_truth']:.3f}"
              f"   (CRB {1e3 * v['rms_crb_m']:.1f} mm, refusals {v['refusals']})")
    figures['minimal5'] = minimal(args.scenes, args.seed)
    m = figures['minimal5']
    print(f"(b) n=5 noise-free: truth among candidates {m['truth_among_candidates']:.3f}, "
          f"first choice {m['first_choice_rate']:.3f} (target >= 0.98)")
    figures['outliers'] = outliers(args.scenes, args.seed)
    o = figures['outliers']
    print(f"(c) 30 % wrong ids, n=30, sigma=1: gross-error rate {o['gross_error_rate']:.4f} "
          f"(target <= 0.01), median error/CRB {o['median_error_over_crb']:.2f}")
    figures['focal'] = focal_model(max(args.scenes // 5, 20), args.seed, args.repeats // 5)
    print('(e) model focal, box scenes: principal point and aspect under their prior (MAP) '
          'vs held at the centre')
    for key, v in figures['focal'].items():
        timing = (f"   warm {v['warm_ms']:.2f} ms x{v['warm_over_held']:.2f}, cold "
                  f"{v['cold_ms']:.2f} ms x{v['cold_over_held']:.2f}" if 'warm_ms' in v else '')
        print(f"  {key:28s} RMS error / held {v['rms_error_over_held']:.3f}   NEES "
              f"{v['nees_mean']:.2f} (held {v['held_nees_mean']:.2f}){timing}")
    figures['speed'] = speed(args.seed, args.repeats)
    s = figures['speed']
    print(f"(d) one core, n=30: warm solve_pose {s['warm_solve_pose_ms']:.3f} ms (target <= 0.5;"
          f" refine alone {s['warm_refine_only_ms']:.3f} ms), cold RANSAC 30 % outliers "
          f"{s['cold_ransac_30pct_ms']:.2f} ms "
          '(target <= 5)')
    print(f"    cv2.calibrateCamera {s['cv2_calibrateCamera_ms']:.3f} ms, cv2.solvePnP(true K) "
          f"{s['cv2_solvePnP_true_K_ms']:.3f} ms; warm/calibrateCamera "
          f"{s['warm_over_calibrateCamera']:.2f}, warm/solvePnP {s['warm_over_solvePnP']:.2f}, "
          f"cold/calibrateCamera {s['cold_over_calibrateCamera']:.2f}")
    return write_figures(args.out, figures)


if __name__ == '__main__':
    sys.exit(main())
