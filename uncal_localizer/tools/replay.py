"""
Run the localizer pipeline offline over a recorded bag, deterministically (ROS-free).

``python -m uncal_localizer.tools.replay BAG [BAG ...] --map MAP.yaml --out OUT
[--params PARAMS.yaml] [--detections-topic /detections] [--ground-truth TOPIC]
[--plot FILE.png] [--node-name localizer] [--overwrite] [--jobs N] [--expect FILE.yaml]
[--summary-md FILE.md] [--summary-json FILE.json]``

The SAME :class:`uncal_localizer.pipeline.LocalizerPipeline` the live node runs is fed
every detections message in log-time order, as fast as the CPU allows. Accepted poses go
to OUT, a rosbag2 MCAP directory, on /pose (PoseStamped), /pose_with_covariance and
/camera_info, stamped with the detection stamps and framed in map_frame, exactly as the
node publishes them. With ``--ground-truth`` (PoseStamped of the camera optical frame in
the map) estimates are matched to truth by stamp and the position / rotation errors
(median, p95, RMS), the camera-centre NEES of the published covariance (mean, median,
share above chi2_3's 99.9 % point) and the availability (frames with a published pose /
frames) printed.

A bag file cut short (no summary or footer) is replayed up to its last complete message,
and the report says so (``RECOVERED ...: recovered N messages; file ends inside a chunk
at byte ...``). Several bags, a folder of bags, ``--jobs``, ``--expect`` (thresholds for
CI) and the summary table are :mod:`uncal_localizer.tools.batch`'s.

Exit codes: 0 done, 1 a bag missed an ``--expect`` threshold, 2 bad input (missing bag,
bad map or params, absent topic, bad expectations; in a batch, any bag that failed).
This module never imports rclpy.
"""

import argparse
from dataclasses import dataclass, field
import os
import sys
import time
from typing import Any, Callable, Dict, List, Optional

import numpy as np
from scipy.spatial.transform import Rotation

from ..anonymous import ASSOCIATION_TOPIC, ASSOCIATION_TRUTH_TOPIC, association_values
from ..bags.cdr import (CAMERA_INFO, CloudFrameReader, decode_pointcloud2,
                        has_jazzy_pointcloud2, OutputEncoder, POINT_CLOUD2, POSE_STAMPED,
                        POSE_WITH_COVARIANCE_STAMPED)
from ..bags.reader import BagError, BagReader, RawMessage
from ..bags.recovery import Recovery
from ..bags.writer import BagWriter
from ..core.pose_radial import RADIAL_FLAG
from ..detections.errors import MalformedMessageError
from ..detections.frame import NANOSECONDS_PER_SECOND
from ..detections.pointcloud import decode_pointcloud
from ..localizer_config import (detection_decoder, image_size, landmark_map,
                                load_anonymous_index, localizer_parameters, pipeline_config)
from ..maps.landmark_map import load_params_file, MapError
from ..nav.outputs import published_pose, PublishedPose
from ..pipeline import FrameResult, LocalizerPipeline

# Recorded message type -> the node's input_type parameter value.
INPUT_TYPES = {
    'sensor_msgs/msg/PointCloud2': 'pointcloud2',
    'apriltag_msgs/msg/AprilTagDetectionArray': 'apriltag',
    'vision_msgs/msg/Detection2DArray': 'detection2d',
}
POSE_TOPIC = '/pose'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
DIAGNOSTIC_STATUS = 'diagnostic_msgs/msg/DiagnosticStatus'
KEY_VALUE = 'diagnostic_msgs/msg/KeyValue'
HEADER = 'std_msgs/msg/Header'
TIME = 'builtin_interfaces/msg/Time'
COVARIANCE_TOPIC = '/pose_with_covariance'
CAMERA_INFO_TOPIC = '/camera_info'


class ReplayInputError(ValueError):
    """The bag, map, params or topic choice cannot be replayed; the message says why."""


