"""
Fuzzing every input path: each ends in its module's documented error, never another one.

Paths and their documented errors: PointCloud2 / AprilTag / Detection2D decoding
(MalformedMessageError), params YAML -> map and parameters (MapError, ParameterError),
bags (BagError), and LocalizerPipeline.process (never raises; an accepted estimate is
finite). test_detections_pointcloud.py fuzzes small duck-typed layouts; here the messages
are typed (rosbags, CDR round-tripped), sizes go to the uint32 limits, and valid messages
are corrupted after the fact.

A bug the fuzzing finds goes into KNOWN_BUGS (exception type and the function that
raised it) with a strict xfail reproduction, so the fuzz tests keep catching new ones;
the test_fixed_* reproductions below are the bugs found and fixed so far.
"""

import dataclasses
import math
from pathlib import Path
import shutil
import tempfile
import traceback
from types import SimpleNamespace

from hypothesis import event, given, HealthCheck, settings, strategies as st
from msg_definitions import make_typestore, round_trip
import numpy as np
import pytest
from uncal_localizer.bags import BagError, BagReader
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.synthetic import look_at, random_scene
from uncal_localizer.detections.apriltag import decode_apriltag
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import decode_pointcloud, encode_pointcloud
from uncal_localizer.detections.vision import decode_detection2d
from uncal_localizer.localizer_config import (landmark_map, localizer_parameters,
                                              pipeline_config)
from uncal_localizer.maps.landmark_map import LandmarkMap, load_params_file, MapError
from uncal_localizer.parameters import ParameterError
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig, STATE_TRACKING
import yaml

TYPESTORE = make_typestore()
T = TYPESTORE.types
DATA = Path(__file__).parent / 'data'
UINT32_MAX = 2 ** 32 - 1

# Bounded, reproducible runs: the whole file stays well under 30 s on a shared 2-core box.
FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much,
                                       HealthCheck.function_scoped_fixture])

# bug id -> (exception type names, a function name on the raising traceback).
KNOWN_BUGS: dict = {}  # every bug the fuzzing found is fixed; add new ones here


def known_bug(error: BaseException) -> str:
    """Return the KNOWN_BUGS entry ``error`` is an instance of, or '' for a new bug."""
    names = {frame.name for frame in traceback.extract_tb(error.__traceback__)}
    for bug, (types, function) in KNOWN_BUGS.items():
        if type(error).__name__ in types and function in names:
            return bug
    return ''


def expect_only(documented, call):
    """Run ``call``; return its result, or None on a documented (or known-bug) error."""
    try:
        return call()
    except documented:
        return None
    except Exception as error:  # noqa: B902 - the point: nothing else may escape
        if known_bug(error):
            return None
        raise AssertionError(f'undocumented {type(error).__name__}: {error}') from error


# Raw garbage of every kind a duck-typed (or broken) message attribute can hold.
GARBAGE = st.one_of(
    st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
    st.binary(max_size=9), st.lists(st.integers(-300, 300), max_size=6),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.builds(lambda: object()), st.builds(lambda: np.zeros((2, 2))),
    st.sampled_from([np.float32('nan'), np.int64(-1), np.uint64(2 ** 64 - 1),
                     np.bool_(True), np.complex128(1j), float('inf')]))


def header(sec=3, nanosec=4):
    """Build a rosbags std_msgs/Header."""
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=sec, nanosec=nanosec), frame_id='camera')


