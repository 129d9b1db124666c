"""
Live faults against the real localizer executable over DDS, judged against ground truth.

The simulator's scenarios give detections and the true camera of every frame; the probe
streams them (one frame per spin, so about 20-60 Hz) and compares each published pose
with the truth of the frame whose stamp it carries. Faults: detector silence, sudden zoom
steps, landmarks disappearing, bursts of 50 % outliers, time jumping back (stamps and
/clock, with use_sim_time), and the node restarted mid-stream.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.maps.landmark_map import write_params_file
from uncal_localizer.simulation.scenarios import build

ACCURATE_M = 0.15   # one frame's cold start is within ~10 cm, a tracked pose ~1-3 cm
GROSS_M = 0.5       # never published, whatever the input
LOST_AFTER_S = 0.5
SEND_RATE_HZ = 30.0  # frames are paced like a camera


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec


def _state(array: DiagnosticArray) -> str:
    return {kv.key: kv.value for kv in array.status[0].values}.get('state', '')


class Rig:
    """The localizer process, a probe, and the record of every frame sent and pose seen."""

    def __init__(self, folder):
        self.folder = folder
        scenario = build('fixed_internals')
        self.params = folder / 'map.yaml'
        write_params_file(str(self.params), scenario.landmark_map, extra={
            'image_width': 640, 'image_height': 480, 'lost_after_s': LOST_AFTER_S})
        self.probe = Probe('fault_probe')
        node = self.probe.node
        self.poses = self.probe.collect(PoseStamped, 'pose')
        self.infos = self.probe.collect(CameraInfo, 'camera_info')
        self.diags = self.probe.collect(DiagnosticArray, '/diagnostics')
        self.publisher = node.create_publisher(PointCloud2, 'detections',
                                               qos_profile_sensor_data)
        self.clock = node.create_publisher(Clock, '/clock', 10)
        self.truth = {}
        self.process = None
        self.restarts = 0
        self.start()

    def start(self, *ros_args) -> None:
        """Start (or restart) the localizer and wait until it subscribes."""
        self.restarts += 1
        self.process = NodeProcess('localizer', ['--params-file', str(self.params),
                                                 *ros_args],
                                   self.folder / f'log{self.restarts}.txt')
        assert self.probe.wait_for(lambda: self.publisher.get_subscription_count() > 0,
                                   20.0), self.process.log()

    def send(self, frame, stamp_ns: int, ids=None, pixels=None, clock=False) -> None:
        """Publish one simulated frame at ``stamp_ns`` (optionally with changed content)."""
        ids = frame.ids if ids is None else ids
        pixels = frame.pixels if pixels is None else pixels
        self.truth[stamp_ns] = frame.truth
        if clock:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 10 ** 9)
            self.clock.publish(msg)
        self.publisher.publish(encode_pointcloud(
            DetectionFrame(stamp_ns, 'camera_optical', ids, pixels), PointCloud2, PointField))

    def stream(self, frames, offset_ns: int, until=None, timeout=15.0, change=None,
               clock=False, sent=None) -> list:
        """
        Send ``frames`` one per spin until they run out (or ``until()`` holds).

        Return the stamps sent. ``change(index, frame)`` may return (ids, pixels).
        """
        frames = list(frames)
        sent = [] if sent is None else sent
        next_send = [time.monotonic()]

        def step():
            # Paced at the camera rate: a burst would outrun the 1 Hz diagnostics.
            if len(sent) < len(frames) and time.monotonic() >= next_send[0]:
                next_send[0] += 1.0 / SEND_RATE_HZ
                frame = frames[len(sent)]
                ids, pixels = (None, None) if change is None else change(len(sent), frame)
                stamp = frame.stamp_ns + offset_ns
                self.send(frame, stamp, ids, pixels, clock=clock)
                sent.append(stamp)
        done = (lambda: len(sent) == len(frames)) if until is None else until
        if not self.probe.wait_for(done, timeout, while_waiting=step):
            last = self.diags[-1].status[0].values if self.diags else []
            values = {kv.key: kv.value for kv in last}
            raise AssertionError(f'{self.process.log()}\nsent {len(sent)} of {len(frames)}; '
                                 f'last diagnostics: {values}')
        return sent

    def settle(self, frames, offset_ns: int, clock=False) -> list:
        """Send clean frames until one of them is answered: everything before is in."""
        mark = len(self.poses)
        stamps = []

        def answered():
            return any(_stamp(p) in stamps for p in self.poses[mark:])
        return self.stream(frames, offset_ns, until=answered, clock=clock, sent=stamps)

    def error_m(self, pose: PoseStamped) -> float:
        truth = self.truth[_stamp(pose)]
        p = pose.pose.position
        return float(np.linalg.norm(np.array([p.x, p.y, p.z]) - truth.camera_position))

    def poses_for(self, stamps) -> list:
        wanted = set(stamps)
        return [p for p in self.poses if _stamp(p) in wanted]

    def close(self) -> None:
        alive = self.process.alive()
        log = self.process.log()
        code = self.process.stop()
        self.probe.close()
        assert alive, 'the localizer died:\n' + log
        assert code == 0, log


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp('faults'))
    yield rig
    rig.close()


def _frames(name: str, start_s: float, stop_s: float, seed: int = 0) -> list:
    scenario = build(name, duration_s=stop_s)
    first = scenario.start_ns + int(start_s * 1e9)
    return [f for f in scenario.frames(seed) if f.stamp_ns >= first]


def _assert_no_gross_pose(rig) -> None:
    errors = [rig.error_m(p) for p in rig.poses]
    assert max(errors) < GROSS_M, f'gross pose published: {max(errors):.2f} m'


def test_detector_silence_goes_lost_and_republishes_nothing(rig):
    frames = _frames('fixed_internals', 0.0, 6.0)
    # Keep the second half for the return: frames go out faster than diagnostics (1 Hz).
    sent = rig.stream(frames[:90], 0, until=lambda: len(rig.poses) >= 5 and rig.diags and
                      _state(rig.diags[-1]) == 'tracking')
    errors = [round(rig.error_m(p), 3) for p in rig.poses]
    assert max(errors[2:]) < ACCURATE_M, errors
    # The detector goes silent.
    assert rig.probe.wait_for(lambda: rig.diags and _state(rig.diags[-1]) == 'lost', 5.0), \
        [_state(d) for d in rig.diags]
    lost_at = len(rig.diags)
    after_lost = len(rig.poses)
    assert rig.probe.wait_for(lambda: len(rig.diags) >= lost_at + 2, 5.0)
    assert len(rig.poses) == after_lost, 'a pose was published while silent'
    assert _state(rig.diags[-1]) == 'lost'
    assert {_stamp(p) for p in rig.poses} <= set(sent), 'a pose with an unknown stamp'
    assert len({_stamp(p) for p in rig.poses}) == len(rig.poses), 'a pose was republished'
    # The detector comes back: poses resume.
    resumed = rig.settle(frames[90:], 0)
    assert rig.poses_for(resumed)
    _assert_no_gross_pose(rig)


def test_sudden_zoom_step_poses_resume_accurately(rig):
    offset = 100 * 10 ** 9
    frames = _frames('zoom_steps', 4.3, 6.3)
    step_ns = build('zoom_steps').start_ns + 5 * 10 ** 9 + offset
    sent = rig.stream(frames, offset)
    rig.settle(_frames('zoom_steps', 6.3, 9.0), offset)
    before = [p for p in rig.poses_for(sent) if _stamp(p) < step_ns]
    after = [p for p in rig.poses_for(sent) if _stamp(p) >= step_ns + 3 * 10 ** 8]
    assert before and after, (len(before), len(after))
    assert all(rig.error_m(p) < ACCURATE_M for p in after), \
        [round(rig.error_m(p), 3) for p in after]
    # The focal length jumped from 480 to 760 px: camera_info follows it.
    fx = [info.k[0] for info in rig.infos if _stamp(info) >= step_ns + 3 * 10 ** 8]
    assert fx and abs(fx[-1] - 760.0) / 760.0 < 0.05, fx[-3:]
    _assert_no_gross_pose(rig)


@pytest.mark.parametrize('keep', [5, 3])
def test_too_few_landmarks_publish_nothing_then_recover(rig, keep):
    offset = (200 + keep) * 10 ** 9
    rig.settle(_frames('fixed_internals', 0.0, 3.0), offset)
    starved = rig.stream(_frames('fixed_internals', 3.0, 4.0), offset,
                         change=lambda i, f: (f.ids[:keep], f.pixels[:keep]))
    recovered = rig.settle(_frames('fixed_internals', 4.0, 8.0), offset)
    assert rig.poses_for(starved) == [], f'a pose from {keep} landmarks'
    assert len(recovered) <= 15, f'{len(recovered)} frames to recover'
    assert all(rig.error_m(p) < ACCURATE_M for p in rig.poses_for(recovered))
    assert rig.process.alive(), rig.process.log()


def test_bursts_of_half_outliers_publish_no_gross_pose(rig):
    offset = 300 * 10 ** 9
    rng = np.random.default_rng(5)
    rig.settle(_frames('fixed_internals', 0.0, 3.0), offset)

    def corrupt(index, frame):
        if (index // 8) % 2 == 0:  # bursts of 8 frames with half the detections wrong
            return None, None
        pixels = frame.pixels.copy()
        wrong = rng.permutation(len(pixels))[:len(pixels) // 2]
        pixels[wrong] = rng.uniform((0, 0), (640, 480), (len(wrong), 2))
        return frame.ids, pixels
    sent = rig.stream(_frames('fixed_internals', 3.0, 5.0), offset, change=corrupt)
    rig.settle(_frames('fixed_internals', 5.0, 8.0), offset)
    answered = rig.poses_for(sent)
    errors = [rig.error_m(p) for p in answered]
    assert max(errors) < GROSS_M, f'gross pose under outliers: {max(errors):.2f} m'
    assert len(answered) >= len(sent) // 3, f'{len(answered)}/{len(sent)} answered'
    _assert_no_gross_pose(rig)


def test_stamps_jumping_back_reset_cleanly_and_keep_localizing(rig):
    offset = 400 * 10 ** 9
    late = rig.settle(_frames('fixed_internals', 6.0, 9.0), offset)
    # A looped bag: the stamps jump back 6 s; the trajectory restarts too.
    looped = rig.settle(_frames('fixed_internals', 0.0, 3.0), offset)
    assert rig.poses_for(late) and rig.poses_for(looped)
    errors = [round(rig.error_m(p), 3) for p in rig.poses_for(looped)]
    assert max(errors) < ACCURATE_M, errors
    assert len(looped) <= 15, f'{len(looped)} frames to localize after the jump'
    assert rig.process.alive(), rig.process.log()


def test_restart_mid_stream_then_sim_time_clock_jumping_back(rig):
    offset = 500 * 10 ** 9
    frames = _frames('fixed_internals', 0.0, 12.0)
    rig.settle(frames[:60], offset)
    assert rig.process.stop() == 0, rig.process.log()
    rig.start('-p', 'use_sim_time:=true')
    # Mid-stream: the first frames after the restart are answered within a few frames.
    resumed = rig.settle([f for f in frames if f.stamp_ns > frames[60].stamp_ns][:60],
                         offset)
    assert len(resumed) <= 10, f'{len(resumed)} frames to track after the restart'
    # With use_sim_time and /clock from the "bag", loop back to the bag's start.
    marks = len(rig.diags)
    rig.stream(frames[120:200], offset, clock=True, until=lambda: len(rig.diags) > marks,
               timeout=10.0)
    looped = rig.stream(frames[:40], offset, clock=True)
    rig.settle(frames[40:100], offset, clock=True)
    answered = rig.poses_for(looped)
    got = [looped.index(_stamp(p)) for p in answered]
    # The probe outpaces the solver (keep-last QoS drops the oldest): answers are sparse
    # but must start at once after the jump and go on to the end.
    assert len(got) >= len(looped) // 4 and min(got) <= 3 and max(got) >= len(looped) - 8, \
        f'answered frames {got} of {len(looped)}'
    assert all(rig.error_m(p) < ACCURATE_M for p in answered)
    # Diagnostics run on the (jumped back) sim clock and still report tracking.
    marks = len(rig.diags)
    rig.stream(frames[100:200], offset, clock=True, timeout=10.0, until=lambda: len(
        rig.diags) > marks + 1 and _state(rig.diags[-1]) == 'tracking')
    _assert_no_gross_pose(rig)