@dataclass(frozen=True)
class ErrorStats:
    """Median, 95th percentile and RMS of a list of errors (NaN when empty)."""

    median: float
    p95: float
    rms: float
    count: int

    @classmethod
    def of(cls, values: np.ndarray) -> 'ErrorStats':
        """Summarise ``values``."""
        values = np.asarray(values, float)
        if values.size == 0:
            return cls(float('nan'), float('nan'), float('nan'), 0)
        return cls(float(np.median(values)), float(np.percentile(values, 95)),
                   float(np.sqrt(np.mean(values ** 2))), int(values.size))


# chi2 with 3 dof at 99.9 %: a camera-centre NEES above it is a 1-in-1000 event for an
# honest covariance.
NEES_LIMIT_3DOF = 16.27


@dataclass(frozen=True)
class NeesStats:
    """
    Camera-centre NEES against ground truth: (c - c_true)^T P_c^-1 (c - c_true), 3 dof.

    An honest covariance gives mean 3 and about 0.1 % of the estimates above
    NEES_LIMIT_3DOF; a mean far above 3 means the published covariance understates the
    error (the pose is claimed more precise than it is).
    """

    mean: float
    median: float
    share_above_limit: float
    count: int

    @classmethod
    def of(cls, values: np.ndarray) -> 'NeesStats':
        """Summarise ``values`` (NaN when empty)."""
        values = np.asarray(values, float)
        if values.size == 0:
            return cls(float('nan'), float('nan'), float('nan'), 0)
        return cls(float(values.mean()), float(np.median(values)),
                   float(np.mean(values > NEES_LIMIT_3DOF)), int(values.size))


@dataclass(frozen=True)
class AssociationCheck:
    """
    The associations made against the true ones, over the frames with both.

    ``right`` / ``wrong``: associations naming the true landmark / another one (clutter
    associated included); ``true_detections``: anonymous detections of a real landmark.
    """

    frames: int
    right: int
    wrong: int
    true_detections: int

    @property
    def correct(self) -> float:
        """Return the share of the associations made that name the true landmark."""
        made = self.right + self.wrong
        return self.right / made if made else 1.0

    @property
    def recall(self) -> float:
        """Return the share of the true anonymous detections associated correctly."""
        return self.right / self.true_detections if self.true_detections else 1.0


@dataclass
class ReplayReport:
    """What a replay did; errors are filled when ground truth was given."""

    frames: int = 0
    published: int = 0
    malformed: int = 0
    wall_time_s: float = 0.0
    pipeline_time_s: float = 0.0
    poses: List[PublishedPose] = field(default_factory=list)
    frame_stamps: List[int] = field(default_factory=list)
    truth_frames: int = 0
    position_error_m: Optional[ErrorStats] = None
    rotation_error_deg: Optional[ErrorStats] = None
    position_nees: Optional['NeesStats'] = None
    errors: Dict[int, tuple] = field(default_factory=dict)
    truth_positions: List[np.ndarray] = field(default_factory=list)
    rejections: Dict[str, int] = field(default_factory=dict)
    recovered: List[Recovery] = field(default_factory=list)
    """One entry per bag file that was cut short and read up to its last complete message."""
    distortion_flagged: int = 0
    anonymous_detections: int = 0
    associated: int = 0
    associations: Dict[int, np.ndarray] = field(default_factory=dict)
    """Per frame stamp the map id each anonymous detection was associated with, or -1."""
    association_truth: Optional['AssociationCheck'] = None
    """Associations against the bag's ASSOCIATION_TRUTH_TOPIC (with --ground-truth)."""

    @property
    def is_recovered(self) -> bool:
        """Return True when (part of) the bag was recovered from files cut short."""
        return bool(self.recovered)

    @property
    def availability(self) -> float:
        """Return frames with a published pose / frames."""
        return self.published / self.frames if self.frames else 0.0

    @property
    def frames_per_second(self) -> float:
        """Return frames replayed per wall-clock second (read, solve, write)."""
        return self.frames / self.wall_time_s if self.wall_time_s > 0 else 0.0


@dataclass(frozen=True)
class ReplayOptions:
    """The replay's inputs (the CLI's arguments)."""

    bag: str
    map_file: str
    out: Optional[str] = None
    params_file: Optional[str] = None
    detections_topic: str = '/detections'
    ground_truth_topic: Optional[str] = None
    plot: Optional[str] = None
    node_name: str = 'localizer'
    overwrite: bool = False