def namespace(value):
    """Turn a rosbags message tree into mutable SimpleNamespaces (lists stay lists)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return SimpleNamespace(**{f.name: namespace(getattr(value, f.name))
                                  for f in dataclasses.fields(value)
                                  if not f.name.startswith('__')})
    if isinstance(value, list):
        return [namespace(item) for item in value]
    return value


def attribute_paths(value, prefix=()):
    """Yield the path (attribute names / list indices) of every node under ``value``."""
    if isinstance(value, SimpleNamespace):
        for name, child in vars(value).items():
            yield prefix + (name,)
            yield from attribute_paths(child, prefix + (name,))
    elif isinstance(value, list):
        for index, child in enumerate(value):
            yield prefix + (index,)
            yield from attribute_paths(child, prefix + (index,))


def replace_at(tree, path, new):
    """Replace (or, with new=DELETE, remove) the node at ``path``."""
    parent = tree
    for step in path[:-1]:
        parent = parent[step] if isinstance(parent, list) else getattr(parent, step)
    last = path[-1]
    if isinstance(parent, list):
        parent[last] = new
    elif new is DELETE:
        delattr(parent, last)
    else:
        setattr(parent, last, new)


DELETE = object()


def check_frame(frame: DetectionFrame, candidates=None) -> None:
    """Assert the DetectionFrame invariants every decoder promises."""
    assert isinstance(frame, DetectionFrame)
    assert frame.ids.dtype == np.int64 and np.all(frame.ids >= 0)
    assert len(np.unique(frame.ids)) == len(frame)
    assert frame.pixels.shape == (len(frame), 2) and np.all(np.isfinite(frame.pixels))
    if frame.sigmas is not None:
        assert np.all(np.isfinite(frame.sigmas) & (frame.sigmas > 0))
    if candidates is not None:
        assert frame.n_received == candidates, (frame.n_received, candidates)


# PointCloud2 ---------------------------------------------------------------------------

SPECIAL = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308, -1e-320, 5e-324, 3.4e38])


@st.composite
def valid_clouds(draw):
    """Draw a contract-conforming rosbags PointCloud2 with hostile point content."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    n = draw(st.integers(0, 40))
    ids = rng.integers(-3, 12, n) if draw(st.booleans()) else rng.integers(0, 2 ** 31 - 1, n)
    pixels = rng.uniform(-1e4, 1e4, (n, 2))
    mask = rng.random((n, 2)) < draw(st.sampled_from([0.0, 0.2, 0.9]))
    pixels[mask] = rng.choice(SPECIAL, int(mask.sum()))
    sigmas = None
    if draw(st.booleans()):
        sigmas = rng.choice(np.r_[SPECIAL, -1.0, 0.5, 2.0], n)
    msg = encode_pointcloud(
        DetectionFrame(1, 'c', np.arange(n), np.zeros((n, 2)),
                       None if sigmas is None else np.ones(n)),
        T['sensor_msgs/msg/PointCloud2'], T['sensor_msgs/msg/PointField'],
        header_class=T['std_msgs/msg/Header'], time_class=T['builtin_interfaces/msg/Time'],
        float_datatype=draw(st.sampled_from([7, 8])), big_endian=draw(st.booleans()))
    # Overwrite the payload with the hostile values (a DetectionFrame cannot hold them).
    order = '>' if msg.is_bigendian else '<'
    code = {7: 'f4', 8: 'f8'}[msg.fields[1].datatype]
    names = [f.name for f in msg.fields]
    dtype = np.dtype({'names': names, 'formats': [order + 'i4'] + [order + code] * (
        len(names) - 1), 'offsets': [f.offset for f in msg.fields],
        'itemsize': msg.point_step})
    points = np.zeros(n, dtype)
    with np.errstate(over='ignore', invalid='ignore'):  # 1e308 -> inf in FLOAT32 is wanted
        points['id'], points['u'], points['v'] = ids, pixels[:, 0], pixels[:, 1]
        if sigmas is not None:
            points['sigma'] = sigmas
    msg.data = np.frombuffer(points.tobytes(), np.uint8).copy()
    return round_trip(TYPESTORE, msg), n


@settings(FUZZ, max_examples=150)
@given(cloud=valid_clouds())
def test_valid_layouts_with_hostile_values_decode_and_count_every_point(cloud):
    msg, n = cloud
    frame = decode_pointcloud(msg)
    check_frame(frame, candidates=n)


FIELD_NAMES = st.sampled_from(['id', 'u', 'v', 'sigma', 'x', 'ID', '', 'u\x00'])


@settings(FUZZ, max_examples=200)
@given(fields=st.lists(st.tuples(FIELD_NAMES, st.integers(0, UINT32_MAX), st.integers(0, 255),
                                 st.integers(0, UINT32_MAX)), max_size=6),
       width=st.one_of(st.integers(0, 8), st.integers(0, UINT32_MAX)),
       height=st.one_of(st.integers(0, 3), st.integers(0, UINT32_MAX)),
       point_step=st.one_of(st.integers(0, 40), st.integers(0, UINT32_MAX)),
       row_step=st.one_of(st.integers(0, 400), st.integers(0, UINT32_MAX)),
       big_endian=st.booleans(), data=st.binary(max_size=600))
