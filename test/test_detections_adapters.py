"""AprilTag and Detection2D adapters on rosbags messages round-tripped through CDR."""

import subprocess
import sys
from types import SimpleNamespace

from hypothesis import given, settings, strategies as st
from msg_definitions import make_typestore, round_trip
import numpy as np
import pytest

from uncal_localizer.detections.apriltag import decode_apriltag
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.frame import DetectionFrame, frame_from_candidates
from uncal_localizer.detections.vision import decode_detection2d, parse_landmark_id
from uncal_localizer.maps.landmark_map import LandmarkMap

TYPESTORE = make_typestore()
T = TYPESTORE.types


def header(sec=7, nanosec=9, frame_id='camera'):
    """Build a rosbags std_msgs/Header."""
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=sec, nanosec=nanosec), frame_id=frame_id)


def tag(tag_id, centre, corners, family='tag36h11'):
    """Build an apriltag_msgs/AprilTagDetection; corners in AprilTag (message) order."""
    point = T['apriltag_msgs/msg/Point']
    return T['apriltag_msgs/msg/AprilTagDetection'](
        family=family, id=tag_id, hamming=0, goodness=0.0, decision_margin=50.0,
        centre=point(x=centre[0], y=centre[1]),
        corners=[point(x=float(x), y=float(y)) for x, y in corners],
        homography=np.eye(3).reshape(-1))


def tag_array(detections):
    """Build and CDR round-trip an AprilTagDetectionArray."""
    msg = T['apriltag_msgs/msg/AprilTagDetectionArray'](header=header(),
                                                        detections=detections)
    return round_trip(TYPESTORE, msg)


# An upright tag in the image: AprilTag order is bottom-left, bottom-right, top-right,
# top-left (v grows downward).
UPRIGHT = [(90.0, 210.0), (210.0, 210.0), (210.0, 90.0), (90.0, 90.0)]


def test_apriltag_ids_and_corner_order():
    frame = decode_apriltag(tag_array([tag(4, (150.0, 150.0), UPRIGHT)]))
    assert frame.ids.tolist() == [40, 41, 42, 43, 44]
    # k = 1..4: top-left, top-right, bottom-right, bottom-left (ArUco order).
    np.testing.assert_array_equal(frame.pixels, [[150, 150], [90, 90], [210, 90], [210, 210],
                                                 [90, 210]])
    assert frame.sigmas is None and frame.stamp_ns == 7_000_000_009
    assert frame.frame_id == 'camera'


def test_apriltag_corners_agree_with_landmark_map_geometry():
    """Project a tag map with a pinhole camera; decoded pixels must match landmark ids."""
    landmark_map = LandmarkMap.from_parameters(
        [], [], tag_ids=[3], tag_sizes=[0.2], tag_poses=[0.5, -0.2, 2.0, 0.0, 0.0, 0.0, 1.0])
    # Camera (optical: x right, y down, z forward) at the origin looking along map +z at the
    # tag's back would mirror it; put the camera on the tag's +z side looking back (-z).
    rotation = np.diag([1.0, -1.0, -1.0])  # map -> camera: 180 deg about x
    centre = np.array([0.5, -0.2, 4.0])
    points = landmark_map.positions
    cam = (points - centre) @ rotation.T
    pixels = 500.0 * cam[:, :2] / cam[:, 2:] + 320.0
    by_id = dict(zip(landmark_map.ids.tolist(), pixels))
    # Build the detection the AprilTag library would emit: p[i] is corner k = 4 - i.
    corners = [by_id[30 + 4 - i] for i in range(4)]
    frame = decode_apriltag(tag_array([tag(3, by_id[30], corners)]))
    for landmark_id, pixel in zip(frame.ids.tolist(), frame.pixels):
        np.testing.assert_allclose(pixel, by_id[landmark_id])
    # An upright tag seen face on: corner 1 top-left (smallest u and v).
    assert np.argmin(frame.pixels[1:].sum(axis=1)) == 0


def test_apriltag_family_filter_and_prefix():
    msg = tag_array([tag(1, (1.0, 1.0), UPRIGHT, 'tag36h11'), tag(2, (2.0, 2.0), UPRIGHT,
                                                                  'tag16h5')])
    assert decode_apriltag(msg, family='36h11').ids.tolist() == [10, 11, 12, 13, 14]
    frame = decode_apriltag(msg, family='tag16h5')
    assert frame.ids.tolist() == [20, 21, 22, 23, 24] and frame.dropped_filtered == 5
    assert len(decode_apriltag(msg, family=['36h11', '16h5'])) == 10
    assert len(decode_apriltag(msg)) == 10


