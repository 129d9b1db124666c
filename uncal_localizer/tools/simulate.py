"""
Write a simulated scenario as a rosbag2 MCAP bag, with its landmark map (ROS-free).

``python -m uncal_localizer.tools.simulate OUT --scenario NAME [--seed N] [--duration S]
[--rate HZ]`` writes the bag directory OUT with

* ``/detections``: sensor_msgs/msg/PointCloud2 (id, u, v) in the node's input contract,
  one per frame, empty when the detector saw nothing (dropouts keep their frame);
* ``/ground_truth/pose``: geometry_msgs/msg/PoseStamped, the camera optical frame in the
  map at the same stamp;

and OUT/map.yaml, a params file the localizer and replay read (the map plus
image_width/image_height). Log time = header stamp. ``--anonymous`` makes every landmark
anonymous (issue 19): the points carry id -1, ``--missed`` of them are lost and
``--clutter`` false ones added (``simulation.anonymous``); the map says
``all_anonymous: true``. ``--anonymous-share S`` makes that share of the landmarks
anonymous (a seeded choice; the map lists them in ``anonymous_ids``) and the rest keep their
ids: the identified ones start the track, the anonymous ones are associated by prediction.
With anonymous landmarks the bag also holds

* ``/ground_truth/association``: diagnostic_msgs/msg/DiagnosticArray, per frame the true
  landmark id of each anonymous detection in the message's order, -1 for clutter (key
  ``landmark_ids``, as the localizer's ``association`` output), which replay compares
  with what the localizer associated (``--ground-truth``).
"""

import argparse
from dataclasses import dataclass, replace
import os
import sys
from typing import Any, Optional

import numpy as np
from scipy.spatial.transform import Rotation

from ..anonymous import ASSOCIATION_TRUTH_TOPIC
from ..bags.writer import BagWriter
from ..detections.anonymous import encode_mixed_pointcloud
from ..detections.frame import DetectionFrame
from ..detections.pointcloud import encode_pointcloud
from ..maps.landmark_map import LandmarkMap, write_params_file
from ..simulation.anonymous import anonymize
from ..simulation.scenarios import build, Scenario, SCENARIOS, SimFrame

DETECTIONS_TOPIC = '/detections'
GROUND_TRUTH_TOPIC = '/ground_truth/pose'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
MAP_FILE = 'map.yaml'
CAMERA_FRAME = 'camera_optical'


@dataclass(frozen=True)
class SimulationSummary:
    """What was written."""

    bag: str
    map_file: str
    scenario: str
    frames: int
    empty_frames: int
    min_landmarks: int
    median_landmarks: float


