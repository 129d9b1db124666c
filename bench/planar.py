"""
Planar-motion benchmark: solve_planar against its CRB, the free 6-DOF solve_pose and the ML fit.

Accuracy: ground-robot scenes, a horizontal camera 0.9 m high with a small downward tilt,
landmarks on the walls of a 6 x 6 x 2.5 m room, 640 x 480 image, free internals.

Optimum (issue 21): a camera 0.4 m up pitched 10 degrees up, landmarks anywhere in a
10 x 8 x 3 m room seen from inside, fx 620, fy 610, (328, 236), sigma 1 px, no outliers,
against an independent Levenberg-Marquardt fit of the same model (scipy) started from the
truth; then 30 % wrong ids at n = 30; cold solve time as a ratio to the solver before
issue 21 (BASELINE_REF, loaded from git in the same run; skipped without git).

Every figure is a ratio measured in the same run.
Run: `python -m bench.planar [--scenes N] [--optimum-scenes N]`.
"""

import argparse
import math
from pathlib import Path
import subprocess
import time
import types
from typing import Optional

from bench.figures import write_figures
import numpy as np
from scipy.optimize import least_squares

from uncal_localizer import solve_pose
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.planar import (mount_transform, planar_candidate, planar_crb,
                                         planar_from_candidate, solve_planar)
from uncal_localizer.core.synthetic import random_ground_scene, random_room_scene

SIZE = (640, 480)
TRUE_K = Intrinsics(800.0, 780.0, 330.0, 250.0)
MOUNT = mount_transform(0.9, math.radians(3.0), forward=0.1)
ROOM_K = Intrinsics(620.0, 610.0, 328.0, 236.0)
ROOM_MOUNT = mount_transform(0.4, math.radians(-10.0))
# The planar solver as it was when issue 21 was filed: the peer of the cold-solve time.
BASELINE_REF = '4cef15a'


def wall_scene(rng: np.random.Generator, n: int):
    """Return (x, y, yaw, points, pixels, camera) with n landmarks visible on the walls."""
    return random_ground_scene(rng, n, MOUNT, intrinsics=TRUE_K, image_size=SIZE,
                               half_range=2.0, draws=800, min_height=0.0)


def _rms(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values))) if values.size else float('nan')


def run(scenes: int, seed: int) -> dict:
    """
    Return, per (n, sigma), RMS errors, bounds and their ratios.

    The planar figures use every scene; the planar-vs-free ratios use the scenes that the
    free model solves (it refuses single-wall, i.e. coplanar, layouts) and whose free CRB
    is finite.
    """
    out = {}
    for n in (8, 15, 30):
        for sigma in (0.5, 1.0):
            rng = np.random.default_rng([seed, n, int(10 * sigma)])
            p_err, p_crb, yaw_err, yaw_crb = [], [], [], []
            pairs = []  # (planar err2, free err2, planar crb2, free crb2)
            gross = 0
            refusals = {'planar': 0, 'free': 0}
            for i in range(scenes):
                x, y, yaw, pts, pix, cand = wall_scene(rng, n)
                noisy = pix + sigma * rng.standard_normal(pix.shape)
                bound = planar_crb(x, y, yaw, TRUE_K, pts, MOUNT, sigma)
                try:
                    est = solve_planar(pts, noisy, MOUNT, rng=i, image_size=SIZE)
                except ValueError:
                    refusals['planar'] += 1
                    continue
                pe = (est.x - x) ** 2 + (est.y - y) ** 2
                gross += math.sqrt(pe) > 5.0 * bound.position_rms
                p_err.append(pe)
                p_crb.append(bound.position_rms ** 2)
                yaw_err.append(math.remainder(est.yaw - yaw, 2 * math.pi) ** 2)
                yaw_crb.append(bound.yaw_std ** 2)
                try:
                    free = solve_pose(pts, noisy, image_size=SIZE, rng=i)
                except ValueError:
                    refusals['free'] += 1
                    continue
                fcov = cramer_rao_bound(cand, pts, sigma).position_covariance
                fcrb = float(fcov[0, 0] + fcov[1, 1])
                if not (math.isfinite(fcrb) and fcrb > 0.0):
                    continue
                fx, fy, _ = planar_from_candidate(free.as_candidate(), MOUNT)
                pairs.append((pe, (fx - x) ** 2 + (fy - y) ** 2, p_crb[-1], fcrb))
            pairs = np.array(pairs).reshape(-1, 4)
            out[f'n={n},sigma={sigma}'] = {
                'rms_planar_m': _rms(p_err), 'rms_planar_crb_m': _rms(p_crb),
                'planar_over_crb': _rms(p_err) / _rms(p_crb),
                'yaw_over_crb': _rms(yaw_err) / _rms(yaw_crb),
                'planar_gross_rate_5crb': gross / max(len(p_err), 1),
                'paired_scenes': int(len(pairs)),
                'free_over_free_crb': _rms(pairs[:, 1]) / _rms(pairs[:, 3]),
                'planar_over_free': _rms(pairs[:, 0]) / _rms(pairs[:, 1]),
                'planar_crb_over_free_crb': _rms(pairs[:, 2]) / _rms(pairs[:, 3]),
                'median_planar_over_free': float(np.median(np.sqrt(pairs[:, 0] / pairs[:, 1])))
                if len(pairs) else float('nan'),
                'refusals': refusals}
    return out