def test_typed_clouds_with_random_layouts_only_raise_malformed(fields, width, height,
                                                               point_step, row_step,
                                                               big_endian, data):
    """Random layouts in real (CDR round-tripped) messages: uint32 limits, huge counts."""
    msg = round_trip(TYPESTORE, T['sensor_msgs/msg/PointCloud2'](
        header=header(), height=height, width=width, is_bigendian=big_endian,
        point_step=point_step, row_step=row_step, is_dense=False,
        data=np.frombuffer(data, np.uint8).copy(),
        fields=[T['sensor_msgs/msg/PointField'](name=name, offset=offset, datatype=code,
                                                count=count)
                for name, offset, code, count in fields]))
    frame = expect_only(MalformedMessageError, lambda: decode_pointcloud(msg))
    if frame is not None:
        check_frame(frame, candidates=width * height)


@settings(FUZZ, max_examples=120)
@given(cloud=valid_clouds(), cut=st.integers(-50, 50), extra=st.binary(max_size=30))
def test_truncated_or_extended_data_is_refused(cloud, cut, extra):
    msg, n = cloud
    data = bytes(msg.data)
    if cut < 0:
        data = data[:max(0, len(data) + cut)]
    else:
        data = data + extra[:cut]
    msg.data = np.frombuffer(data, np.uint8).copy()
    if len(data) == len(msg.data) and len(data) == msg.row_step * msg.height:
        check_frame(decode_pointcloud(msg), candidates=n)
        return
    with pytest.raises(MalformedMessageError, match='data length'):
        decode_pointcloud(msg)


@settings(FUZZ, max_examples=200)
@given(cloud=valid_clouds(), choice=st.integers(0, 10 ** 6), garbage=GARBAGE,
       delete=st.booleans())
def test_any_attribute_replaced_by_garbage_only_raises_malformed(cloud, choice, garbage,
                                                                 delete):
    """Wrong types anywhere in the message (duck-typed publishers, broken bridges)."""
    tree = namespace(cloud[0])
    paths = [p for p in attribute_paths(tree) if p[-1] != 'data' or not delete]
    path = paths[choice % len(paths)]
    replace_at(tree, path, DELETE if delete and isinstance(path[-1], str) else garbage)
    frame = expect_only(MalformedMessageError, lambda: decode_pointcloud(tree))
    if frame is not None:
        check_frame(frame)


def test_huge_point_counts_are_refused_before_any_allocation():
    msg = round_trip(TYPESTORE, T['sensor_msgs/msg/PointCloud2'](
        header=header(), height=UINT32_MAX, width=UINT32_MAX, is_bigendian=False,
        point_step=12, row_step=UINT32_MAX, is_dense=False, data=np.zeros(12, np.uint8),
        fields=[T['sensor_msgs/msg/PointField'](name=n, offset=o, datatype=d, count=1)
                for n, o, d in (('id', 0, 5), ('u', 4, 7), ('v', 8, 7))]))
    with pytest.raises(MalformedMessageError, match='exceeds the maximum'):
        decode_pointcloud(msg)


def test_fixed_b3_unhashable_field_name():
    stamp = SimpleNamespace(sec=1, nanosec=0)
    msg = SimpleNamespace(header=SimpleNamespace(stamp=stamp, frame_id='c'), height=1,
                          width=0, point_step=0, row_step=0, is_bigendian=False, data=b'',
                          fields=[SimpleNamespace(name=['id'], offset=0, datatype=5,
                                                  count=1)])
    with pytest.raises(MalformedMessageError):
        decode_pointcloud(msg)


# AprilTag and Detection2D --------------------------------------------------------------

FLOATS = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([math.nan, math.inf, -math.inf,
                                                          1e308, -0.0]))
FAMILY = st.sampled_from(['tag36h11', '36h11', 'TAG36H11', 'tag25h9', '', ' 36h11 ', '\u00e9'])