def load_parameters(map_file: str, params_file: Optional[str], node_name: str) -> tuple:
    """Return (resolved localizer parameters, the names given) from the map + params files."""
    given: Dict[str, Any] = {}
    for path in (map_file, params_file):
        if path is None:
            continue
        if not os.path.isfile(path):
            raise ReplayInputError(f'params file {path} does not exist')
        try:
            given.update(load_params_file(path, node_name))
        except MapError as error:
            raise ReplayInputError(str(error)) from None
    try:
        return localizer_parameters(given), set(given)
    except ValueError as error:
        raise ReplayInputError(f'bad parameter: {error}') from None


def make_decoder(msgtype: str, params: dict, given: set) -> Callable[[Any], Any]:
    """Return the detection decoder for the recorded ``msgtype``, as the node would use."""
    kind = INPUT_TYPES.get(msgtype)
    if kind is None:
        raise ReplayInputError(f'detections of type {msgtype} are not supported; expected '
                               + ', '.join(INPUT_TYPES))
    if 'input_type' in given and params['input_type'] != kind:
        raise ReplayInputError(f"input_type is '{params['input_type']}' but the topic "
                               f'carries {msgtype} ({kind})')
    return detection_decoder({**params, 'input_type': kind})


def message_reader(reader: BagReader) -> Callable[[RawMessage], Any]:
    """
    Return the raw message -> message function replay reads detections with.

    PointCloud2 comes straight from its CDR bytes (:func:`bags.cdr.decode_pointcloud2`,
    named tuples that decode_pointcloud reads like rosbags' classes) when the reader's
    typestore defines it as ROS 2 Jazzy does; every other type, and bytes that function
    defers on, go to ``reader.deserialize`` (rosbags), which decodes or raises BagError.
    """
    direct = has_jazzy_pointcloud2(reader.typestore)
    limit = reader.typestore.max_sequence_length

    def read(raw: RawMessage) -> Any:
        if direct and raw.msgtype == POINT_CLOUD2:
            msg = decode_pointcloud2(raw.data, limit)
            if msg is not None:
                return msg
        return reader.deserialize(raw.data, raw.msgtype)

    return read


def frame_reader(reader: BagReader, decode: Callable[[Any], Any],
                 direct: Optional[CloudFrameReader] = None) -> Callable[[RawMessage], Any]:
    """
    Return the raw message -> DetectionFrame function replay reads detections with.

    ``decode`` is make_decoder's. PointCloud2 that decode_pointcloud (the node's decoder
    for it) would read goes from its CDR bytes to the frame in one step
    (:class:`bags.cdr.CloudFrameReader`, which skips the layout checks while the layout
    repeats) when the typestore defines the type as ROS 2 Jazzy does; everything else is
    read by :func:`message_reader` and decoded by ``decode``. Raises what they raise.
    ``direct``: the CloudFrameReader to use (to read its counts), else a new one.
    """
    read = message_reader(reader)
    if decode is not decode_pointcloud or not has_jazzy_pointcloud2(reader.typestore):
        return lambda raw: decode(read(raw))
    if direct is None:
        direct = CloudFrameReader(reader.typestore.max_sequence_length)

    def frame(raw: RawMessage) -> Any:
        if raw.msgtype == POINT_CLOUD2:
            found = direct(raw.data)
            if found is not None:
                return found
        return decode(read(raw))

    return frame


