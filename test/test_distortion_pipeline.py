"""Distortion through the pipeline, replay and CameraInfo: known, estimated, flagged."""

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from uncal_localizer.bags.cdr import OutputEncoder
from uncal_localizer.core.cameras.radial import RadialIntrinsics
from uncal_localizer.core.pose_radial import RADIAL_FLAG
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.lens import LensCorrection
from uncal_localizer.localizer_config import localizer_parameters, pipeline_config
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.scenarios import build
from uncal_localizer.tools import replay

DATA = Path(__file__).resolve().parent / 'data'
TRUTH = '/ground_truth/pose'


def _params(path: Path, **values) -> str:
    lines = ['/**:', '  ros__parameters:']
    for key, value in values.items():
        lines.append(f'    {key}: {value}')
    path.write_text('\n'.join(lines) + '\n')
    return str(path)


def _replay(tmp_path, name='distorted_zoom', out=None, **values):
    bag = DATA / name
    options = replay.ReplayOptions(bag=str(bag), map_file=str(bag / 'map.yaml'),
                                   params_file=_params(tmp_path / 'p.yaml', **values),
                                   ground_truth_topic=TRUTH, out=out)
    return replay.replay(options)


@pytest.mark.parametrize('mode,limits', [('frame', (1.0, 0.04, 0.15)),
                                         ('tracking', (1.0, 0.025, 0.09))])
def test_distorted_regression_bag_with_auto(tmp_path, mode, limits):
    """The zoom lens whose k1 follows the zoom (-0.15 wide, -0.05 tele), distortion auto."""
    availability, median, p95 = limits
    pinhole = _replay(tmp_path, mode=mode, distortion='none')
    auto = _replay(tmp_path, mode=mode, distortion='auto')
    print(mode, replay.format_report(auto))
    assert auto.availability >= availability
    assert auto.position_error_m.median < median
    assert auto.position_error_m.p95 < p95
    # Today's pinhole fit is several times worse, and says so.
    assert pinhole.position_error_m.median > 3 * auto.position_error_m.median
    assert pinhole.distortion_flagged > 0
    # Frame mode fits the lens on every frame; tracking carries k1 in the filter state, so
    # no frame is left with a radial pattern as the zoom changes it.
    assert auto.distortion_flagged == 0


def test_camera_info_publishes_the_estimated_plumb_bob(tmp_path):
    out = tmp_path / 'out'
    report = _replay(tmp_path, out=str(out), mode='frame', distortion='radial1')
    with AnyReader([out]) as reader:
        infos = [reader.deserialize(raw, c.msgtype) for c, _, raw in
                 reader.messages([c for c in reader.connections if c.topic == '/camera_info'])]
    assert len(infos) == report.published
    k1 = np.array([info.d[0] for info in infos])
    assert all(info.distortion_model == 'plumb_bob' and len(info.d) == 5 for info in infos)
    assert np.all(np.asarray([info.d[1:] for info in infos]) == 0.0)
    # The truth goes from -0.15 (wide) to -0.05 (tele): every estimate is barrel, in range.
    assert np.all((k1 < 0.0) & (k1 > -0.25))
    assert [list(p.distortion) for p in report.poses] == [list(i.d) for i in infos]


def _scenario_frames(name, count):
    scenario = build(name, duration_s=count / 10.0)
    scenario = type(scenario)(**{**scenario.__dict__, 'rate_hz': 10.0})
    return scenario, list(scenario.frames(seed=3))


@pytest.mark.parametrize('mode', ['frame', 'tracking'])
def test_known_distortion_coefficients_undistort_before_the_solver(mode):
    scenario, frames = _scenario_frames('distorted_fixed', 40)
    truth = frames[0].truth.intrinsics
    params = localizer_parameters({
        'mode': mode, 'image_width': 640, 'image_height': 480,
        'intrinsics': [truth.fx, truth.fy, truth.u0, truth.v0],
        'distortion_coefficients': list(truth.plumb_bob)})
    known = LocalizerPipeline(scenario.landmark_map, pipeline_config(params))
    plain = LocalizerPipeline(scenario.landmark_map, PipelineConfig(
        mode=mode, image_size=(640, 480)))
    errors = {'known': [], 'plain': []}
    planar_flags = []
    for frame in frames:
        detections = DetectionFrame(frame.stamp_ns, 'camera', frame.ids, frame.pixels)
        for name, pipeline in (('known', known), ('plain', plain)):
            result = pipeline.process(detections)
            if result.accepted:
                errors[name].append(np.linalg.norm(result.estimate.camera_position
                                                   - frame.truth.camera_position))
            if name == 'known' and result.accepted:
                assert result.distortion == truth.plumb_bob
                if result.estimate.model == 'focal':  # frame mode: a flat view's MAP fit
                    planar_flags.append(RADIAL_FLAG in result.flags)
                else:
                    assert RADIAL_FLAG not in result.flags
    assert len(errors['known']) >= 38
    # The score test at a MAP fit of one flat view (the first frame sees a wall) fires on
    # about 1 % of such fits with no distortion at all, as at model focal's.
    assert sum(planar_flags) <= 1
    assert np.median(errors['known']) < 0.03
    assert np.median(errors['known']) < 0.25 * np.median(errors['plain'])