def test_apriltag_duplicates_negative_ids_and_nan():
    nan_corners = [UPRIGHT[0], (np.nan, 1.0), UPRIGHT[2], UPRIGHT[3]]
    msg = tag_array([tag(5, (1.0, 1.0), UPRIGHT), tag(5, (9.0, 9.0), UPRIGHT),
                     tag(-3, (1.0, 1.0), UPRIGHT), tag(6, (1.0, 1.0), nan_corners)])
    frame = decode_apriltag(msg)
    # Tag 6 keeps its centre and three corners; message corner 1 (bottom-right) is k = 3.
    assert frame.ids.tolist() == [60, 61, 62, 64]
    assert frame.dropped_duplicate == 10 and frame.duplicate_ids == (50, 51, 52, 53, 54)
    assert frame.dropped_invalid_id == 5 and frame.dropped_nonfinite == 1
    with pytest.raises(MalformedMessageError, match=r'duplicate ids \[50, 51'):
        decode_apriltag(msg, strict_duplicates=True)


def test_apriltag_empty_and_old_flat_layout():
    assert len(decode_apriltag(tag_array([]))) == 0
    old = SimpleNamespace(family='tag36h11', id=2, centre=[5.0, 6.0],
                          corners=[x for corner in UPRIGHT for x in corner])
    msg = SimpleNamespace(header=header(), detections=[old])
    np.testing.assert_array_equal(decode_apriltag(msg).pixels[[0, 1]], [[5, 6], [90, 90]])


@pytest.mark.parametrize('change, message', [
    ({'corners': UPRIGHT[:3]}, r'corners has 3 entries; expected 4 corners'),
    ({'centre': SimpleNamespace(x='a', y=1.0)}, r"centre.x is 'a'; expected a number"),
    ({'id': 1.5}, r'detections\[0\].id is 1.5; expected an integer'),
    ({'family': None}, r'family is None; expected a str'),
    ({'corners': None}, r'corners is NoneType; expected a sequence'),
])
def test_apriltag_malformed(change, message):
    point = SimpleNamespace
    fields = {'family': 'tag36h11', 'id': 1, 'centre': point(x=1.0, y=1.0),
              'corners': [point(x=x, y=y) for x, y in UPRIGHT]}
    fields.update(change)
    fields['corners'] = fields['corners'] if fields['corners'] is None or not isinstance(
        fields['corners'][0], tuple) else [point(x=x, y=y) for x, y in fields['corners']]
    msg = SimpleNamespace(header=header(), detections=[SimpleNamespace(**fields)])
    with pytest.raises(MalformedMessageError, match=message):
        decode_apriltag(msg)


def test_apriltag_missing_detections():
    with pytest.raises(MalformedMessageError, match="has no attribute 'detections'"):
        decode_apriltag(SimpleNamespace(header=header()))