class OutputWriter:
    """
    Write the node's three output messages for each accepted frame (as ros/conversions).

    The messages are encoded straight to CDR by :class:`OutputEncoder` (byte-identical to
    rosbags' serialiser, some fifteen times faster), with the stamp of the detections and
    the map frame: PoseStamped and PoseWithCovarianceStamped of the camera optical frame,
    CameraInfo with the estimated K, P = [K | 0], each pose's distortion model and D
    (plumb_bob: estimated or zero; equidistant where the fisheye lens was estimated, by
    fisheye1 / fisheye2 or by auto; a known lens's own), identity R. One encoder per
    (model, coefficient count) met, as ``auto`` may publish either model in one bag.
    """

    def __init__(self, writer: BagWriter, map_frame: str, size: Optional[tuple]):
        self.writer = writer
        self.map_frame = map_frame
        self.size = size
        self.encoder = OutputEncoder(map_frame, size)
        self._encoders = {('plumb_bob', 5): self.encoder}

    def _encoder(self, model: str, count: int) -> OutputEncoder:
        """Return the encoder of CameraInfo with ``model`` and ``count`` coefficients."""
        key = (model, count)
        if key not in self._encoders:
            self._encoders[key] = OutputEncoder(self.map_frame, self.size, model, count)
        return self._encoders[key]

    def write_association(self, log_time_ns: int, result: FrameResult) -> None:
        """Append the frame's association as a diagnostic_msgs/DiagnosticArray."""
        types = self.writer.typestore.types
        sec, nanosec = divmod(result.stamp_ns, NANOSECONDS_PER_SECOND)
        header = types[HEADER](stamp=types[TIME](sec=sec, nanosec=nanosec),
                               frame_id=self.map_frame)
        values = [types[KEY_VALUE](key=k, value=v)
                  for k, v in association_values(result.association, result.stamp_ns)]
        status = types[DIAGNOSTIC_STATUS](level=0 if result.accepted else 1,
                                          name='uncal_localizer: association',
                                          message=result.association.status,
                                          hardware_id='camera', values=values)
        self.writer.write(ASSOCIATION_TOPIC, log_time_ns,
                          types[DIAGNOSTIC_ARRAY](header=header, status=[status]),
                          DIAGNOSTIC_ARRAY)

    def write(self, log_time_ns: int, pose: PublishedPose) -> None:
        """Append the three messages of ``pose`` at ``log_time_ns``."""
        sec, nanosec = divmod(pose.stamp_ns, NANOSECONDS_PER_SECOND)
        values = pose.position.tolist() + pose.quaternion.tolist()
        encoder, write = self.encoder, self.writer.write_raw
        write(POSE_TOPIC, log_time_ns, encoder.pose_stamped(sec, nanosec, values),
              POSE_STAMPED)
        write(COVARIANCE_TOPIC, log_time_ns, encoder.pose_with_covariance_stamped(
            sec, nanosec, values, pose.covariance.tolist()), POSE_WITH_COVARIANCE_STAMPED)
        d = pose.distortion_values()
        info = self._encoder(pose.distortion_model if pose.distortion else 'plumb_bob', len(d))
        write(CAMERA_INFO_TOPIC, log_time_ns, info.camera_info(
            sec, nanosec, pose.camera_matrix_values(), pose.projection_matrix_values(), d),
            CAMERA_INFO)


def replay(options: ReplayOptions) -> ReplayReport:
    """Replay the bag; raise ReplayInputError on bad input, return the report."""
    params, given = load_parameters(options.map_file, options.params_file, options.node_name)
    try:
        the_map = landmark_map(params)
    except MapError as error:
        raise ReplayInputError(f'bad landmark map {options.map_file}: {error}') from None
    try:
        reader = BagReader(options.bag)
    except BagError as error:
        raise ReplayInputError(str(error)) from None
    with reader:
        topic = _require_topic(reader, options.detections_topic, 'detections')
        if options.ground_truth_topic is not None:
            _require_topic(reader, options.ground_truth_topic, 'ground truth')
        decode = make_decoder(topic.msgtype, params, given)
        try:
            index = load_anonymous_index(params, the_map, options.map_file)
        except ValueError as error:
            raise ReplayInputError(str(error)) from None
        pipeline = LocalizerPipeline(the_map, pipeline_config(params), index=index)
        report = ReplayReport(recovered=reader.recovered)
        started = time.perf_counter()
        if options.out is not None:
            try:
                writer = BagWriter(options.out, overwrite=options.overwrite)
            except FileExistsError as error:
                raise ReplayInputError(f'{error} (use --overwrite)') from None
            with writer:
                outputs = OutputWriter(writer, params['map_frame'], image_size(params))
                _run(reader, topic.name, decode, pipeline, report, outputs.write,
                     outputs.write_association if the_map.has_anonymous else None)
        else:
            _run(reader, topic.name, decode, pipeline, report, None)
        report.wall_time_s = time.perf_counter() - started
        if options.ground_truth_topic is not None:
            _evaluate(report, _read_truth(reader, options.ground_truth_topic))
            if ASSOCIATION_TRUTH_TOPIC in reader.topics and the_map.has_anonymous:
                report.association_truth = _check_associations(
                    report.associations, _read_association_truth(reader))
    if options.plot:
        plot_report(report, options.plot)
    return report