@st.composite
def tag_arrays(draw):
    """Draw a typed AprilTagDetectionArray with random content."""
    point = T['apriltag_msgs/msg/Point']
    detections = [T['apriltag_msgs/msg/AprilTagDetection'](
        family=draw(FAMILY), id=draw(st.integers(-2 ** 31, 2 ** 31 - 1) | st.integers(-2, 5)),
        hamming=draw(st.integers(-2 ** 31, 2 ** 31 - 1)), goodness=0.0,
        decision_margin=draw(st.floats(-1e3, 1e3, width=32)),
        centre=point(x=draw(FLOATS), y=draw(FLOATS)),
        corners=[point(x=draw(FLOATS), y=draw(FLOATS)) for _ in range(4)],
        homography=np.array(draw(st.lists(FLOATS, min_size=9, max_size=9))))
        for _ in range(draw(st.integers(0, 6)))]
    msg = T['apriltag_msgs/msg/AprilTagDetectionArray'](
        header=header(draw(st.integers(-2 ** 31, 2 ** 31 - 1)),
                      draw(st.integers(0, 10 ** 9 - 1))), detections=detections)
    return round_trip(TYPESTORE, msg)


@st.composite
def box_arrays(draw):
    """Draw a typed Detection2DArray with random ids, hypotheses and boxes."""
    text = st.one_of(st.from_regex(r'\s?\+?-?[0-9]{0,20}\s?', fullmatch=True),
                     st.text(max_size=6))
    pose = T['geometry_msgs/msg/PoseWithCovariance'](
        pose=T['geometry_msgs/msg/Pose'](
            position=T['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
            orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))
    detections = []
    for _ in range(draw(st.integers(0, 8))):
        results = [T['vision_msgs/msg/ObjectHypothesisWithPose'](
            hypothesis=T['vision_msgs/msg/ObjectHypothesis'](class_id=draw(text),
                                                             score=draw(FLOATS)),
            pose=pose) for _ in range(draw(st.integers(0, 2)))]
        centre = T['vision_msgs/msg/Pose2D'](
            position=T['vision_msgs/msg/Point2D'](x=draw(FLOATS), y=draw(FLOATS)),
            theta=draw(FLOATS))
        detections.append(T['vision_msgs/msg/Detection2D'](
            header=header(), results=results,
            bbox=T['vision_msgs/msg/BoundingBox2D'](center=centre, size_x=draw(FLOATS),
                                                    size_y=draw(FLOATS)),
            id=draw(text)))
    return round_trip(TYPESTORE, T['vision_msgs/msg/Detection2DArray'](
        header=header(), detections=detections))


@settings(FUZZ, max_examples=120)
@given(msg=tag_arrays(), family=st.sampled_from([None, '36h11', 'tag25h9', ['x', '36H11']]))
def test_typed_apriltag_arrays_always_decode(msg, family):
    """A structurally valid message never raises: bad points are dropped and counted."""
    frame = decode_apriltag(msg, family=family)
    check_frame(frame, candidates=5 * len(msg.detections))


@settings(FUZZ, max_examples=120)
@given(msg=box_arrays(), id_source=st.sampled_from(['class_id', 'id']))
def test_typed_detection2d_arrays_always_decode(msg, id_source):
    frame = decode_detection2d(msg, id_source=id_source)
    check_frame(frame, candidates=len(msg.detections))


@settings(FUZZ, max_examples=120)
@given(kind=st.sampled_from(['apriltag', 'detection2d']), tags=tag_arrays(),
       boxes=box_arrays(), choice=st.integers(0, 10 ** 6), garbage=GARBAGE,
       delete=st.booleans())
def test_adapter_messages_with_garbage_anywhere_only_raise_malformed(
        kind, tags, boxes, choice, garbage, delete):
    tree = namespace(tags if kind == 'apriltag' else boxes)
    paths = list(attribute_paths(tree))
    path = paths[choice % len(paths)]
    replace_at(tree, path, DELETE if delete and isinstance(path[-1], str) else garbage)
    decode = decode_apriltag if kind == 'apriltag' else decode_detection2d
    frame = expect_only(MalformedMessageError, lambda: decode(tree))
    if frame is not None:
        check_frame(frame)


# Params files: map and parameters --------------------------------------------------------

SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 63, 2 ** 63 - 1),
                    st.integers(-10 ** 30, 10 ** 30),
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=6))
TREES = st.recursive(SCALARS, lambda children: st.one_of(
    st.lists(children, max_size=5), st.dictionaries(st.text(max_size=4), children,
                                                    max_size=4)), max_leaves=12)
