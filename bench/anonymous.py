"""
Anonymous detections (issue 19): tracking by prediction, the index cold start, the index.

Tracking: the zoom_steps scenario (sudden focal jumps every 5 s; its map with a third more
landmarks, so that 30 are in view on the median) with every landmark anonymous, 20 % of
the detections missed and 20 % clutter (``simulation.anonymous``), through
LocalizerPipeline.process_mixed (the track starts from the index); the id-based pipeline
gets the same kept detections with their true ids. Correct associations: of the
associations made, the share naming the right landmark (and, of the true detections, the
share associated); pose RMS: both over the frames both published; time: the pipeline's
time a frame minus the id-based pipeline's on the same frame, and the association's own
time, over the frames with n = 27..33 landmarks in view (frames the index handled are
left out: they are the cold start's figure); wall clock, and CPU time of the process
(``time.process_time``: what the frame cost, less disturbed by other processes on a
shared machine), with the id-based frame's own time as the peer of the same run.

Rooms of M landmarks at random on 4 walls and the ceiling (6 x 4 x 2.5 m for M = 100; the
floor scaled by sqrt(M / 100) for larger M, the same density: 19 x 12.6 m for 1,000), a camera
inside seeing 12..14 of them (12 kept: up to 2 missed; >= 3 off the main plane), 30 %
clutter (uniform false detections), sigma 1 px, free internals (fx 460, fy 450,
(330, 245), 640 x 480), seeded.
A pose is correct when its camera centre error is < 3 x the free-model CRB of the 12 true
detections (core/bounds.py); a published pose that is not correct is wrong. Time per frame
is also given as a ratio to solve_pose on the same frame with the true ids (the id-based
peer, measured in the same run). Planar motion: the same maps, a ground robot (camera
1.2 m up on a known mount pitched 0.25 rad up, random x, y, yaw), the cold start and the
peer told the mount, a 1 s budget (2 s for 6-DOF). Index: build time and memory at
M = 100 and 1,000.
Run: `python -m bench.anonymous [--frames N] [--seed S] [--duration S]
[--parts tracking cold_start index] [--motions free planar]`.
"""

import argparse
from dataclasses import replace
import json
from pathlib import Path
import time
import tracemalloc

import numpy as np

from uncal_localizer import solve_pose
from uncal_localizer.core.association import build_index, localize_anonymous
from uncal_localizer.core.association.scenes import (anonymous_frame, PLANAR_MOUNT, ROOM,
                                                     room_map)
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.anonymous import anonymize
from uncal_localizer.simulation.scenarios import build

BUDGET_S, PLANAR_BUDGET_S = 2.0, 1.0  # the cold start's targets: 6-DOF, planar motion
N30 = (27, 33)  # frames with this many landmarks in view give the "n = 30" cost
DENSE_ID_OFFSET = 1000
PARTS = ('tracking', 'cold_start', 'index')


