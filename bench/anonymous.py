"""
Cold start from anonymous detections (issue 19): the invariants index and its search.

Rooms of M landmarks at random on 4 walls and the ceiling (6 x 4 x 2.5 m), a camera
inside seeing 12..14 of them (12 kept: up to 2 missed; >= 3 off the main plane), 30 %
clutter (uniform false detections), sigma 1 px, free internals (fx 460, fy 450,
(330, 245), 640 x 480), seeded.
A pose is correct when its camera centre error is < 3 x the free-model CRB of the 12 true
detections (core/bounds.py); a published pose that is not correct is wrong. Time per frame
is also given as a ratio to solve_pose on the same frame with the true ids (the id-based
peer, measured in the same run). Index: build time and memory at M = 100 and 1,000.
Run: `python -m bench.anonymous [--frames N] [--seed S]`.
"""

import argparse
import json
from pathlib import Path
import time

import numpy as np

from uncal_localizer import solve_pose
from uncal_localizer.core.association import build_index, localize_anonymous
from uncal_localizer.core.association.scenes import anonymous_frame, room_map
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.errors import LocalizationError


def run(frames: int, seed: int, m: int = 100) -> dict:
    """Return the cold-start figures over ``frames`` seeded frames of one room of m."""
    rng = np.random.default_rng(seed)
    positions = room_map(rng, m)
    ids = np.arange(m)
    index = build_index(ids, positions)
    counts = {'correct': 0, 'wrong': 0, 'ambiguous': 0, 'not_found': 0}
    seconds, peer_seconds, tried = [], [], []
    for number in range(frames):
        frame = anonymous_frame(rng, positions)
        result = localize_anonymous(index, frame.pixels, frame.image_size,
                                    rng=np.random.default_rng(number))
        seconds.append(result.stats.seconds)
        tried.append(result.stats.tried)
        true = frame.truth_index >= 0
        start = time.perf_counter()
        try:
            solve_pose(positions[frame.truth_index[true]], frame.pixels[true],
                       image_size=frame.image_size, rng=np.random.default_rng(number))
        except LocalizationError:
            pass
        peer_seconds.append(time.perf_counter() - start)
        if result.status != 'localized':
            counts[result.status] += 1
            continue
        bound = cramer_rao_bound(frame.camera, positions[frame.truth_index[true]], 1.0)
        error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
        counts['correct' if error < 3.0 * bound.position_rms else 'wrong'] += 1
    return {'m': m, 'frames': frames, 'seed': seed, **counts,
            'median_s': float(np.median(seconds)), 'p95_s': float(np.percentile(seconds, 95)),
            'median_ratio_to_id_solve': float(np.median(seconds) / np.median(peer_seconds)),
            'median_hypotheses_tried': float(np.median(tried)),
            'index_build_s': index.build_seconds, 'index_bytes': index.nbytes,
            'index_groups': int(len(index.groups))}


def index_cost(m: int, seed: int) -> dict:
    """Return build time and memory of the index of a room of m landmarks."""
    positions = room_map(np.random.default_rng(seed), m)
    index = build_index(np.arange(m), positions)
    return {'m': m, 'build_s': index.build_seconds, 'bytes': index.nbytes,
            'groups': int(len(index.groups)), 'planes': len(index.planes)}


def main(argv=None) -> int:
    """Run the benchmark, print the figures and write bench_out/anonymous.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--frames', type=int, default=40)
    parser.add_argument('--seed', type=int, default=19)
    parser.add_argument('--out', default='bench_out/anonymous.json')
    args = parser.parse_args(argv)
    figures = run(args.frames, args.seed)
    costs = [index_cost(m, args.seed) for m in (100, 1000)]
    n = figures['frames']
    print('\n## Anonymous landmarks: cold start without a pose (issue 19)\n')
    print(f"M = {figures['m']}, N = 12 + 30 % clutter, free internals, {n} frames, "
          f"seed {figures['seed']} (machine shared and loaded: times are noisy)\n")
    print('| correct (< 3 x CRB) | wrong published | ambiguous | not found | median s/frame '
          '| p95 s | median / id-based solve_pose | median hypotheses verified |')
    print('|---|---|---|---|---|---|---|---|')
    print(f"| {figures['correct'] / n:.1%} | {figures['wrong'] / n:.1%} | "
          f"{figures['ambiguous'] / n:.1%} | {figures['not_found'] / n:.1%} | "
          f"{figures['median_s']:.2f} | {figures['p95_s']:.2f} | "
          f"{figures['median_ratio_to_id_solve']:.0f} x | "
          f"{figures['median_hypotheses_tried']:.0f} |")
    print('\n| index M | planes | groups | build s | memory MB |')
    print('|---|---|---|---|---|')
    for cost in costs:
        print(f"| {cost['m']} | {cost['planes']} | {cost['groups']} | {cost['build_s']:.2f} | "
              f"{cost['bytes'] / 1e6:.1f} |")
    print('\nTargets (issue 19): >= 95 % correct in <= 2 s (6-DOF), <= 0.1 % wrong; index '
          'for M = 1,000 in <= 60 s and <= 200 MB.')
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({'cold_start': figures, 'index': costs}, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
