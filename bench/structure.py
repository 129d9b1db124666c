"""
Triangulation time for 100 ... 1,000 simulated views: `python -m bench.structure`.

Cameras on a ring around 1,000 points, free internals per view, 0.5 px noise; each view
sees the points inside its field of view. Not part of the tests.
"""

import argparse
import sys
import time

import numpy as np

from uncal_localizer.core.structure import triangulate, View
from uncal_localizer.core.synthetic import look_at


def make_views(rng: np.random.Generator, n_views: int, n_points: int, noise: float):
    """Return (points, views) for a ring of cameras with free internals."""
    points = rng.uniform(-5.0, 5.0, (n_points, 3)) * np.array([1.0, 1.0, 0.3])
    views = []
    for k in range(n_views):
        angle = 2.0 * np.pi * k / n_views
        centre = np.array([12.0 * np.cos(angle), 12.0 * np.sin(angle),
                           2.0 + rng.uniform(-0.5, 0.5)])
        target = rng.uniform(-2.0, 2.0, 3) * np.array([1.0, 1.0, 0.2])
        rotation = look_at(centre, target, roll=rng.uniform(-0.2, 0.2))
        translation = -rotation @ centre
        fx, fy, u0, v0 = rng.uniform([500, 500, 300, 220], [700, 700, 340, 260])
        cam = points @ rotation.T + translation
        u = fx * cam[:, 0] / cam[:, 2] + u0
        v = fy * cam[:, 1] / cam[:, 2] + v0
        seen = (cam[:, 2] > 1.0) & (u > 0) & (u < 640) & (v > 0) & (v < 480)
        pixels = np.column_stack((u, v))[seen] + noise * rng.standard_normal((seen.sum(), 2))
        views.append(View(rotation, translation, np.flatnonzero(seen), pixels))
    return points, views


def main(argv=None) -> int:
    """Print a table of triangulation times."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--points', type=int, default=1000)
    parser.add_argument('--views', type=int, nargs='+', default=[100, 200, 500, 1000])
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f'{"views":>6} {"points":>6} {"obs":>8} {"time s":>8} {"iters":>5} '
          f'{"rms px":>7} {"median err":>10}')
    for n_views in args.views:
        points, views = make_views(rng, n_views, args.points, 0.5)
        start = time.perf_counter()
        result = triangulate(views, model='free')
        elapsed = time.perf_counter() - start
        errors = [np.linalg.norm(result.positions[i] - points[i]) for i in result.positions]
        obs = sum(len(v.ids) for v in views)
        print(f'{n_views:>6} {len(result.positions):>6} {obs:>8} {elapsed:>8.2f} '
              f'{result.iterations:>5} {result.rms_px:>7.3f} {np.median(errors):>10.4f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
