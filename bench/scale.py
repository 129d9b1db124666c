"""
Scale benchmark: per-frame cost against visible landmarks and map size, map load, structure.

``python -m bench.scale [--quick]``: LocalizerPipeline.process on DetectionFrames of the
standard synthetic setting (640 x 480, 0.5 px noise) in frame mode, cold (track reset before
every frame) and warm (30 Hz stamps: solve_pose from the last pose), and in tracking mode
(the EKF, warm); the same with 30 visible ids against maps of 100 ...
100,000 landmarks (the lookup is a binary search, so the cost must stay flat); map load with
LandmarkMap.from_parameters and from a params file written by write_params_file; and
core.structure.triangulate over 100 ... 1,000 views when that module is present. One core
(os.sched_setaffinity); medians over repeats. Writes bench_out/scale.json.
"""

import argparse
import json
import os
from pathlib import Path
import sys
import tempfile
import time

import numpy as np

from uncal_localizer import solve_pose
from uncal_localizer.core.synthetic import random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig

SIZE = (640, 480)
NOISE_PX = 0.5
FRAME_NS = 33_333_333
VISIBLE = (5, 10, 30, 100, 300, 1000)
MAP_SIZES = (100, 1000, 10_000, 100_000)
VIEWS = (100, 300, 1000)
STRUCTURE_POINTS = 200


def _median_ms(times) -> float:
    return 1e3 * float(np.median(times)) if len(times) else float('nan')


def _frames(ids, pixels_list, start_ns=1_000_000_000):
    return [DetectionFrame(stamp_ns=start_ns + k * FRAME_NS, frame_id='camera_optical',
                           ids=ids, pixels=pixels) for k, pixels in enumerate(pixels_list)]


def _config(mode: str) -> PipelineConfig:
    """Return the pipeline settings for ``mode`` ('frame': solve_pose per frame; 'tracking')."""
    try:
        return PipelineConfig(image_size=SIZE, mode=mode)
    except TypeError:  # a pipeline without modes solves every frame
        return PipelineConfig(image_size=SIZE)


def _time_pipeline(the_map: LandmarkMap, frames, repeats: int, mode: str = 'frame') -> tuple:
    """Return (cold ms, warm ms, accepted share) of pipeline.process over ``frames``."""
    pipeline = LocalizerPipeline(the_map, _config(mode))
    cold, accepted = [], 0
    for k in range(repeats):
        pipeline.reset()
        frame = frames[k % len(frames)]
        started = time.perf_counter()
        result = pipeline.process(frame)
        cold.append(time.perf_counter() - started)
        accepted += result.accepted
    pipeline.reset()
    warm = []
    for frame in frames:
        started = time.perf_counter()
        result = pipeline.process(frame)
        warm.append(time.perf_counter() - started)
    return _median_ms(cold), _median_ms(warm[1:]), accepted / max(repeats, 1)


def visible_sweep(seed: int, counts, repeats: int) -> list:
    """Return per-frame costs against the number of visible landmarks."""
    out = []
    for n in counts:
        rng = np.random.default_rng([seed, n])
        scene = random_scene(rng, n)
        ids = np.arange(n, dtype=np.int64)
        the_map = LandmarkMap(ids, scene.points_world)
        pixels = [scene.noisy_pixels(rng, NOISE_PX) for _ in range(repeats + 1)]
        frames = _frames(ids, pixels)
        cold, warm, accepted = _time_pipeline(the_map, frames, repeats)
        tracking = _time_pipeline(the_map, frames, 1, 'tracking')[1]
        solve = []
        try:
            prior = solve_pose(scene.points_world, pixels[0], image_size=SIZE, rng=0)
            for px in pixels[1:]:
                started = time.perf_counter()
                solve_pose(scene.points_world, px, prior=prior, image_size=SIZE, rng=0)
                solve.append(time.perf_counter() - started)
        except ValueError:
            pass
        out.append({'visible': n, 'cold_ms': cold, 'warm_ms': warm, 'tracking_ms': tracking,
                    'solve_warm_ms': _median_ms(solve), 'accepted': accepted})
    return out


def _map_with(rng, visible_points: np.ndarray, size: int) -> tuple:
    """Return (map of ``size`` landmarks with sparse ids, the ids of the visible ones)."""
    ids = rng.choice(20 * size, size, replace=False).astype(np.int64)
    positions = rng.uniform(-500.0, 500.0, (size, 3))
    positions[:len(visible_points)] = visible_points
    return LandmarkMap(ids, positions), ids[:len(visible_points)].copy()


