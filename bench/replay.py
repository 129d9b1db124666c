"""
Replay throughput (30 landmarks a frame) beside cv2.calibrateCamera on the same frames.

``python -m bench.replay [--frames N] [--calibrate-sample M] [--mode tracking|frame|both]``
(default both, one after the other) writes a PointCloud2 bag of N frames, replays it end
to end (read, decode, pipeline, write the pose bag), then replays it again timing each
stage inside the loop with replay's own code and configuration: bag read, detection
decode (CDR bytes to DetectionFrame), pipeline (in the bag's mode), published pose,
output encode + write. What the stages leave of the end-to-end time is setup
(typestores, params, the output bag's metadata) and loop bookkeeping.
cv2.calibrateCamera (pinhole + distortion from an intrinsic guess, as it needs for
non-planar points) runs per frame on M of the frames; its time is extrapolated to N.
"""

import argparse
from dataclasses import dataclass
import sys
import tempfile
import time
from typing import List

import numpy as np

from uncal_localizer.bags import BagReader, BagWriter
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.synthetic import look_at
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.localizer_config import image_size, landmark_map, pipeline_config
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file
from uncal_localizer.nav.outputs import published_pose
from uncal_localizer.pipeline import LocalizerPipeline
from uncal_localizer.tools import replay

LANDMARKS = 30
RATE_HZ = 30.0
IMAGE = (640, 480)


@dataclass(frozen=True)
class BenchFrame:
    """One frame: its detections and the true camera."""

    frame: DetectionFrame
    truth: Candidate


def make_frames(count: int, seed: int = 0) -> tuple:
    """Return (map, frames): 30 landmarks in a box, all seen by a slowly moving camera."""
    rng = np.random.default_rng(seed)
    points = rng.uniform((-1.5, -1.2, 4.0), (1.5, 1.2, 6.5), size=(LANDMARKS, 3))
    the_map = LandmarkMap.from_parameters(list(range(1, LANDMARKS + 1)),
                                          points.reshape(-1).tolist())
    frames: List[BenchFrame] = []
    for index in range(count):
        t = index / RATE_HZ
        position = np.array([0.3 * np.cos(0.4 * t), 0.2 * np.sin(0.4 * t), 0.1 * np.sin(t)])
        rotation = look_at(position, np.array([0.0, 0.0, 5.2]), roll=0.05 * np.sin(0.3 * t))
        fx = 500.0 * (1.0 + 0.2 * np.sin(0.2 * t))
        truth = Candidate(rotation, -rotation @ position, Intrinsics(fx, fx, 320.0, 240.0))
        pixels = truth.project(points) + 0.5 * rng.standard_normal((LANDMARKS, 2))
        stamp = 1_700_000_000_000_000_000 + int(round(t * 1e9))
        frames.append(BenchFrame(DetectionFrame(stamp_ns=stamp, frame_id='camera_optical',
                                                ids=the_map.ids.copy(), pixels=pixels),
                                 truth))
    return the_map, frames


def write_bag(path: str, frames: List[BenchFrame]) -> None:
    """Write the frames as /detections PointCloud2 (uncompressed MCAP)."""
    with BagWriter(path) as writer:
        types = writer.typestore.types
        for item in frames:
            msg = encode_pointcloud(item.frame, types['sensor_msgs/msg/PointCloud2'],
                                    types['sensor_msgs/msg/PointField'],
                                    header_class=types['std_msgs/msg/Header'],
                                    time_class=types['builtin_interfaces/msg/Time'])
            writer.write('/detections', item.frame.stamp_ns, msg)


STAGES = ('bag read', 'detection decode', 'pipeline', 'published pose', 'output encode+write')


def time_stages(bag: str, map_file: str, out: str) -> dict:
    """
    Return seconds spent in each stage of a replay of ``bag`` (writing to ``out``).

    The loop is a copy of replay's (uncal_localizer.tools.replay._run) with a clock read between
    its steps, and each step is the code replay runs, configured as replay configures it
    from ``map_file`` (so the pipeline runs in the bag's mode): reading the bag, the
    detection decode from CDR bytes to frame (replay.frame_reader over replay.make_decoder),
    the pipeline, the published pose and the output (replay.OutputWriter). The stages
    interleave as in replay, so each pays the cache misses it pays there: timed one stage
    at a time over all frames, the non-pipeline stages come out about 30 % cheaper.
    """
    params, given = replay.load_parameters(map_file, None, 'localizer')
    stages = dict.fromkeys(STAGES, 0.0)
    accepted = 0
    pipeline = LocalizerPipeline(landmark_map(params), pipeline_config(params))
    with BagReader(bag) as reader, BagWriter(out, overwrite=True) as writer:
        decode = replay.make_decoder(reader.topics['/detections'].msgtype, params, given)
        read = replay.frame_reader(reader, decode)
        outputs = replay.OutputWriter(writer, params['map_frame'], image_size(params))
        raws = reader.raw_messages(['/detections'])
        clock = time.perf_counter
        while True:
            started = clock()
            raw = next(raws, None)
            read_at = clock()
            stages['bag read'] += read_at - started
            if raw is None:
                break
            frame = read(raw)
            framed_at = clock()
            result = pipeline.process(frame)
            solved_at = clock()
            stages['detection decode'] += framed_at - read_at
            stages['pipeline'] += solved_at - framed_at
            if not result.accepted:
                continue
            accepted += 1
            pose = published_pose(result)
            posed_at = clock()
            outputs.write(raw.log_time_ns, pose)
            stages['published pose'] += posed_at - solved_at
            stages['output encode+write'] += clock() - posed_at
    stages['accepted'] = accepted
    return stages