def tracking(seed: int, duration_s: float, clutter: float = 0.2, missed: float = 0.2) -> dict:
    """Return the tracking figures of one seeded zoom_steps run (see the module docstring)."""
    scenario = build('zoom_steps', duration_s)
    base = scenario.landmark_map
    # A third more landmarks (copies 0.4 m above a third of them): 30 in view (median).
    base = LandmarkMap(np.concatenate((base.ids, DENSE_ID_OFFSET + base.ids[::3])),
                       np.vstack((base.positions, base.positions[::3] + [0.0, 0.0, 0.4])))
    scenario = replace(scenario, landmark_map=base)
    anonymous_map = LandmarkMap(base.ids, base.positions, anonymous_ids=base.ids)
    config = PipelineConfig(image_size=scenario.image_size)
    anonymous, identified = LocalizerPipeline(anonymous_map, config), LocalizerPipeline(
        base, config)
    rng = np.random.default_rng([seed, 1])
    right = wrong = true_total = index_frames = 0
    errors, id_errors, extra_ms, association_ms, n30 = [], [], [], [], []
    extra_cpu_ms, id_ms, id_cpu_ms = [], [], []
    published = id_published = 0
    for frame in scenario.frames(seed):
        sim = anonymize(frame, rng, anonymous_map.anonymous_ids, scenario.image_size,
                        clutter=clutter, missed=missed, sigma_px=scenario.sigma_px)
        kept = DetectionFrame(frame.stamp_ns, 'camera', frame.ids[sim.kept],
                              frame.pixels[sim.kept], np.full(int(sim.kept.sum()),
                                                              scenario.sigma_px))
        start, cpu_start = time.perf_counter(), time.process_time()
        result = anonymous.process_mixed(sim.detections)
        middle, cpu_middle = time.perf_counter(), time.process_time()
        reference = identified.process(kept)
        end, cpu_end = time.perf_counter(), time.process_time()
        ids, truth = result.association.landmark_ids, sim.truth_ids
        matched = ids >= 0
        right += int(np.count_nonzero(ids[matched] == truth[matched]))
        wrong += int(np.count_nonzero(ids[matched] != truth[matched]))
        true_total += int(np.count_nonzero(truth >= 0))
        n = len(frame.ids)  # landmarks in view, before the misses
        published += result.accepted
        id_published += reference.accepted
        if result.association.method == 'index':
            index_frames += 1
        elif N30[0] <= n <= N30[1]:
            n30.append(n)
            extra_ms.append(1e3 * ((middle - start) - (end - middle)))
            extra_cpu_ms.append(1e3 * ((cpu_middle - cpu_start) - (cpu_end - cpu_middle)))
            id_ms.append(1e3 * (end - middle))
            id_cpu_ms.append(1e3 * (cpu_end - cpu_middle))
            association_ms.append(1e3 * result.association.seconds)
        if result.accepted and reference.accepted:
            errors.append(np.linalg.norm(result.estimate.camera_position
                                         - frame.truth.camera_position))
            id_errors.append(np.linalg.norm(reference.estimate.camera_position
                                            - frame.truth.camera_position))
    errors, id_errors = np.asarray(errors), np.asarray(id_errors)
    settled = slice(int(scenario.rate_hz), None)  # both tracks older than 1 s
    return {'seed': seed, 'frames': int(round(duration_s * scenario.rate_hz)),
            'clutter': clutter, 'missed': missed,
            'correct_of_made': right / max(right + wrong, 1), 'wrong': wrong,
            'associated_of_true': right / max(true_total, 1),
            'published': published, 'id_published': id_published,
            'both_published': len(errors), 'index_frames': index_frames,
            'rms_m': float(np.sqrt(np.mean(errors ** 2))),
            'id_rms_m': float(np.sqrt(np.mean(id_errors ** 2))),
            'rms_ratio': float(np.sqrt(np.mean(errors ** 2) / np.mean(id_errors ** 2))),
            'settled_rms_ratio': float(np.sqrt(np.mean(errors[settled] ** 2)
                                               / np.mean(id_errors[settled] ** 2))),
            'n30_frames': len(extra_ms),
            'n30_median_n': float(np.median(n30)) if n30 else float('nan'),
            'extra_ms_median': float(np.median(extra_ms)) if extra_ms else float('nan'),
            'extra_ms_mean': float(np.mean(extra_ms)) if extra_ms else float('nan'),
            'extra_cpu_ms_median': _median(extra_cpu_ms),
            'id_ms_median': _median(id_ms), 'id_cpu_ms_median': _median(id_cpu_ms),
            'extra_ratio_to_id_frame': _median(extra_ms) / _median(id_ms) if id_ms
            else float('nan'),
            'extra_cpu_ratio_to_id_frame': _median(extra_cpu_ms) / _median(id_cpu_ms)
            if id_cpu_ms else float('nan'),
            'association_ms_median': float(np.median(association_ms)) if association_ms
            else float('nan')}


def _median(values: list) -> float:
    return float(np.median(values)) if values else float('nan')


def scaled_room(m: int) -> tuple:
    """Return the room holding m landmarks at the density of 100 in ROOM (floor scaled)."""
    scale = float(np.sqrt(m / 100.0))
    return (ROOM[0] * scale, ROOM[1] * scale, ROOM[2])