def _require_topic(reader: BagReader, name: str, what: str) -> Any:
    info = reader.topics.get(name)
    if info is None:
        cut = ''.join(f'\n(cut short: {item.describe()})' for item in reader.recovered)
        raise ReplayInputError(f'{what} topic {name} is not in {reader.path}; available '
                               f'topics:\n{reader.describe_topics()}{cut}')
    return info


def _run(reader: BagReader, topic: str, decode: Callable, pipeline: LocalizerPipeline,
         report: ReplayReport, sink: Optional[Callable[[int, PublishedPose], None]],
         association_sink: Optional[Callable[[int, FrameResult], None]] = None) -> None:
    """
    Feed every message of ``topic`` to the pipeline; hand accepted poses to ``sink``.

    ``association_sink`` gets every frame's result that carries an association.
    """
    read = frame_reader(reader, decode)
    for raw in reader.raw_messages([topic]):
        report.frames += 1
        try:
            frame = read(raw)
        except MalformedMessageError:
            report.malformed += 1
            continue
        solve_started = time.perf_counter()
        result = pipeline.process_detections(frame)
        report.pipeline_time_s += time.perf_counter() - solve_started
        report.frame_stamps.append(result.stamp_ns)
        if result.association is not None:
            report.anonymous_detections += len(result.association.landmark_ids)
            report.associated += result.association.associated
            report.associations[result.stamp_ns] = result.association.landmark_ids
            if association_sink is not None:
                association_sink(raw.log_time_ns, result)
        if result.flags and RADIAL_FLAG in result.flags:
            report.distortion_flagged += 1
        if not result.accepted:
            key = _reason_key(result.rejected_reason) or 'no reason given'
            report.rejections[key] = report.rejections.get(key, 0) + 1
            continue
        pose = published_pose(result)
        report.published += 1
        report.poses.append(pose)
        if sink is not None:
            sink(raw.log_time_ns, pose)


def _reason_key(reason: str) -> str:
    """Group rejection messages by their wording without the numbers."""
    words = [word for word in reason.split() if not any(ch.isdigit() for ch in word)]
    return ' '.join(words[:6])


def _read_truth(reader: BagReader, topic: str) -> Dict[int, tuple]:
    truth = {}
    for message in reader.messages([topic]):
        msg = message.msg
        pose = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        q = pose.orientation
        truth[stamp] = (np.array([pose.position.x, pose.position.y, pose.position.z]),
                        Rotation.from_quat([q.x, q.y, q.z, q.w]))
    return truth


def _read_association_truth(reader: BagReader) -> Dict[int, np.ndarray]:
    """Return per stamp the true ids of the anonymous detections (the simulator's topic)."""
    truth = {}
    for message in reader.messages([ASSOCIATION_TRUTH_TOPIC]):
        msg = message.msg
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            truth[stamp] = np.array([int(v) for v in values.get('landmark_ids', '').split()],
                                    dtype=np.int64)
    return truth


def _check_associations(made: Dict[int, np.ndarray],
                        truth: Dict[int, np.ndarray]) -> AssociationCheck:
    """Compare the associations with the truth, frame by frame (same detection order)."""
    frames = right = wrong = true_detections = 0
    for stamp, ids in made.items():
        true_ids = truth.get(stamp)
        if true_ids is None or len(true_ids) != len(ids):
            continue
        frames += 1
        matched = ids >= 0
        right += int(np.count_nonzero(ids[matched] == true_ids[matched]))
        wrong += int(np.count_nonzero(ids[matched] != true_ids[matched]))
        true_detections += int(np.count_nonzero(true_ids >= 0))
    return AssociationCheck(frames, right, wrong, true_detections)