@pytest.mark.parametrize('mode', ['frame', 'tracking'])
def test_pinhole_frames_of_a_distorting_lens_are_flagged(mode):
    # Tracking checks the track at its cold start and once a second; the flag holds on
    # every pose in between, so /diagnostics (its last pose) keeps the warning up.
    scenario, frames = _scenario_frames('distorted_fixed', 40)
    pipeline = LocalizerPipeline(scenario.landmark_map, PipelineConfig(
        mode=mode, image_size=(640, 480), distortion='none'))
    results = [pipeline.process(DetectionFrame(f.stamp_ns, 'camera', f.ids, f.pixels))
               for f in frames]
    accepted = [r for r in results if r.accepted]
    assert len(accepted) >= 20
    assert sum(RADIAL_FLAG in r.flags for r in accepted) >= 0.9 * len(accepted)


def test_lens_correction_matches_the_distortion_it_undoes():
    k = RadialIntrinsics(520.0, 512.0, 322.0, 238.0, -0.25, 0.05)
    rng = np.random.default_rng(1)
    ab = rng.uniform(-0.6, 0.6, (50, 2))
    r2 = np.sum(ab * ab, axis=1)
    distorted = ab * (1 + r2 * (-0.25 + 0.05 * r2))[:, None]
    raw = distorted * [k.fx, k.fy] + [k.u0, k.v0]
    lens = LensCorrection(k, 'plumb_bob', k.plumb_bob)
    assert np.allclose(lens.undistort(raw), ab * [k.fx, k.fy] + [k.u0, k.v0], atol=1e-6)
    fisheye = LensCorrection(k, 'equidistant', (0.0, 0.0, 0.0, 0.0))
    theta = np.arctan(np.sqrt(r2))
    equidistant = (ab * (theta / np.sqrt(r2))[:, None]) * [k.fx, k.fy] + [k.u0, k.v0]
    assert np.allclose(fisheye.undistort(equidistant), ab * [k.fx, k.fy] + [k.u0, k.v0],
                       atol=1e-6)


@pytest.mark.parametrize('values,message', [
    ({'distortion_coefficients': [-0.2, 0.0, 0.0, 0.0, 0.0]}, 'need the calibration'),
    ({'distortion_coefficients': [-0.2, 0.0], 'intrinsics': [500.0, 500.0, 320.0, 240.0]},
     'takes 5 coefficients'),
    ({'distortion_coefficients': [-0.2, 0.0, 0.0, 0.0, 0.0], 'distortion': 'radial1',
      'intrinsics': [500.0, 500.0, 320.0, 240.0]}, 'set distortion to none or auto'),
    ({'distortion': 'radial1', 'motion': 'planar',
      'camera_to_base': [0.0, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5]}, 'motion free'),
])
def test_distortion_parameters_are_checked(values, message):
    with pytest.raises(ValueError, match=message):
        pipeline_config(localizer_parameters(values))


def test_encoder_writes_the_distortion():
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    encoder = OutputEncoder('map', (640, 480), 'equidistant', 4)
    data = encoder.camera_info(1, 2, [1.0] * 9, [2.0] * 12, [0.1, -0.2, 0.3, -0.4])
    msg = store.deserialize_cdr(data, 'sensor_msgs/msg/CameraInfo')
    assert msg.distortion_model == 'equidistant'
    assert list(msg.d) == [0.1, -0.2, 0.3, -0.4]
    assert list(msg.k) == [1.0] * 9 and list(msg.p) == [2.0] * 12
    with pytest.raises(ValueError, match='D has 2 values'):
        encoder.camera_info(1, 2, [1.0] * 9, [2.0] * 12, [0.1, 0.2])
