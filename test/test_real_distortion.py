"""
Real lenses (../shared/data/sequences, skipped when absent): the distortion parameters.

``darien_wall``: a distorting pinhole (radtan, k1 -0.233) before 15 nearly coplanar
landmarks; ``darien_stairs``: a fisheye (equidistant) with points up to 73 degrees off
axis. Today's pinhole fit is 2.4 m and 0.35 m off (PROVENANCE.md). The thresholds are the
figures measured on them (README) with margin.
"""

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from uncal_localizer.tools import replay

SEQUENCES = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'sequences'
WALL_CALIBRATION = {
    'intrinsics': [1506.9, 1506.28, 641.176, 524.495], 'distortion_model': 'plumb_bob',
    'distortion_coefficients': [-0.233024, 0.217972, 0.000104351, -9.65731e-05, -0.0913426]}
STAIRS_CALIBRATION = {
    'intrinsics': [286.712, 286.784, 420.914, 396.892], 'distortion_model': 'equidistant',
    'distortion_coefficients': [-0.006671324837952852, 0.03932977095246315,
                                -0.03556782007217407, 0.005536118987947702]}
SIZES = {'darien_wall': (1280, 1024), 'darien_stairs': (848, 800)}

pytestmark = pytest.mark.skipif(not SEQUENCES.is_dir(), reason=f'{SEQUENCES} is absent')


def _run(tmp_path, case: str, out=None, **values) -> replay.ReplayReport:
    width, height = SIZES[case]
    values = {'image_width': width, 'image_height': height, **values}
    lines = ['/**:', '  ros__parameters:'] + [f'    {k}: {v}' for k, v in values.items()]
    params = tmp_path / 'params.yaml'
    params.write_text('\n'.join(lines) + '\n')
    folder = SEQUENCES / case
    report = replay.replay(replay.ReplayOptions(
        bag=str(folder / 'bag'), map_file=str(folder / 'map.yaml'), params_file=str(params),
        ground_truth_topic='/ground_truth/pose', out=out))
    print(case, values, replay.format_report(report))
    return report


@pytest.mark.parametrize('case,values,availability,median', [
    # Known calibration: detections undistorted before the solver (frame mode). The wall's
    # frames whose honest position std passes max_position_std_m (1 m) are held back:
    # measured 90.4 %, 0.25 m, its nearly flat frames solved as the focal MAP fit (76.9 %,
    # 0.27 m before; 85.4 %, 0.29 m with NEES 2.5 before core.frame_covariance).
    ('darien_wall', dict(WALL_CALIBRATION, mode='frame', distortion='none'), 0.72, 0.4),
    ('darien_stairs', dict(STAIRS_CALIBRATION, mode='frame', distortion='none'), 0.8, 0.01),
    # Estimated plumb_bob: the wall with model focal, which survives its nearly coplanar
    # landmarks; the fisheye with k1, k2. In frame mode focal's principal point and aspect
    # are under their prior (82 px here), not held at the centre: the median error is
    # 0.18 m (0.08 m held, 12 px from the true point, but with NEES 25 where it is now 4).
    ('darien_wall', {'mode': 'frame', 'model': 'focal', 'distortion': 'radial2'}, 0.95, 0.25),
    # Tracking: 99.3 % (NEES 5.1, understated) before the reported covariance carried the
    # residuals' autocorrelation (core.tracking.consistency); 86.7 % (NEES 0.41) since, the poses
    # whose inflated position std passes max_position_std_m (1 m) held back.
    ('darien_wall', {'mode': 'tracking', 'model': 'focal', 'distortion': 'radial1'}, 0.85,
     0.12),
    ('darien_stairs', {'mode': 'frame', 'distortion': 'radial2'}, 0.75, 0.04),
    # The equidistant lens (core.cameras.fisheye) on the fisheye: measured 82.4 %, 0.0100 m
    # (fisheye1), 83.3 %, 0.0086 m (fisheye2); plumb_bob radial2 77.5 %, 0.018 m.
    ('darien_stairs', {'mode': 'frame', 'distortion': 'fisheye1'}, 0.8, 0.013),
    ('darien_stairs', {'mode': 'frame', 'distortion': 'fisheye2'}, 0.8, 0.012),
    # On the wall's moderate radtan lens it holds too (96.7 %, 0.169 m; radial2 0.185 m).
    ('darien_wall', {'mode': 'frame', 'distortion': 'fisheye1'}, 0.93, 0.2),
])
def test_real_lens(tmp_path, case, values, availability, median):
    report = _run(tmp_path, case, **values)
    assert report.availability >= availability
    assert report.position_error_m.median < median