PARAM_NAMES = st.sampled_from([
    'landmarks.ids', 'landmarks.positions', 'tags.ids', 'tags.sizes', 'tags.poses',
    'map_frame', 'model', 'input_type', 'min_inliers', 'max_rms_px', 'seed', 'image_width',
    'camera_to_base', 'detection_queue_depth', 'lost_after_s', 'landmarks', 'tags'])
SECTIONS = st.sampled_from(['/**', 'localizer', '/localizer', '/ns/localizer', '*', 'other',
                            '/**/localizer', 'ns'])


@st.composite
def params_documents(draw):
    """Draw a params YAML document: a sane map skeleton with random garbage spliced in."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    n = draw(st.integers(0, 9))
    params = {'landmarks': {'ids': list(range(n)),
                            'positions': rng.uniform(-5, 5, 3 * n).tolist()}}
    for _ in range(draw(st.integers(0, 4))):
        name = draw(PARAM_NAMES)
        params[name] = draw(TREES | st.lists(st.floats(allow_nan=True), max_size=30))
    if draw(st.booleans()):
        params['landmarks.positions'] = [float(v) for v in rng.uniform(-1, 1, 3 * n)]
    section = draw(SECTIONS)
    document = {section: {'ros__parameters': params}}
    if section == 'ns':
        document = {'ns': {'localizer': {'ros__parameters': params}}}
    if draw(st.booleans()):
        document[draw(st.text(max_size=4))] = draw(TREES)
    return document


def _load_everything(path: str):
    """Load a params file the ways the tools do; return the map or None."""
    lmap = expect_only(MapError, lambda: LandmarkMap.from_params_file(path))
    given_params = expect_only(MapError, lambda: load_params_file(path, 'localizer'))
    if given_params is not None:
        params = expect_only(ParameterError, lambda: localizer_parameters(given_params))
        if params is not None:
            expect_only(MapError, lambda: landmark_map(params))
    return lmap


@settings(FUZZ, max_examples=100)
@given(document=params_documents())
def test_random_params_documents_raise_only_map_or_parameter_errors(document, tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(document, allow_unicode=True))
    lmap = _load_everything(str(path))
    if lmap is not None:
        assert np.all(np.isfinite(lmap.positions)) and len(np.unique(lmap.ids)) == len(lmap)


@settings(FUZZ, max_examples=80)
@given(data=st.binary(max_size=300) | st.text(max_size=200).map(str.encode))
def test_random_bytes_as_params_file(data, tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_bytes(data)
    _load_everything(str(path))


def test_huge_and_non_finite_arrays_in_params_files(tmp_path):
    n = 4000
    path = tmp_path / 'huge.yaml'
    positions = np.random.default_rng(0).uniform(-9, 9, 3 * n)
    positions[-1] = math.nan
    path.write_text('/**:\n  ros__parameters:\n    landmarks:\n      ids: ['
                    + ', '.join(map(str, range(n))) + ']\n      positions: ['
                    + ', '.join(f'{v!r}' for v in positions.tolist()).replace('nan', '.nan')
                    + ']\n')
    with pytest.raises(MapError, match=rf'positions\[{3 * n - 1}\] \(id {n - 1}, z\) is nan'):
        LandmarkMap.from_params_file(str(path))


def test_fixed_b6_recursive_alias(tmp_path):
    path = tmp_path / 'loop.yaml'
    path.write_text('/**:\n  ros__parameters: &p {x: *p}\n')
    with pytest.raises(MapError):
        load_params_file(str(path))


def test_fixed_b7_non_utf8_params_file(tmp_path):
    path = tmp_path / 'latin1.yaml'
    path.write_bytes('/**:\n  ros__parameters: {map_frame: caf\u00e9}\n'.encode('latin-1'))
    with pytest.raises(MapError):
        load_params_file(str(path))


def test_fixed_b8_huge_integer_for_a_double_parameter():
    with pytest.raises(ParameterError):
        localizer_parameters({'max_rms_px': 10 ** 400})


# Bags ------------------------------------------------------------------------------------

BAG = DATA / 'ceiling'
MCAP_BYTES = (BAG / 'ceiling.mcap').read_bytes()


def _read_bag(path: str) -> int:
    """Open and decode every message; return how many there were."""
    with BagReader(path) as reader:
        return sum(1 for _ in reader.messages())


@settings(FUZZ, max_examples=60)
@given(kind=st.sampled_from(['truncate', 'flip', 'splice', 'random', 'tail']),
       seed=st.integers(0, 2 ** 32 - 1))
def test_corrupted_mcap_files_raise_only_bag_error(kind, seed, tmp_path):
    rng = np.random.default_rng(seed)
    data = bytearray(MCAP_BYTES)
    if kind == 'truncate':
        data = data[:int(rng.integers(0, len(data)))]
    elif kind == 'flip':
        for index in rng.integers(0, len(data), int(rng.integers(1, 20))):
            data[index] = int(rng.integers(0, 256))
    elif kind == 'splice':
        start = int(rng.integers(0, len(data)))
        stop = min(len(data), start + int(rng.integers(1, 2000)))
        data[start:stop] = rng.integers(0, 256, stop - start, dtype=np.uint8).tobytes()
    elif kind == 'random':
        data = bytearray(rng.integers(0, 256, int(rng.integers(0, 3000)), np.uint8).tobytes())
    else:  # a header, a hole, then the real summary and footer
        data = data[:int(rng.integers(8, len(data)))] + MCAP_BYTES[-int(rng.integers(1, 300)):]
    path = tmp_path / 'bag.mcap'
    path.write_bytes(bytes(data))
    expect_only(BagError, lambda: _read_bag(str(path)))


METADATA = yaml.safe_load((BAG / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
METADATA_KEYS = st.sampled_from(['version', 'storage_identifier', 'relative_file_paths',
                                 'compression_mode', 'compression_format',
                                 'topics_with_message_count', 'files', 'duration'])


@settings(FUZZ, max_examples=80)
@given(changes=st.dictionaries(METADATA_KEYS, TREES, max_size=3),
       remove=st.lists(METADATA_KEYS, max_size=2), top=st.booleans(),
       file_present=st.booleans())
def test_random_metadata_raises_only_bag_error(changes, remove, top, file_present, tmp_path):
    bag = Path(tempfile.mkdtemp(dir=tmp_path))
    if file_present:
        shutil.copy(BAG / 'ceiling.mcap', bag / 'ceiling.mcap')
    info = {**METADATA, **changes}
    for key in remove:
        info.pop(key, None)
    document = {'rosbag2_bagfile_information': info} if top else info
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(document))
    count = expect_only(BagError, lambda: _read_bag(str(bag)))
    if count is not None and not changes and not remove and top and file_present:
        assert count == 160


def test_metadata_pointing_to_missing_files(tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    shutil.copy(BAG / 'metadata.yaml', bag / 'metadata.yaml')
    with pytest.raises(BagError, match='lists files that are missing'):
        BagReader(str(bag))
    (bag / 'ceiling.mcap').mkdir()  # a directory where the file should be
    with pytest.raises(BagError, match='lists files that are missing'):
        BagReader(str(bag))


def test_fixed_b4_corrupt_chunk_escapes_during_iteration(tmp_path):
    data = bytearray(MCAP_BYTES)
    start = len(data) // 3
    data[start:start + 200] = bytes(200)  # zero a span inside the first chunk
    path = tmp_path / 'bag.mcap'
    path.write_bytes(bytes(data))
    with pytest.raises(BagError):
        _read_bag(str(path))


def test_fixed_b4b_truncated_magic_and_header(tmp_path):
    path = tmp_path / 'bag.mcap'
    path.write_bytes(MCAP_BYTES[:8] + MCAP_BYTES[-8:])  # leading + trailing magic only
    with pytest.raises(BagError):
        BagReader(str(path))


@pytest.mark.parametrize('key, value', [('relative_file_paths', [1]),
                                        ('version', math.inf)])
def test_fixed_b5_wrongly_typed_metadata(tmp_path, key, value):
    bag = tmp_path / 'bag'
    bag.mkdir()
    shutil.copy(BAG / 'ceiling.mcap', bag / 'ceiling.mcap')
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(
        {'rosbag2_bagfile_information': {**METADATA, key: value}}))
    with pytest.raises(BagError):
        _read_bag(str(bag))


def test_garbage_topic_list_in_metadata_still_reads_every_message(tmp_path):
    # The MCAP channels are authoritative; metadata's topic list is only a hint.
    bag = tmp_path / 'bag'
    bag.mkdir()
    shutil.copy(BAG / 'ceiling.mcap', bag / 'ceiling.mcap')
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(
        {'rosbag2_bagfile_information': {**METADATA, 'topics_with_message_count': ['x']}}))
    assert _read_bag(str(bag)) == _read_bag(str(BAG / 'ceiling.mcap')) > 0


def test_fixed_b5c_declared_compression_that_is_not_there(tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    shutil.copy(BAG / 'ceiling.mcap', bag / 'ceiling.mcap')
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        **METADATA, 'compression_mode': 'FILE', 'compression_format': 'zstd'}}))
    with pytest.raises(BagError):
        _read_bag(str(bag))


# The pipeline ----------------------------------------------------------------------------

@st.composite
def maps(draw):
    """Draw a landmark map: realistic, planar, collinear, coincident, tiny or huge."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    m = draw(st.sampled_from([0, 3, 5, 8, 12, 12, 24]))
    kind = draw(st.sampled_from(['scene', 'scene', 'scene', 'gauss', 'planar', 'line',
                                 'same', 'grid']))
    if kind == 'scene':
        positions = random_scene(rng, max(m, 1)).points_world[:m]
    elif kind == 'gauss':
        positions = rng.normal(size=(m, 3)) * 10.0 ** draw(st.integers(-3, 7))
    elif kind == 'planar':
        positions = np.c_[rng.normal(size=(m, 2)), np.zeros(m)]
    elif kind == 'line':
        positions = np.outer(rng.normal(size=m), rng.normal(size=3))
    elif kind == 'same':
        positions = np.tile(rng.normal(size=3), (m, 1))
    else:
        positions = rng.integers(-2, 3, (m, 3)).astype(float)
    return LandmarkMap(rng.permutation(500)[:m], positions), rng