def time_calibrate_camera(frames: List[BenchFrame], the_map: LandmarkMap,
                          sample: int) -> float:
    """Return mean seconds of one cv2.calibrateCamera call per frame (single view)."""
    import cv2

    step = max(1, len(frames) // sample)
    chosen = frames[::step][:sample]
    object_points = the_map.positions.astype(np.float32)
    guess = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    started = time.perf_counter()
    for item in chosen:
        cv2.calibrateCamera([object_points], [item.frame.pixels.astype(np.float32)], IMAGE,
                            guess.copy(), np.zeros(5), flags=cv2.CALIB_USE_INTRINSIC_GUESS)
    return (time.perf_counter() - started) / len(chosen)


def run_mode(mode: str, frames: List[BenchFrame], the_map: LandmarkMap) -> dict:
    """Replay the frames end to end in one mode, print the stage table, return figures."""
    with tempfile.TemporaryDirectory() as folder:
        bag, out, map_file = f'{folder}/bench', f'{folder}/poses', f'{folder}/map.yaml'
        write_bag(bag, frames)
        write_params_file(map_file, the_map,
                          extra={'image_width': IMAGE[0], 'image_height': IMAGE[1],
                                 'mode': mode})
        started = time.perf_counter()
        report = replay.replay(replay.ReplayOptions(bag=bag, map_file=map_file, out=out))
        end_to_end = time.perf_counter() - started
        stages = time_stages(bag, map_file, f'{folder}/stage_poses')
    n = len(frames)
    print(f'\nmode {mode}: {n} frames, {LANDMARKS} landmarks each; {report.published} poses '
          'published')
    print(f'replay end to end (read + decode + pipeline + write): {end_to_end:.3f} s = '
          f'{n / end_to_end:,.0f} frames/s')
    rest = end_to_end - sum(v for k, v in stages.items() if k != 'accepted')
    for name, seconds in stages.items():
        if name != 'accepted':
            print(f'  {name:<20s} {seconds:8.3f} s  {1e3 * seconds / n:7.3f} ms/frame  '
                  f'{n / seconds:>10,.0f} frames/s')
    print(f'  {"setup + loop":<20s} {rest:8.3f} s  {1e3 * rest / n:7.3f} ms/frame  '
          '(remainder of end to end)')
    print(f'target >= 1,000 frames/s: {"met" if n / end_to_end >= 1000 else "NOT met"}')
    return {'mode': mode, 'frames': n, 'published': report.published,
            'frames_per_second': n / end_to_end}


def main(argv=None) -> int:
    """Run the benchmark in each mode and print the tables beside cv2.calibrateCamera."""
    parser = argparse.ArgumentParser(prog='bench.replay', description=__doc__.split('\n')[1])
    parser.add_argument('--frames', type=int, default=3000)
    parser.add_argument('--calibrate-sample', type=int, default=100)
    parser.add_argument('--mode', choices=('tracking', 'frame', 'both'), default='both',
                        help='the localizer mode(s) to replay with (default: both)')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    the_map, frames = make_frames(args.frames)
    modes = ('tracking', 'frame') if args.mode == 'both' else (args.mode,)
    results = [run_mode(mode, frames, the_map) for mode in modes]
    per_call = time_calibrate_camera(frames, the_map, args.calibrate_sample)
    n = args.frames
    print(f'\ncv2.calibrateCamera per frame: {1e3 * per_call:.2f} ms (mean of '
          f'{args.calibrate_sample}); for {n} frames {per_call * n:.2f} s = '
          f'{1 / per_call:,.0f} frames/s')
    for result in results:
        print(f"  replay, mode {result['mode']}: {result['frames_per_second']:,.0f} frames/s = "
              f"{result['frames_per_second'] * per_call:.1f} x cv2.calibrateCamera")
    return 0


if __name__ == '__main__':
    sys.exit(main())
