"""The real detector executable over real DDS: images in, tag landmark detections out."""

from pathlib import Path

import cv2
import numpy as np
import official_tags
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from sensor_msgs.msg import Image, PointCloud2
from uncal_localizer.detections.pointcloud import decode_pointcloud
from uncal_localizer.nodes import detector
from uncal_localizer.vision.fiducials import FiducialDetector

SIDE = 96
PLACEMENTS = {1: (40, 40), 12: (200, 60), 300: (90, 170)}  # tag id -> column, row
SIGMA_PX = 0.4
FRAME_ID = 'camera_optical'


def start_detector(ros_args: list, log_path: Path) -> NodeProcess:
    """Start PREFIX/lib/uncal_localizer/detector with these --ros-args."""
    return NodeProcess('detector', ros_args, log_path)


def scene(shape=(320, 400)) -> tuple:
    """Official tags on a white canvas and {landmark id: true pixel} (centre and corners)."""
    if not official_tags.PRESENT:
        pytest.skip(f'official AprilTag images absent: {official_tags.ROOT}')
    canvas = np.full(shape, 255, np.uint8)
    truth = {}
    for tag_id, (col, row) in PLACEMENTS.items():
        canvas[row:row + SIDE, col:col + SIDE] = official_tags.official_tag('tag36h11', tag_id,
                                                                            SIDE)
        x0, y0, x1, y1 = col - 0.5, row - 0.5, col + SIDE - 0.5, row + SIDE - 0.5
        points = [((x0 + x1) / 2, (y0 + y1) / 2), (x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        truth.update({10 * tag_id + k: np.array(p) for k, p in enumerate(points)})
    return canvas, truth


def image_msg(gray: np.ndarray, encoding: str, stamp_ns: int, padding: int = 0) -> Image:
    """Build a sensor_msgs/Image of the grey picture in mono8, bgr8 or rgb8, rows padded."""
    pixels = gray if encoding == 'mono8' else cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    height, width = gray.shape
    rows = pixels.reshape(height, -1)
    rows = np.concatenate((rows, np.zeros((height, padding), np.uint8)), axis=1)
    msg = Image(height=height, width=width, encoding=encoding, is_bigendian=0,
                step=rows.shape[1], data=rows.tobytes())
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id = FRAME_ID
    return msg


@pytest.fixture(scope='module')
def running_detector(tmp_path_factory):
    """Start the detector with a sigma; stop it after the module, expecting a clean exit."""
    folder = tmp_path_factory.mktemp('detector')
    process = start_detector(['-p', f'sigma_px:={SIGMA_PX}'], folder / 'log.txt')
    yield process
    assert process.alive(), 'the detector died:\n' + process.log()
    assert process.stop() == 0, process.log()


@pytest.fixture()
def probe():
    probe = Probe()
    yield probe
    probe.close()


def _answer(probe, publisher, clouds, msg, timeout=60.0):
    """Publish msg every few spins until a cloud with its stamp arrives; return that cloud."""
    stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
    counter = {'n': 0}

    def matching():
        return [c for c in clouds if (c.header.stamp.sec, c.header.stamp.nanosec) == stamp]

    def publish():
        counter['n'] += 1
        if counter['n'] % 10 == 1:
            publisher.publish(msg)
    assert probe.wait_for(lambda: matching(), timeout, while_waiting=publish), \
        f'no detections for the image stamped {stamp}'
    return matching()[0]


def _check_cloud(cloud, truth, sigma):
    assert cloud.header.frame_id == FRAME_ID
    frame = decode_pointcloud(cloud)
    assert sorted(frame.ids.tolist()) == sorted(truth)
    for landmark, pixel in zip(frame.ids, frame.pixels):
        assert np.linalg.norm(pixel - truth[int(landmark)]) < 1.0, (landmark, pixel)
    if sigma is None:
        assert frame.sigmas is None
    else:
        assert np.array_equal(frame.sigmas, np.full(len(frame), sigma))


@pytest.mark.parametrize('encoding, padding', [('mono8', 0), ('bgr8', 4), ('rgb8', 0)])
def test_image_in_detections_out(running_detector, probe, encoding, padding):
    gray, truth = scene()
    clouds = probe.collect(PointCloud2, 'detections')
    publisher = probe.node.create_publisher(Image, 'image', qos_profile_sensor_data)
    stamp_ns = 1_700_000_000_123_456_789 + len(encoding) * 1000 + padding
    cloud = _answer(probe, publisher, clouds, image_msg(gray, encoding, stamp_ns, padding))
    assert cloud.header.stamp.sec * 1_000_000_000 + cloud.header.stamp.nanosec == stamp_ns
    _check_cloud(cloud, truth, SIGMA_PX)


def test_bad_images_are_dropped_and_the_node_keeps_answering(running_detector, probe):
    gray, truth = scene()
    clouds = probe.collect(PointCloud2, 'detections')
    publisher = probe.node.create_publisher(Image, 'image', qos_profile_sensor_data)
    assert probe.wait_for(lambda: publisher.get_subscription_count() > 0, 10.0)
    wrong_encoding = image_msg(gray, 'mono8', 5_000_000_001)
    wrong_encoding.encoding = 'yuv422'
    truncated = image_msg(gray, 'bgr8', 5_000_000_002)
    truncated.data = truncated.data[:-7]
    short_step = image_msg(gray, 'mono8', 5_000_000_003)
    short_step.step = gray.shape[1] - 1
    bad = [wrong_encoding, truncated, short_step, Image()]

    def publish_bad():
        for msg in bad:
            publisher.publish(msg)
    log = running_detector.log
    # The warning is throttled (one line per 5 s), so any of the four may be the one logged.
    assert probe.wait_for(lambda: 'image dropped' in log(), 15.0,
                          while_waiting=publish_bad), log()
    assert running_detector.alive(), log()
    cloud = _answer(probe, publisher, clouds, image_msg(gray, 'mono8', 6_000_000_000))
    _check_cloud(cloud, truth, SIGMA_PX)
    bad_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in bad}
    assert not [c for c in clouds if (c.header.stamp.sec, c.header.stamp.nanosec)
                in bad_stamps], 'a malformed image must not produce detections'


def test_image_without_tags_gives_an_empty_cloud(running_detector, probe):
    clouds = probe.collect(PointCloud2, 'detections')
    publisher = probe.node.create_publisher(Image, 'image', qos_profile_sensor_data)
    blank = np.full((120, 160), 255, np.uint8)
    cloud = _answer(probe, publisher, clouds, image_msg(blank, 'mono8', 7_000_000_000))
    assert cloud.width == 0 and len(decode_pointcloud(cloud)) == 0


def test_start_up_log_says_how_opencvs_corners_are_relabelled(running_detector, probe):
    """The measured turn is in the log (it answered an image, so start-up is done)."""
    test_image_without_tags_gives_an_empty_cloud(running_detector, probe)
    turns = FiducialDetector().quarter_turns
    log = running_detector.log()
    assert 'detecting DICT_APRILTAG_36h11 tags (all)' in log
    if turns:
        assert f'corners re-labelled by {90 * turns} degrees to the official tag' in log
    else:
        assert 're-labelled' not in log


def test_tag_filter_without_sigma(tmp_path, probe):
    process = start_detector(['-p', 'tag_ids:=[12, 300]', '-p', 'image_qos:=reliable',
                              '-r', 'image:=camera/image_raw'], tmp_path / 'log.txt')
    try:
        gray, truth = scene()
        clouds = probe.collect(PointCloud2, 'detections')
        publisher = probe.node.create_publisher(Image, 'camera/image_raw', 10)
        cloud = _answer(probe, publisher, clouds, image_msg(gray, 'mono8', 8_000_000_000))
        _check_cloud(cloud, {i: p for i, p in truth.items() if i // 10 in (12, 300)}, None)
    finally:
        assert process.stop() == 0, process.log()


@pytest.mark.parametrize('ros_args, message', [
    (['-p', 'dictionary:=DICT_APRILTAG_99h99'], 'unknown fiducial dictionary'),
    (['-p', 'tag_ids:=[1, 587]'], 'tag id 587 is not in DICT_APRILTAG_36h11'),
    (['-p', 'image_qos:=fast'], 'image_qos'),
])
def test_bad_parameters_stop_at_startup_with_message(tmp_path, ros_args, message):
    process = start_detector(ros_args, tmp_path / 'log.txt')
    code = process.process.wait(60)
    log = process.log()
    process.stop()
    assert code == 2, log
    assert 'cannot start' in log and message in log, log


def test_help_prints_usage_and_parameters(capsys):
    with pytest.raises(SystemExit) as done:
        detector.main(['detector', '--help'])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert 'usage' in out
    for spec in detector.PARAMETERS:
        assert spec.name in out