def map_size_sweep(seed: int, sizes, repeats: int, visible: int = 30) -> list:
    """Return per-frame costs with ``visible`` ids against maps of ``sizes`` landmarks."""
    rng = np.random.default_rng([seed, 3])
    scene = random_scene(rng, visible)
    pixels = [scene.noisy_pixels(rng, NOISE_PX) for _ in range(repeats + 1)]
    out = []
    for size in sizes:
        the_map, ids = _map_with(np.random.default_rng([seed, size]), scene.points_world,
                                 size)
        frames = _frames(ids, pixels)
        lookups = []
        for _ in range(repeats):
            started = time.perf_counter()
            the_map.lookup(ids)
            lookups.append(time.perf_counter() - started)
        cold, warm, accepted = _time_pipeline(the_map, frames, repeats)
        tracking = _time_pipeline(the_map, frames, 1, 'tracking')[1]
        out.append({'landmarks': size, 'visible': visible, 'lookup_ms': _median_ms(lookups),
                    'cold_ms': cold, 'warm_ms': warm, 'tracking_ms': tracking,
                    'accepted': accepted})
    return out


def map_load(seed: int, sizes, file_limit: int) -> list:
    """Return seconds to build a map from parameters, write it and read it back."""
    out = []
    with tempfile.TemporaryDirectory() as folder:
        for size in sizes:
            rng = np.random.default_rng([seed, 5, size])
            ids = rng.choice(20 * size, size, replace=False).tolist()
            positions = rng.uniform(-50.0, 50.0, 3 * size).tolist()
            repeats = 5 if size <= 10_000 else 1
            built = []
            for _ in range(repeats):
                started = time.perf_counter()
                the_map = LandmarkMap.from_parameters(ids, positions)
                built.append(time.perf_counter() - started)
            row = {'landmarks': size, 'from_parameters_s': float(np.median(built)),
                   'write_s': None, 'file_bytes': 0, 'from_params_file_s': None}
            if size <= file_limit:
                path = os.path.join(folder, f'map_{size}.yaml')
                started = time.perf_counter()
                write_params_file(path, the_map)
                row['write_s'] = time.perf_counter() - started
                row['file_bytes'] = os.path.getsize(path)
                started = time.perf_counter()
                loaded = LandmarkMap.from_params_file(path)
                row['from_params_file_s'] = time.perf_counter() - started
                assert len(loaded) == size
            out.append(row)
    return out


def triangulation(seed: int, views, points: int):
    """Return triangulation timings, or why they are pending."""
    try:
        from uncal_localizer.core.structure import triangulate
        from bench.structure import make_views
    except ImportError as error:
        return f'pending: core.structure.triangulate / bench.structure not available ({error})'
    rng = np.random.default_rng([seed, 9])
    out = []
    for n_views in views:
        truth, view_list = make_views(rng, n_views, points, NOISE_PX)
        started = time.perf_counter()
        result = triangulate(view_list, model='free')
        seconds = time.perf_counter() - started
        errors = [np.linalg.norm(result.positions[i] - truth[i]) for i in result.positions]
        out.append({'views': n_views, 'points': len(result.positions),
                    'observations': int(sum(len(v.ids) for v in view_list)),
                    'seconds': seconds, 'iterations': int(result.iterations),
                    'rms_px': float(result.rms_px),
                    'median_error_m': float(np.median(errors)) if errors else None})
    return out


def main(argv=None) -> int:
    """Run the benchmark, print its markdown section and write bench_out/scale.json."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--seed', type=int, default=2024)
    parser.add_argument('--repeats', type=int, default=None, help='frames per setting (50)')
    parser.add_argument('--out', default='bench_out/scale.json')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    from bench.peers import machine_load, pin_one_core
    pinned = pin_one_core()
    repeats = args.repeats or (15 if args.quick else 50)
    started = time.perf_counter()
    figures = {'machine': f'{pinned}; {machine_load()}',
               'repeats': repeats, 'seed': args.seed, 'quick': args.quick,
               'visible': visible_sweep(args.seed, VISIBLE, repeats),
               'map_size': map_size_sweep(args.seed, MAP_SIZES, repeats),
               'map_load': map_load(args.seed, MAP_SIZES,
                                    10_000 if args.quick else MAP_SIZES[-1])}
    figures['triangulation'] = triangulation(args.seed, VIEWS[:2] if args.quick else VIEWS,
                                             STRUCTURE_POINTS)
    figures['total_seconds'] = time.perf_counter() - started
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(figures, indent=1))
    from bench.report import scale_markdown
    print(scale_markdown(figures))
    print(f'\nwrote {path} ({figures["total_seconds"]:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