def room_scene(rng: np.random.Generator, n: int):
    """Return (x, y, yaw, points, pixels): n landmarks seen anywhere in a 10 x 8 x 3 m room."""
    scene = random_room_scene(rng, n, ROOM_MOUNT, intrinsics=ROOM_K, image_size=SIZE)
    return scene.x, scene.y, scene.yaw, scene.points_world, scene.pixels


def truth_started_fit(x, y, yaw, points, pixels) -> np.ndarray:
    """Return (x, y, yaw, fx, fy, u0, v0) of scipy's LM on all landmarks from the truth."""
    def residual(state):
        k = Intrinsics(*state[3:])
        return (planar_candidate(*state[:3], k, ROOM_MOUNT).project(points) - pixels).ravel()
    start = np.array([x, y, yaw, *ROOM_K.as_array()])
    return least_squares(residual, start, method='lm', x_scale='jac').x


def baseline_solver(ref: str = BASELINE_REF):
    """Return solve_planar as of git ``ref`` (run inside today's package), or None."""
    root = Path(__file__).resolve().parent.parent
    try:
        source = subprocess.run(['git', '-C', str(root), 'show',
                                 f'{ref}:uncal_localizer/core/planar.py'],
                                capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    module = types.ModuleType(f'uncal_localizer.core._planar_{ref}')
    module.__package__ = 'uncal_localizer.core'
    exec(compile(source, f'planar.py@{ref}', 'exec'), module.__dict__)  # noqa: S102
    return module.solve_planar


def _timed(solver, points, pixels, seed):
    start = time.perf_counter()
    estimate = solver(points, pixels, ROOM_MOUNT, rng=seed)
    return estimate, time.perf_counter() - start


def optimum(scenes: int, seed: int, baseline) -> dict:
    """
    Return, per n, how often solve_planar misses the ML optimum on clean data, and timings.

    'other optimum': (x, y) error > 2 x the truth-started fit's + 1 cm; 'flagged': a true
    landmark marked as an outlier; 'gross': error > 0.5 m. The baseline solver (if any)
    runs on the same scenes, alternating with today's, and its figures are given too.
    """
    solvers = {'today': solve_planar}
    if baseline is not None:
        solvers['baseline'] = baseline
    out = {}
    settings = [(n, 0.0) for n in (8, 15, 30)] + [(30, 0.3)]
    for n, wrong in settings:
        rng = np.random.default_rng([seed, n, int(100 * wrong)])
        figures = {name: {'err2': [], 'other': 0, 'flagged': 0, 'gross': 0, 'time_s': 0.0,
                          'refusals': 0} for name in solvers}
        ref2 = []
        for i in range(scenes):
            x, y, yaw, pts, pix = room_scene(rng, n)
            noisy = pix + rng.standard_normal(pix.shape)
            good = np.ones(n, dtype=bool)
            if wrong:
                bad = rng.choice(n, int(round(wrong * n)), replace=False)
                noisy[bad] = noisy[np.roll(bad, 1)]
                good[bad] = False
            ref = truth_started_fit(x, y, yaw, pts[good], noisy[good])
            ref_err = math.hypot(ref[0] - x, ref[1] - y)
            ref2.append(ref_err ** 2)
            names = list(solvers) if i % 2 == 0 else list(solvers)[::-1]
            for name in names:
                f = figures[name]
                try:
                    est, elapsed = _timed(solvers[name], pts, noisy, i)
                except ValueError:
                    f['refusals'] += 1
                    f['gross'] += 1
                    continue
                f['time_s'] += elapsed
                err = math.hypot(est.x - x, est.y - y)
                f['err2'].append(err ** 2)
                f['other'] += err > 2.0 * ref_err + 0.01
                f['gross'] += err > 0.5
                f['flagged'] += not est.inliers[good].all()
        key = f'n={n},wrong_ids={wrong:g}'
        out[key] = {}
        for name, f in figures.items():
            out[key][name] = {
                'rms_over_truth_started': _rms(f['err2']) / _rms(ref2),
                'other_optimum': f['other'], 'flagged_true_landmark': f['flagged'],
                'gross': f['gross'], 'refusals': f['refusals'], 'scenes': scenes,
                'mean_time_ms': 1e3 * f['time_s'] / max(scenes - f['refusals'], 1)}
        if 'baseline' in figures:
            out[key]['time_over_baseline'] = (figures['today']['time_s']
                                              / figures['baseline']['time_s'])
    return out


def _print_optimum(figures: dict, baseline_ref: Optional[str]) -> None:
    print('\nplanar optimum on room scenes (sigma 1 px; vs scipy LM from the truth; '
          f"baseline = solver at {baseline_ref or 'n/a (no git)'}; machine possibly loaded)")
    for key, by_solver in figures.items():
        for name in ('today', 'baseline'):
            if name not in by_solver:
                continue
            v = by_solver[name]
            line = (f"  {key:18s} {name:8s} RMS/truth-started {v['rms_over_truth_started']:.3f}"
                    f"  other optimum {v['other_optimum']}/{v['scenes']}  true landmark "
                    f"flagged {v['flagged_true_landmark']}/{v['scenes']}  gross "
                    f"{v['gross']}/{v['scenes']}  {v['mean_time_ms']:.1f} ms/solve")
            if name == 'today' and 'time_over_baseline' in by_solver:
                line += f"  time/baseline {by_solver['time_over_baseline']:.2f}"
            print(line)


def main(argv=None) -> int:
    """Run the benchmark, print the ratios and write bench_out/planar.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--scenes', type=int, default=200, help='scenes per setting')
    parser.add_argument('--optimum-scenes', type=int, default=300,
                        help='room scenes per n for the optimum figures (issue 21)')
    parser.add_argument('--seed', type=int, default=2024)
    parser.add_argument('--out', default='bench_out/planar.json')
    args = parser.parse_args(argv)
    baseline = baseline_solver()
    figures = {'scenes': args.scenes, 'seed': args.seed, 'accuracy': run(args.scenes, args.seed),
               'optimum': optimum(args.optimum_scenes, args.seed, baseline),
               'baseline_ref': BASELINE_REF if baseline is not None else None}
    print('planar (x, y) error vs its CRB and vs the free 6-DOF solve_pose (same scenes); '
          'errors are RMS over scenes')
    for key, v in figures['accuracy'].items():
        print(f"  {key:15s} planar/CRB {v['planar_over_crb']:.3f}  yaw/CRB "
              f"{v['yaw_over_crb']:.3f}  free/freeCRB {v['free_over_free_crb']:.3f}  "
              f"planar/free {v['planar_over_free']:.3f} "
              f"(median {v['median_planar_over_free']:.3f})"
              f"  CRB planar/free {v['planar_crb_over_free_crb']:.3f}  "
              f"gross {v['planar_gross_rate_5crb']:.3f}  (planar CRB "
              f"{1e3 * v['rms_planar_crb_m']:.0f} mm, paired {v['paired_scenes']}, "
              f"refusals {v['refusals']})")
    _print_optimum(figures['optimum'], figures['baseline_ref'])
    return write_figures(args.out, figures)


if __name__ == '__main__':
    raise SystemExit(main())