class _Messages:
    """Build rosbags messages of the Jazzy typestore."""

    def __init__(self, typestore: Any):
        types = typestore.types
        self.time = types['builtin_interfaces/msg/Time']
        self.header = types['std_msgs/msg/Header']
        self.cloud = types['sensor_msgs/msg/PointCloud2']
        self.field = types['sensor_msgs/msg/PointField']
        self.pose_stamped = types['geometry_msgs/msg/PoseStamped']
        self.pose = types['geometry_msgs/msg/Pose']
        self.point = types['geometry_msgs/msg/Point']
        self.quaternion = types['geometry_msgs/msg/Quaternion']
        self.diagnostics = types[DIAGNOSTIC_ARRAY]
        self.status = types['diagnostic_msgs/msg/DiagnosticStatus']
        self.key_value = types['diagnostic_msgs/msg/KeyValue']

    def association_truth(self, stamp_ns: int, truth_ids: np.ndarray, map_frame: str) -> Any:
        """Return the true ids of a frame's anonymous detections (-1: clutter)."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        header = self.header(stamp=self.time(sec=int(sec), nanosec=int(nanosec)),
                             frame_id=map_frame)
        values = [self.key_value(key='stamp_ns', value=str(int(stamp_ns))),
                  self.key_value(key='landmark_ids',
                                 value=' '.join(str(int(i)) for i in truth_ids))]
        return self.diagnostics(header=header, status=[self.status(
            level=0, name='simulate: association truth', message='', hardware_id='camera',
            values=values)])

    def detections(self, frame: SimFrame) -> Any:
        detection = DetectionFrame(stamp_ns=frame.stamp_ns, frame_id=CAMERA_FRAME,
                                   ids=frame.ids, pixels=frame.pixels)
        return encode_pointcloud(detection, self.cloud, self.field,
                                 header_class=self.header, time_class=self.time)

    def truth(self, frame: SimFrame, map_frame: str) -> Any:
        rotation = frame.truth.rotation
        position = frame.truth.camera_position
        qx, qy, qz, qw = Rotation.from_matrix(rotation.T).as_quat()
        sec, nanosec = divmod(frame.stamp_ns, 1_000_000_000)
        header = self.header(stamp=self.time(sec=int(sec), nanosec=int(nanosec)),
                             frame_id=map_frame)
        pose = self.pose(position=self.point(x=float(position[0]), y=float(position[1]),
                                             z=float(position[2])),
                         orientation=self.quaternion(x=float(qx), y=float(qy), z=float(qz),
                                                     w=float(qw)))
        return self.pose_stamped(header=header, pose=pose)


def simulate(out: str, scenario: Scenario, seed: int = 0, *, compress: bool = True,
             overwrite: bool = False, anonymous: bool = False, clutter: float = 0.2,
             missed: float = 0.2, anonymous_share: Optional[float] = None
             ) -> SimulationSummary:
    """
    Write ``scenario`` (frames from ``seed``) to the bag directory ``out`` plus its map.

    ``anonymous``: all landmarks anonymous, with ``clutter`` and ``missed`` (see above);
    ``anonymous_share`` (0, 1]: that share of them (implies ``anonymous``). Raise
    ValueError for a share outside (0, 1].
    """
    the_map = scenario.landmark_map
    if anonymous_share is not None:
        if not 0.0 < anonymous_share <= 1.0:
            raise ValueError(f'anonymous_share must be in (0, 1]; got {anonymous_share}')
        anonymous = True
    if anonymous:
        chosen = the_map.ids
        if anonymous_share is not None and anonymous_share < 1.0:
            count = max(1, int(round(anonymous_share * len(chosen))))
            chosen = np.sort(np.random.default_rng([seed, 19, 1]).choice(
                chosen, count, replace=False))
        the_map = LandmarkMap(the_map.ids, the_map.positions, the_map.frame_id,
                              the_map.tags, anonymous_ids=chosen)
    rng = np.random.default_rng([seed, 19])
    with BagWriter(out, compress=compress, overwrite=overwrite) as writer:
        messages = _Messages(writer.typestore)
        writer.add_topic(DETECTIONS_TOPIC, 'sensor_msgs/msg/PointCloud2')
        writer.add_topic(GROUND_TRUTH_TOPIC, 'geometry_msgs/msg/PoseStamped')
        if anonymous:
            writer.add_topic(ASSOCIATION_TRUTH_TOPIC, DIAGNOSTIC_ARRAY)
        counts = []
        for frame in scenario.frames(seed):
            counts.append(len(frame.ids))
            if anonymous:
                sim = anonymize(frame, rng, the_map.anonymous_ids, scenario.image_size,
                                clutter=clutter, missed=missed, sigma_px=scenario.sigma_px,
                                frame_id=CAMERA_FRAME)
                cloud = encode_mixed_pointcloud(sim.detections, messages.cloud,
                                                messages.field, header_class=messages.header,
                                                time_class=messages.time)
                writer.write(ASSOCIATION_TRUTH_TOPIC, frame.stamp_ns,
                             messages.association_truth(frame.stamp_ns, sim.truth_ids,
                                                        scenario.landmark_map.frame_id))
            else:
                cloud = messages.detections(frame)
            writer.write(DETECTIONS_TOPIC, frame.stamp_ns, cloud)
            writer.write(GROUND_TRUTH_TOPIC, frame.stamp_ns,
                         messages.truth(frame, scenario.landmark_map.frame_id))
    map_file = os.path.join(out, MAP_FILE)
    width, height = scenario.image_size
    write_params_file(map_file, the_map,
                      extra={'image_width': int(width), 'image_height': int(height)})
    counts_array = np.asarray(counts or [0])
    return SimulationSummary(bag=out, map_file=map_file, scenario=scenario.name,
                             frames=len(counts), empty_frames=int(np.sum(counts_array == 0)),
                             min_landmarks=int(counts_array.min()),
                             median_landmarks=float(np.median(counts_array)))


def _parser() -> argparse.ArgumentParser:
    names = '\n'.join(f'  {name}: {text}' for name, (text, _) in SCENARIOS.items())
    parser = argparse.ArgumentParser(
        prog='simulate', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='Write a simulated scenario as a rosbag2 MCAP bag: /detections '
                    '(PointCloud2 id,u,v), /ground_truth/pose (PoseStamped of the camera '
                    'optical frame in the map) and OUT/map.yaml (the landmark map params).',
        epilog='Scenarios:\n' + names)
    parser.add_argument('out', metavar='OUT', help='bag directory to create')
    parser.add_argument('--scenario', default='smooth_zoom', choices=sorted(SCENARIOS),
                        help='scenario name (default smooth_zoom)')
    parser.add_argument('--seed', type=int, default=0, help='noise seed (default 0)')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help="seconds to simulate (default: the scenario's)")
    parser.add_argument('--rate', type=float, default=None, metavar='HZ',
                        help="frame rate (default: the scenario's)")
    parser.add_argument('--no-compress', action='store_true',
                        help='write uncompressed MCAP chunks (default zstd)')
    parser.add_argument('--overwrite', action='store_true', help='replace OUT if it exists')
    parser.add_argument('--anonymous', action='store_true',
                        help='landmarks without ids (id -1), with clutter and misses')
    parser.add_argument('--clutter', type=float, default=0.2,
                        help='false detections per true one with --anonymous (default 0.2)')
    parser.add_argument('--missed', type=float, default=0.2,
                        help='share of landmarks missed with --anonymous (default 0.2)')
    parser.add_argument('--anonymous-share', type=float, default=None, metavar='S',
                        help='make this share of the landmarks anonymous, the rest keep '
                             'their ids (implies --anonymous)')
    return parser


def main(argv: Optional[list] = None) -> int:
    """Run the simulator CLI; return 0, or 2 on bad arguments."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    scenario = build(args.scenario, args.duration)
    if args.rate is not None:
        if not args.rate > 0:
            print(f'simulate: --rate must be > 0; got {args.rate}', file=sys.stderr)
            return 2
        scenario = replace(scenario, rate_hz=args.rate)
    if not scenario.duration_s > 0:
        print(f'simulate: --duration must be > 0; got {scenario.duration_s}', file=sys.stderr)
        return 2
    try:
        summary = simulate(args.out, scenario, args.seed, compress=not args.no_compress,
                           overwrite=args.overwrite, anonymous=args.anonymous,
                           clutter=args.clutter, missed=args.missed,
                           anonymous_share=args.anonymous_share)
    except ValueError as error:
        print(f'simulate: {error}', file=sys.stderr)
        return 2
    except FileExistsError as error:
        print(f'simulate: {error} (use --overwrite)', file=sys.stderr)
        return 2
    print(f'wrote {summary.bag}: scenario {summary.scenario}, {summary.frames} frames '
          f'({summary.empty_frames} without detections, landmarks per frame min '
          f'{summary.min_landmarks}, median {summary.median_landmarks:g}); map '
          f'{summary.map_file}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