def _evaluate(report: ReplayReport, truth: Dict[int, tuple]) -> None:
    report.truth_frames = sum(1 for stamp in report.frame_stamps if stamp in truth)
    report.truth_positions = [truth[stamp][0] for stamp in sorted(truth)]
    position_errors, rotation_errors, nees = [], [], []
    for pose in report.poses:
        if pose.stamp_ns not in truth:
            continue
        true_position, true_rotation = truth[pose.stamp_ns]
        position_error = float(np.linalg.norm(pose.position - true_position))
        rotation_error = float(np.degrees(
            (Rotation.from_quat(pose.quaternion) * true_rotation.inv()).magnitude()))
        report.errors[pose.stamp_ns] = (position_error, rotation_error)
        value = _position_nees(pose, true_position)
        if value is not None:
            nees.append(value)
        position_errors.append(position_error)
        rotation_errors.append(rotation_error)
    report.position_error_m = ErrorStats.of(np.array(position_errors))
    report.rotation_error_deg = ErrorStats.of(np.array(rotation_errors))
    report.position_nees = NeesStats.of(np.array(nees))


def _position_nees(pose: PublishedPose, true_position: np.ndarray) -> Optional[float]:
    """Return the camera-centre NEES of ``pose``, None when its covariance is not SPD."""
    difference = pose.position - true_position
    covariance = np.asarray(pose.covariance, float).reshape(6, 6)[:3, :3]
    try:
        factor = np.linalg.cholesky(covariance)
    except np.linalg.LinAlgError:
        return None
    whitened = np.linalg.solve(factor, difference)
    return float(whitened @ whitened)


def format_report(report: ReplayReport) -> str:
    """Return the human-readable summary the CLI prints."""
    lines = [f'RECOVERED {item.describe()}' for item in report.recovered]
    lines += [f'frames: {report.frames} ({report.malformed} malformed)',
              f'published poses: {report.published} (availability '
              f'{100.0 * report.availability:.1f} %)',
              f'replay: {report.wall_time_s:.3f} s ({report.frames_per_second:.0f} frames/s; '
              f'pipeline {report.pipeline_time_s:.3f} s)']
    for reason, count in sorted(report.rejections.items(), key=lambda kv: -kv[1]):
        lines.append(f'  rejected {count}x: {reason}')
    if report.distortion_flagged:
        lines.append(f'  {report.distortion_flagged} frames flagged: a pinhole fit left a '
                     'radial pattern (distortion auto re-estimates the lens after them; none '
                     'does not: set auto, or distortion_coefficients for a known lens)')
    if report.anonymous_detections:
        lines.append(f'anonymous detections: {report.anonymous_detections}, associated '
                     f'{report.associated} ({ASSOCIATION_TOPIC} in the output bag)')
    check = report.association_truth
    if check is not None:
        lines.append(f'association against {ASSOCIATION_TRUTH_TOPIC} ({check.frames} frames): '
                     f'{100 * check.correct:.2f} % of {check.right + check.wrong} correct, '
                     f'{100 * check.recall:.1f} % of {check.true_detections} true detections '
                     'associated')
    if report.position_error_m is not None:
        p, r = report.position_error_m, report.rotation_error_deg
        lines += [f'ground truth: {len(report.errors)} estimates matched by stamp '
                  f'({report.truth_frames} frames have truth)',
                  f'position error [m]: median {p.median:.4f}  p95 {p.p95:.4f}  '
                  f'RMS {p.rms:.4f}',
                  f'rotation error [deg]: median {r.median:.4f}  p95 {r.p95:.4f}  '
                  f'RMS {r.rms:.4f}']
        nees = report.position_nees
        if nees is not None and nees.count:
            lines.append(f'camera-centre NEES (3 dof, honest: mean 3): mean {nees.mean:.2f}  '
                         f'median {nees.median:.2f}  above {NEES_LIMIT_3DOF} (chi2_3 '
                         f'99.9 %): {100.0 * nees.share_above_limit:.1f} %')
    return '\n'.join(lines)