def run(frames: int, seed: int, m: int = 100, motion: str = 'free') -> dict:
    """
    Return the cold-start figures over ``frames`` seeded frames of one room of m.

    ``motion='planar'``: a ground robot with the camera on PLANAR_MOUNT (1.2 m up, pitched
    0.25 rad up), the cold start told the mount, a 1 s budget (the target); the same
    map as the 6-DOF run of this seed and M.
    """
    rng = np.random.default_rng(seed)
    room = scaled_room(m)
    positions = room_map(rng, m, room)
    ids = np.arange(m)
    index = build_index(ids, positions)
    planar = motion == 'planar'
    if planar:
        rng = np.random.default_rng([seed, 2])  # the same map, planar frames
    mount = PLANAR_MOUNT if planar else None
    counts = {'correct': 0, 'wrong': 0, 'ambiguous': 0, 'not_found': 0}
    seconds, peer_seconds, tried = [], [], []
    for number in range(frames):
        frame = anonymous_frame(rng, positions, room=room, camera_in_base=mount)
        result = localize_anonymous(index, frame.pixels, frame.image_size,
                                    rng=np.random.default_rng(number), motion=motion,
                                    camera_in_base=mount,
                                    time_budget_s=PLANAR_BUDGET_S if planar else BUDGET_S)
        seconds.append(result.stats.seconds)
        tried.append(result.stats.tried)
        true = frame.truth_index >= 0
        start = time.perf_counter()
        try:
            solve_pose(positions[frame.truth_index[true]], frame.pixels[true],
                       image_size=frame.image_size, rng=np.random.default_rng(number),
                       motion=motion, camera_in_base=mount)
        except LocalizationError:
            pass
        peer_seconds.append(time.perf_counter() - start)
        if result.status != 'localized':
            counts[result.status] += 1
            continue
        bound = cramer_rao_bound(frame.camera, positions[frame.truth_index[true]], 1.0)
        error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
        counts['correct' if error < 3.0 * bound.position_rms else 'wrong'] += 1
    return {'m': m, 'motion': motion, 'frames': frames, 'seed': seed, **counts,
            'median_s': float(np.median(seconds)), 'p95_s': float(np.percentile(seconds, 95)),
            'median_ratio_to_id_solve': float(np.median(seconds) / np.median(peer_seconds)),
            'median_hypotheses_tried': float(np.median(tried)),
            'index_build_s': index.build_seconds, 'index_bytes': index.nbytes,
            'index_groups': int(len(index.groups))}


def index_cost(m: int, seed: int) -> dict:
    """Return build time, memory held and peak memory while building, for m landmarks."""
    positions = room_map(np.random.default_rng(seed), m, scaled_room(m))
    index = build_index(np.arange(m), positions)
    tracemalloc.start()  # a second build, traced (tracing slows it down several times)
    build_index(np.arange(m), positions)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {'m': m, 'build_s': index.build_seconds, 'bytes': index.nbytes,
            'peak_bytes': int(peak), 'groups': int(len(index.groups)),
            'planes': len(index.planes)}


def _verdict(met: bool) -> str:
    return 'met' if met else 'NOT met'


def _print_tracking(track: dict) -> None:
    """Print the tracking section."""
    print(f"### Tracking: zoom_steps, every landmark anonymous, {track['missed']:.0%} missed, "
          f"{track['clutter']:.0%} clutter, {track['frames']} frames, seed {track['seed']}\n")
    print('| correct of associations made | wrong | associated of true detections | '
          'published (id-based) | index frames | RMS m (id-based) | RMS ratio | ratio after 1 s '
          '| association ms median |')
    print('|---|---|---|---|---|---|---|---|---|')
    print(f"| {track['correct_of_made']:.3%} | {track['wrong']} | "
          f"{track['associated_of_true']:.1%} | {track['published']} "
          f"({track['id_published']}) | {track['index_frames']} | {track['rms_m']:.4f} "
          f"({track['id_rms_m']:.4f}) | {track['rms_ratio']:.3f} | "
          f"{track['settled_rms_ratio']:.3f} | {track['association_ms_median']:.2f} |")
    print(f"\nCost a frame at n = 27..33 ({track['n30_frames']} frames, median n "
          f"{track['n30_median_n']:.0f}), anonymous minus id-based on the same frame:\n")
    print('| clock | extra ms median | extra ms mean | id-based frame ms median | '
          'extra / id-based frame |')
    print('|---|---|---|---|---|')
    print(f"| wall | {track['extra_ms_median']:.2f} | {track['extra_ms_mean']:.2f} | "
          f"{track['id_ms_median']:.2f} | {track['extra_ratio_to_id_frame']:.2f} |")
    print(f"| CPU (process) | {track['extra_cpu_ms_median']:.2f} | | "
          f"{track['id_cpu_ms_median']:.2f} | {track['extra_cpu_ratio_to_id_frame']:.2f} |")
    print('\nTargets: >= 99.5 % correct associations '
          f"({_verdict(track['correct_of_made'] >= 0.995)} for the associations made); "
          f"RMS <= 1.1 x id-based ({_verdict(track['rms_ratio'] <= 1.1)}; after 1 s: "
          f"{_verdict(track['settled_rms_ratio'] <= 1.1)}); <= +1 ms a frame at n = 30 "
          f"({_verdict(track['extra_ms_median'] <= 1.0)} on the wall-clock median, "
          f"{_verdict(track['extra_cpu_ms_median'] <= 1.0)} on the CPU median).\n")