def detection2d(class_id, det_id, x, y, with_result=True):
    """Build a vision_msgs/Detection2D (vision_msgs 4.x)."""
    pose = T['geometry_msgs/msg/PoseWithCovariance'](
        pose=T['geometry_msgs/msg/Pose'](
            position=T['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
            orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))
    results = [T['vision_msgs/msg/ObjectHypothesisWithPose'](
        hypothesis=T['vision_msgs/msg/ObjectHypothesis'](class_id=class_id, score=0.9),
        pose=pose)] if with_result else []
    bbox = T['vision_msgs/msg/BoundingBox2D'](
        center=T['vision_msgs/msg/Pose2D'](
            position=T['vision_msgs/msg/Point2D'](x=x, y=y), theta=0.0),
        size_x=10.0, size_y=10.0)
    return T['vision_msgs/msg/Detection2D'](header=header(), results=results, bbox=bbox,
                                            id=det_id)


def detection_array(detections):
    """Build and CDR round-trip a Detection2DArray."""
    msg = T['vision_msgs/msg/Detection2DArray'](header=header(sec=3, nanosec=4),
                                                detections=detections)
    return round_trip(TYPESTORE, msg)


def test_detection2d_class_id_and_id_sources():
    msg = detection_array([detection2d('17', '3', 10.5, 20.5), detection2d(' 8 ', 'x', 1, 2),
                           detection2d('chair', '9', 3, 4), detection2d('', '', 5, 6, False)])
    frame = decode_detection2d(msg)
    assert frame.ids.tolist() == [17, 8] and frame.dropped_invalid_id == 2
    np.testing.assert_array_equal(frame.pixels, [[10.5, 20.5], [1, 2]])
    assert frame.stamp_ns == 3_000_000_004
    frame = decode_detection2d(msg, id_source='id')
    assert frame.ids.tolist() == [3, 9] and frame.dropped_invalid_id == 2
    with pytest.raises(ValueError, match='id_source must be one of'):
        decode_detection2d(msg, id_source='score')


def test_detection2d_duplicates_and_nan():
    msg = detection_array([detection2d('1', '', 1, 1), detection2d('1', '', 2, 2),
                           detection2d('2', '', np.nan, 1), detection2d('3', '', 3, 3)])
    frame = decode_detection2d(msg)
    assert frame.ids.tolist() == [3] and frame.duplicate_ids == (1,)
    assert frame.dropped_duplicate == 2 and frame.dropped_nonfinite == 1


def test_detection2d_malformed():
    bad = SimpleNamespace(results=[], id='1', bbox=SimpleNamespace(center=SimpleNamespace()))
    msg = SimpleNamespace(header=header(), detections=[bad])
    with pytest.raises(MalformedMessageError,
                       match=r"detections\[0\].bbox.center has no attribute 'x'"):
        decode_detection2d(msg, id_source='id')
    with pytest.raises(MalformedMessageError, match='exceeds the maximum of 0'):
        decode_detection2d(msg, max_detections=0)


@pytest.mark.parametrize('text, expected', [
    ('12', 12), (' 12\n', 12), ('+3', 3), ('0', 0), ('-1', -1), ('1.0', -1), ('1e3', -1),
    ('', -1), ('abc', -1), ('9' * 18, int('9' * 18)), ('9' * 19, -1), ('١٢', -1), (None, -1)])
def test_parse_landmark_id(text, expected):
    assert parse_landmark_id(text) == expected


def test_frame_refuses_invalid_content():
    with pytest.raises(MalformedMessageError, match='ids must be unique'):
        DetectionFrame(0, 'c', np.array([1, 1]), np.zeros((2, 2)))
    with pytest.raises(MalformedMessageError, match='pixels must be finite'):
        DetectionFrame(0, 'c', np.array([1]), np.array([[np.nan, 0.0]]))
    with pytest.raises(MalformedMessageError, match='ids must be >= 0'):
        DetectionFrame(0, 'c', np.array([-1]), np.zeros((1, 2)))
    with pytest.raises(MalformedMessageError, match=r'pixels must have shape \(1, 2\)'):
        DetectionFrame(0, 'c', np.array([1]), np.zeros((2, 2)))
    with pytest.raises(MalformedMessageError, match='sigmas must be finite and > 0'):
        DetectionFrame(0, 'c', np.array([1]), np.zeros((1, 2)), np.array([0.0]))
    with pytest.raises(MalformedMessageError, match='1-D integer array'):
        DetectionFrame(0, 'c', np.array([1.0]), np.zeros((1, 2)))
    frame = DetectionFrame(0, 'c', [2, 1], [[1, 2], [3, 4]])
    assert frame.ids.dtype == np.int64 and not frame.ids.flags.writeable
    with pytest.raises(ValueError):
        frame.pixels[0, 0] = 5.0


@settings(max_examples=100, deadline=None)
@given(ids=st.lists(st.integers(-3, 12), max_size=30), seed=st.integers(0, 1000))
def test_fuzz_drop_policy_partitions_candidates(ids, seed):
    rng = np.random.default_rng(seed)
    n = len(ids)
    pixels = np.where(rng.random((n, 2)) < 0.1, np.nan, rng.random((n, 2)))
    sigmas = np.where(rng.random(n) < 0.1, -1.0, 1.0)
    frame = frame_from_candidates(0, 'c', np.array(ids, dtype=np.int64), pixels, sigmas)
    assert frame.n_received == n
    values, counts = np.unique([i for i in ids if i >= 0], return_counts=True)
    assert set(frame.duplicate_ids) == set(values[counts > 1].tolist())
    assert set(frame.ids.tolist()) <= set(values[counts == 1].tolist())


ANYTHING = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 40, 2 ** 40), st.floats(),
                     st.text(max_size=4), st.lists(st.floats(), max_size=9))


@settings(max_examples=150, deadline=None)
@given(family=ANYTHING, tag_id=ANYTHING, centre=ANYTHING, corners=ANYTHING,
       x=ANYTHING, class_id=ANYTHING, det_id=ANYTHING)
def test_fuzz_garbage_detections_only_raise_malformed(family, tag_id, centre, corners, x,
                                                      class_id, det_id):
    point = SimpleNamespace(x=x, y=1.0)
    tags = SimpleNamespace(header=header(), detections=[
        SimpleNamespace(family=family, id=tag_id, centre=centre, corners=corners),
        SimpleNamespace(family='36h11', id=tag_id, centre=point, corners=[point] * 4)])
    boxes = SimpleNamespace(header=header(), detections=[SimpleNamespace(
        id=det_id, bbox=SimpleNamespace(center=SimpleNamespace(position=point)),
        results=[SimpleNamespace(hypothesis=SimpleNamespace(class_id=class_id))])])
    for decode in (lambda: decode_apriltag(tags, family='36h11'),
                   lambda: decode_detection2d(boxes), lambda: decode_detection2d(boxes, 'id')):
        try:
            frame = decode()
        except MalformedMessageError:
            continue
        assert np.all(np.isfinite(frame.pixels))


def test_modules_import_no_ros():
    """The adapters and the map are ROS-free: importing them loads no ROS package."""
    probe = (
        'import sys\n'
        'import uncal_localizer.detections.apriltag, uncal_localizer.detections.vision\n'
        'import uncal_localizer.detections.pointcloud, uncal_localizer.maps.landmark_map\n'
        'import uncal_localizer.detections.msg_definitions\n'
        'ros = {"rclpy", "sensor_msgs", "std_msgs", "builtin_interfaces", "rosbags",\n'
        '       "geometry_msgs", "apriltag_msgs", "vision_msgs", "rosidl_runtime_py"}\n'
        'print(sorted(m for m in sys.modules if m.split(".")[0] in ros))\n')
    out = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == '[]'