def test_auto_chooses_the_fisheye_lens_on_the_fisheye(tmp_path):
    """
    Frame mode, distortion auto: the equidistant lens where plumb_bob cannot follow it.

    Measured 81.4 %, 0.0103 / 0.093 m, NEES 2.06, 335 of 351 poses published as
    equidistant; before (ea8a686, plumb_bob and the division lens only) 76.3 %,
    0.021 / 0.118 m, NEES 4.3.
    """
    out = tmp_path / 'poses'
    report = _run(tmp_path, 'darien_stairs', out=str(out), mode='frame')
    assert report.availability >= 0.79
    assert report.position_error_m.median < 0.014
    assert report.position_error_m.p95 < 0.105
    models = [pose.distortion_model for pose in report.poses]
    assert models.count('equidistant') > 0.6 * len(models)
    # Published as CameraInfo's equidistant: D = [k1, k2, 0, 0].
    assert all(len(pose.distortion) == 4 for pose in report.poses
               if pose.distortion_model == 'equidistant')
    # The output bag's CameraInfo follows each pose's lens: the replay once sized its one
    # encoder from the distortion setting (auto: plumb_bob, 5) and raised on the first
    # equidistant pose.
    with AnyReader([out]) as reader:
        infos = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(
            [c for c in reader.connections if c.topic == '/camera_info'])]
    assert len(infos) == len(report.poses)
    for pose, info in zip(report.poses, infos):
        assert info.distortion_model == pose.distortion_model
        assert np.allclose(info.d, pose.distortion_values())
        assert len(info.d) == (4 if pose.distortion_model == 'equidistant' else 5)
    assert {info.distortion_model for info in infos} == {'equidistant', 'plumb_bob'}


@pytest.mark.parametrize('case,values,nees_mean,above', [
    # Frame mode's covariance (core.frame_covariance, detections.tag_centres), measured
    # NEES mean / share above chi2_3's 99.9 % point: before -> now.
    # stairs: 78 / 33 % -> 4.3 / 4.3 %; radial2 23 / 27 % -> 2.1 / 1.8 %; known lens 2.7 /
    # 3.1 % -> 1.0 / 0 %. Wall: 5.6 / 6.7 % -> 3.3 / 4.0 %; known lens 2.5 / 0.8 % -> 1.6 / 0.3 %.
    # Stairs auto with the fisheye lens: 2.06 / 1.4 %; fisheye1 1.75 / 0.3 %.
    ('darien_stairs', {'mode': 'frame'}, 3.0, 0.03),
    ('darien_stairs', {'mode': 'frame', 'distortion': 'fisheye1'}, 2.5, 0.01),
    ('darien_stairs', {'mode': 'frame', 'distortion': 'radial2'}, 4.0, 0.04),
    ('darien_stairs', dict(STAIRS_CALIBRATION, mode='frame', distortion='none'), 2.5, 0.01),
    ('darien_wall', {'mode': 'frame'}, 5.0, 0.06),
    ('darien_wall', dict(WALL_CALIBRATION, mode='frame', distortion='none'), 3.0, 0.01),
])
def test_frame_mode_covariance_holds_the_error(tmp_path, case, values, nees_mean, above):
    """A frame-by-frame pose's covariance is not far below its error on real lenses."""
    nees = _run(tmp_path, case, **values).position_nees
    assert nees.count > 100
    assert nees.mean < nees_mean
    assert nees.share_above_limit < above


@pytest.mark.parametrize('case,values,availability,median,p95,nees_mean', [
    # The defaults (tracking, distortion auto): the lens in the filter state. Measured
    # 100 %, 0.062 / 0.22 m, NEES 0.16 on the wall and 89.3 %, 0.024 / 0.119 m, NEES 2.55
    # on the stairs (0.031 / 0.158 m, NEES 3.41 while the track check weighed the track
    # against a cold start without the residuals' correlation; with the lens frozen at the
    # cold start 88.6 %, 0.20 / 0.51 m and 84.5 %, 0.050 / 0.49 m). The stairs since auto
    # chooses the equidistant lens (core.cameras.fisheye, tracked as fisheye2): 89.3 %,
    # 0.0074 / 0.042 m, NEES 0.47; fisheye3 set: 0.0074 / 0.037 m, NEES 0.31.
    ('darien_wall', {}, 0.97, 0.09, 0.35, 1.0),
    ('darien_stairs', {}, 0.85, 0.011, 0.06, 1.0),
    ('darien_stairs', {'distortion': 'fisheye3'}, 0.85, 0.009, 0.045, 1.0),
    # fixed_lens (both lenses are fixed-focus): the internals and lens learned over the
    # track. Measured 100 %, 0.051 / 0.135 m, NEES 0.24 on the wall (the p95 asserted fails
    # without it: 0.22 m) and 89.3 %, 0.0062 / 0.034 m, NEES 0.38 on the stairs with
    # fisheye3 (auto: 0.0070 / 0.038 m).
    ('darien_wall', {'fixed_lens': 'true'}, 0.97, 0.06, 0.17, 1.0),
    ('darien_stairs', {'fixed_lens': 'true', 'distortion': 'fisheye3'}, 0.85, 0.0069, 0.04,
     1.0),
])
def test_real_lens_tracked_by_the_filter(tmp_path, case, values, availability, median, p95,
                                         nees_mean):
    report = _run(tmp_path, case, **values)
    assert report.availability >= availability
    assert report.position_error_m.median < median
    assert report.position_error_m.p95 < p95
    # The published covariance stands behind the pose: camera-centre NEES (3 dof); 1.0 and
    # 69 before core.tracking.consistency.
    assert report.position_nees.mean <= nees_mean
    assert report.position_nees.share_above_limit < 0.025