def main(argv=None) -> int:
    """Run the benchmark, print the figures and write bench_out/anonymous.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--frames', type=int, default=40, help='cold-start frames per M')
    parser.add_argument('--seed', type=int, default=19)
    parser.add_argument('--duration', type=float, default=20.0,
                        help='seconds of the tracking run (30 frames a second)')
    parser.add_argument('--sizes', type=int, nargs='*', default=[100, 1000],
                        help='map sizes M of the cold start')
    parser.add_argument('--out', default='bench_out/anonymous.json')
    parser.add_argument('--parts', nargs='*', choices=PARTS, default=list(PARTS),
                        help='which parts to run (all by default)')
    parser.add_argument('--motions', nargs='*', choices=('free', 'planar'),
                        default=['free', 'planar'], help='cold-start rows (both by default)')
    args = parser.parse_args(argv)
    track = tracking(args.seed, args.duration) if 'tracking' in args.parts else None
    cold = ([run(args.frames, args.seed, m, motion) for motion in args.motions
             for m in args.sizes] if 'cold_start' in args.parts else [])
    costs = [index_cost(m, args.seed) for m in (100, 1000)] if 'index' in args.parts else []
    print('\n## Anonymous landmarks (issue 19)\n')
    print('Machine: 2 cores shared with other sessions, loaded: times are noisy.\n')
    if track is not None:
        _print_tracking(track)
    if cold:
        print('### Cold start without a pose: N = 12 + 30 % clutter, free internals\n')
        print(f'Budgets: {BUDGET_S:g} s (6-DOF), {PLANAR_BUDGET_S:g} s (planar motion: a ground '
              'robot, the camera on a known mount).\n')
        print('| motion | M | frames | correct (< 3 x CRB) | wrong published | ambiguous | '
              'not found | median s | p95 s | median / id-based solve_pose | '
              'median hypotheses verified |')
        print('|---|---|---|---|---|---|---|---|---|---|---|')
        for figures in cold:
            n = figures['frames']
            print(f"| {figures['motion']} | {figures['m']} | {n} | {figures['correct'] / n:.1%} | "
                  f"{figures['wrong'] / n:.1%} | {figures['ambiguous'] / n:.1%} | "
                  f"{figures['not_found'] / n:.1%} | {figures['median_s']:.2f} | "
                  f"{figures['p95_s']:.2f} | {figures['median_ratio_to_id_solve']:.0f} x | "
                  f"{figures['median_hypotheses_tried']:.0f} |")
        for figures in cold:
            n = figures['frames']
            budget = PLANAR_BUDGET_S if figures['motion'] == 'planar' else BUDGET_S
            print(f"\n{figures['motion']}, M = {figures['m']}: >= 95 % correct "
                  f"{_verdict(figures['correct'] >= 0.95 * n)}, <= {budget:g} s "
                  f"{_verdict(figures['p95_s'] <= budget)} (p95), wrong <= 0.1 % "
                  f"{_verdict(figures['wrong'] <= 0.001 * n)} ({figures['wrong']} of {n}; "
                  f'{n} frames resolve 0.1 % only as 0 wrong).')
        print()
    if costs:
        print('### Index\n')
        print('| M | planes | groups | build s | memory held MB | peak while building MB |')
        print('|---|---|---|---|---|---|')
        for cost in costs:
            print(f"| {cost['m']} | {cost['planes']} | {cost['groups']} | {cost['build_s']:.2f} | "
                  f"{cost['bytes'] / 1e6:.1f} | {cost['peak_bytes'] / 1e6:.1f} |")
        big = costs[-1]
        print(f"\nM = 1,000 in <= 60 s {_verdict(big['build_s'] <= 60.0)}, <= 200 MB "
              f"{_verdict(big['peak_bytes'] <= 200e6)} (peak).")
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({'tracking': track, 'cold_start': cold, 'index': costs},
                               indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