@st.composite
def frames(draw, lmap, rng):
    """Draw a detection frame against ``lmap``: real projections, noise or garbage."""
    m = len(lmap)
    count = m if draw(st.booleans()) else int(rng.integers(0, m + 1))
    known = rng.choice(lmap.ids, count, replace=False) if m else []
    strays = rng.integers(0, 1000, draw(st.sampled_from([0, 0, 1, 3])))
    ids = np.unique(np.r_[known, strays]).astype(np.int64)
    kind = draw(st.sampled_from(['uniform', 'huge', 'same', 'zero'] + ['project'] * 6))
    n = len(ids)
    if kind == 'huge':
        pixels = rng.normal(size=(n, 2)) * 10.0 ** draw(st.integers(-3, 15))
    elif kind == 'same':
        pixels = np.tile(rng.uniform(0, 640, 2), (n, 1))
    elif kind == 'zero':
        pixels = np.zeros((n, 2))
    elif kind == 'project' and m:
        # A real camera looking at the map from 3 spreads away, plus noise and outliers.
        centre = lmap.positions.mean(axis=0)
        spread = max(float(np.abs(lmap.positions - centre).max()), 1e-9)
        direction = rng.normal(size=3)
        position = centre + 3.0 * spread * direction / np.linalg.norm(direction)
        rotation = look_at(position, centre)
        camera = Candidate(rotation, -rotation @ position,
                           Intrinsics(*rng.uniform(300, 900, 2), 320.0, 240.0))
        pixels = rng.uniform(0, 640, (n, 2))
        index, found = lmap.lookup(ids)
        with np.errstate(all='ignore'):
            pixels[found] = camera.project(lmap.positions[index[found]])
        pixels += rng.normal(0, 10.0 ** draw(st.integers(-3, 0)), pixels.shape)
        pixels[~np.isfinite(pixels)] = 0.0
    else:
        pixels = rng.uniform(0, 640, (n, 2))
    sigmas = draw(st.sampled_from([None, None, 'sane', 'extreme']))
    if sigmas == 'extreme':
        sigmas = 10.0 ** rng.uniform(-300, 300, n)
    elif sigmas == 'sane':
        sigmas = rng.uniform(0.1, 3.0, n)
    return ids, pixels, sigmas


