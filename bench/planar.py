"""
Planar-motion benchmark: solve_planar against its CRB and against the free 6-DOF solve_pose.

Ground-robot scenes: a horizontal camera 0.9 m high with a small downward tilt, landmarks
on the walls of a 6 x 6 x 2.5 m room, 640 x 480 image, free internals. Every figure is a
ratio measured in the same run. Run: `python -m bench.planar [--scenes N]`.
"""

import argparse
import json
import math
from pathlib import Path

import numpy as np

from uncal_localizer import solve_pose
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.planar import (mount_transform, planar_crb, planar_from_candidate,
                                         solve_planar)
from uncal_localizer.core.synthetic import random_ground_scene

SIZE = (640, 480)
TRUE_K = Intrinsics(800.0, 780.0, 330.0, 250.0)
MOUNT = mount_transform(0.9, math.radians(3.0), forward=0.1)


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


def main(argv=None) -> int:
    """Run the benchmark, print the ratios and write bench_out/planar.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--scenes', type=int, default=200, help='scenes per setting')
    parser.add_argument('--seed', type=int, default=2024)
    parser.add_argument('--out', default='bench_out/planar.json')
    args = parser.parse_args(argv)
    figures = {'scenes': args.scenes, 'seed': args.seed, 'accuracy': run(args.scenes, args.seed)}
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
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(figures, indent=2))
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