def plot_report(report: ReplayReport, path: str) -> None:
    """Plot trajectory (top view), error over time and focal length over time to ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    start = report.frame_stamps[0] if report.frame_stamps else 0
    t = np.array([(p.stamp_ns - start) * 1e-9 for p in report.poses])
    xyz = np.array([p.position for p in report.poses]).reshape(-1, 3)
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    if report.truth_positions:
        truth_xyz = np.array(report.truth_positions)
        axes[0].plot(truth_xyz[:, 0], truth_xyz[:, 1], '-', color='0.6', label='truth')
    axes[0].plot(xyz[:, 0], xyz[:, 1], '.', markersize=3, label='estimate')
    axes[0].legend()
    axes[0].set(title='trajectory (top view)', xlabel='x [m]', ylabel='y [m]', aspect='equal')
    if report.errors:
        stamps = sorted(report.errors)
        te = np.array([(s - start) * 1e-9 for s in stamps])
        axes[1].plot(te, [report.errors[s][0] for s in stamps], label='position [m]')
        twin = axes[1].twinx()
        twin.plot(te, [report.errors[s][1] for s in stamps], color='tab:red',
                  label='rotation [deg]')
        twin.set_ylabel('rotation error [deg]', color='tab:red')
    axes[1].set(title='error over time', xlabel='t [s]', ylabel='position error [m]')
    axes[2].plot(t, [p.fx for p in report.poses], label='fx')
    axes[2].plot(t, [p.fy for p in report.poses], label='fy')
    axes[2].set(title='estimated focal length', xlabel='t [s]', ylabel='px')
    axes[2].legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='replay', description='Run the localizer pipeline offline over bags and write '
        'their poses to new bags (/pose, /pose_with_covariance, /camera_info); many bags in '
        'parallel, with a summary and pass/fail thresholds.',
        epilog='exit codes: 0 done (every expectation met), 1 a bag missed a threshold of '
        '--expect, 2 bad input (bad arguments or expectations, a bag that cannot be '
        'replayed).')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='rosbag2 directory or .mcap file, or a folder of bags')
    parser.add_argument('--map', required=True, metavar='MAP.yaml',
                        help="landmark map params file (as the node reads); '{bag}' and "
                        "'{name}' are replaced by each bag's path and name")
    parser.add_argument('--out', metavar='OUT', help='bag directory to write the poses to '
                        '(with several bags: a folder receiving one bag per input)')
    parser.add_argument('--params', metavar='PARAMS.yaml',
                        help="the node's params file (may be the map file; '{bag}' as --map)")
    parser.add_argument('--detections-topic', default='/detections', metavar='TOPIC')
    parser.add_argument('--ground-truth', metavar='TOPIC',
                        help='PoseStamped of the camera optical frame in the map')
    parser.add_argument('--plot', metavar='FILE.png', help='write a summary plot (with '
                        'several bags: a folder receiving NAME.png per bag)')
    parser.add_argument('--node-name', default='localizer',
                        help='node whose section of the params files applies')
    parser.add_argument('--overwrite', action='store_true', help='replace OUT if it exists')
    parser.add_argument('--jobs', type=int, default=1, metavar='N',
                        help='bags replayed at once, in worker processes (default 1)')
    parser.add_argument('--expect', metavar='FILE.yaml',
                        help='thresholds per bag or glob; a bag that misses one exits 1')
    parser.add_argument('--summary-md', metavar='FILE.md', help='write the per-bag table')
    parser.add_argument('--summary-json', metavar='FILE.json',
                        help='write the per-bag figures and totals as JSON')
    return parser


def main(argv: Optional[list] = None) -> int:
    """Run the replay CLI; return 0, 1 when a bag regressed (--expect), 2 on bad input."""
    from .batch import run_cli

    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    template = ReplayOptions(bag='', map_file=args.map, out=args.out,
                             params_file=args.params, detections_topic=args.detections_topic,
                             ground_truth_topic=args.ground_truth, plot=args.plot,
                             node_name=args.node_name, overwrite=args.overwrite)
    return run_cli(args, template)


if __name__ == '__main__':
    from ..nodes.executables import limit_blas_threads
    limit_blas_threads()
    sys.exit(main())