@settings(FUZZ, max_examples=30)
@given(drawn=maps(), data=st.data(),
       model=st.sampled_from(['free', 'free', 'square', 'focal', 'calibrated']),
       image_size=st.sampled_from([None, (640, 480)]))
def test_pipeline_never_raises_and_never_accepts_non_finite(drawn, data, model, image_size):
    lmap, rng = drawn
    known = Intrinsics(500.0, 500.0, 320.0, 240.0) if model == 'calibrated' else None
    config = PipelineConfig(model=model, image_size=image_size, min_inliers=4,
                            intrinsics=known)
    pipeline = expect_only(ValueError, lambda: LocalizerPipeline(lmap, config))
    if pipeline is None:  # a refused configuration (e.g. focal without an image size)
        return
    stamp = 10 ** 12
    for _ in range(data.draw(st.integers(1, 3))):
        stamp += data.draw(st.integers(-10 ** 10, 10 ** 9))
        ids, pixels, sigmas = data.draw(frames(lmap, rng))
        frame = DetectionFrame(stamp, 'camera', ids, pixels, sigmas)
        try:
            result = pipeline.process(frame)
        except Exception as error:  # noqa: B902
            if known_bug(error):
                continue
            raise AssertionError(f'process raised {type(error).__name__}: {error}') from error
        event('accepted' if result.accepted else 'refused')  # --hypothesis-show-statistics
        assert result.stamp_ns == stamp
        assert result.state in ('initialising', 'tracking', 'lost')
        if result.accepted:
            estimate = result.estimate
            k = estimate.intrinsics
            for value in (estimate.rotation, estimate.translation, estimate.covariance,
                          estimate.rms_px, k.fx, k.fy, k.u0, k.v0):
                assert np.all(np.isfinite(value))
            assert result.state == STATE_TRACKING and result.landmarks_used >= 4
        else:
            assert result.rejected_reason


def test_fixed_b1_cv2_error_on_landmarks_a_fraction_of_a_millimetre_apart():
    rng = np.random.default_rng(0)
    lmap = LandmarkMap(np.arange(8), rng.normal(size=(8, 3)) * 1e-4)
    pipeline = LocalizerPipeline(lmap, PipelineConfig(model='focal', image_size=(640, 480)))
    result = pipeline.process(DetectionFrame(0, 'c', np.arange(8),
                                             rng.uniform(0, 640, (8, 2))))
    assert not result.accepted


def test_fixed_b2_calibrated_model_needs_and_uses_the_intrinsics():
    scene = random_scene(np.random.default_rng(1), 12)
    with pytest.raises(ValueError, match='intrinsics'):
        PipelineConfig(model='calibrated', image_size=(640, 480))
    params = localizer_parameters({'model': 'calibrated',
                                   'intrinsics': list(scene.truth.intrinsics.as_array())})
    pipeline = LocalizerPipeline(LandmarkMap(np.arange(12), scene.points_world),
                                 pipeline_config(params))
    result = pipeline.process(DetectionFrame(0, 'c', np.arange(12), scene.pixels))
    assert result.accepted, result.rejected_reason


def test_fixed_b9_five_inconsistent_landmarks_in_tracking_mode():
    for seed in range(10):
        rng = np.random.default_rng(seed)
        scene = random_scene(rng, 5)
        for image_size in (None, (640, 480)):
            pipeline = LocalizerPipeline(LandmarkMap(np.arange(5), scene.points_world),
                                         PipelineConfig(model='free', image_size=image_size,
                                                        min_inliers=4))
            result = pipeline.process(DetectionFrame(0, 'c', np.arange(5),
                                                     rng.uniform(0, 640, (5, 2))))
            assert not result.accepted
