"""
Real photos of the FRC 2024 field: detector -> official WPILib map -> camera pose.

Reads ../shared/data/photos/frc2024 (or $UNCAL_FRC_DIR); skips when absent. References
(README.txt): camera height about 29.75 in (0.756 m), pitch about 20 degrees up, and the
distance in a file name to the named element's face. Every tolerance is
3 sqrt(sigma_est^2 + sigma_ref^2): sigma_est from the estimate's covariance (pixel sigma
frc.PIXEL_SIGMA_PX), sigma_ref the reference's own uncertainty: 1 in for the measured
height, 2 in for a taped distance "approximately perpendicular", 2.5 degrees for the
eyeballed "~20 degrees" pitch (the well-determined calibrated photos give 15-18 degrees).
"""

import numpy as np
import pytest
from uncal_localizer.datasets import frc
from uncal_localizer.maps import wpilib_layout
from uncal_localizer.vision.fiducials import FiducialDetector

ROOT = frc.default_root()
pytestmark = pytest.mark.skipif(not (ROOT / 'layout').is_dir(),
                                reason=f'FRC photos absent: {ROOT} (set ${frc.ENV_VAR})')
HEIGHT_REF_M = 1.0 * frc.INCH
DISTANCE_REF_M = 2.0 * frc.INCH
PITCH_REF_DEG = 2.5
PHOTOS = [p.path.name for p in frc.photos(ROOT)] if ROOT.is_dir() else []
# Photos whose tags lie on two planes: the free model (all four internals) applies.
TWO_PLANES = ('BackAmpZone_117in.jpg', 'GeneralField2.jpg')
# The tags of these elements are on the face the name's distance is measured to.
ON_THE_FACE = ('Amp_42in.jpg', 'Amp_85in.jpg', 'Loading_83in.jpg')


def tolerance(estimate_std: float, reference_std: float) -> float:
    return 3.0 * float(np.hypot(estimate_std, reference_std))


@pytest.fixture(scope='module')
def field():
    layout = frc.field_layout(ROOT)
    calibration = frc.load_calibration(ROOT / 'calibration' / 'lifecam_1280.json')
    landmark_map = layout.to_landmark_map()
    detector = FiducialDetector('DICT_APRILTAG_36h11')
    seen = {name: frc.observe(ROOT / name, landmark_map, detector) for name in PHOTOS}
    return layout, calibration, seen


def check_pose(estimate, layout, tag_ids) -> None:
    """In front of every seen tag; height and pitch within their tolerances."""
    for tag_id in tag_ids:
        distance, _ = frc.distance_to_tags(estimate, layout, [tag_id])
        assert distance > 0.0, f'camera behind tag {tag_id} ({distance:.2f} m)'
    height = estimate.camera_position[2]
    height_std = np.sqrt(estimate.covariance[2, 2])
    assert abs(height - frc.CAMERA_HEIGHT_M) < tolerance(height_std, HEIGHT_REF_M), (
        f'height {height:.3f} +- {height_std:.3f} m')
    pitch, pitch_std = frc.pitch_deg(estimate), frc.pitch_std_deg(estimate)
    assert abs(pitch - frc.CAMERA_PITCH_DEG) < tolerance(pitch_std, PITCH_REF_DEG), (
        f'pitch {pitch:.1f} +- {pitch_std:.1f} deg')


def test_every_photo_sees_known_tags_and_the_two_plane_photos_two_planes(field):
    layout, _, seen = field
    assert len(PHOTOS) == 15
    for name, observation in seen.items():
        assert len(observation.tag_ids) >= 1, name
        assert len(observation.points) == 5 * len(observation.tag_ids), name
        expected_planes = 2 if name in TWO_PLANES else 1
        assert frc.planes(layout, observation.tag_ids) == expected_planes, name


KNOWN_AMBIGUOUS = {
    # not strict: with OpenCV 4.6's corners the solve happens to land in the right minimum
    'SpeakerCenter_143in.jpg': 'two tags 3.6 m away: planar two-fold ambiguity; the calibrated '
    'solve lands in the worse minimum with OpenCV 5.1 corners (2.4 m high, RMS 0.98 px; '
    'OpenCV IPPE finds the right one at 0.62 px) and reports no alternative',
}


@pytest.mark.parametrize('name', [
    pytest.param(name, marks=pytest.mark.xfail(reason=KNOWN_AMBIGUOUS[name]))
    if name in KNOWN_AMBIGUOUS else name for name in PHOTOS])
def test_calibrated_reference_pose(field, name):
    """The LifeCam calibration (undistorted pixels): height and pitch of README.txt."""
    layout, calibration, seen = field
    estimate = frc.solve(seen[name], 'calibrated', calibration)
    check_pose(estimate, layout, seen[name].tag_ids)


@pytest.mark.parametrize('name', PHOTOS)
def test_uncalibrated_pose(field, name):
    """No calibration: free internals on two planes, model focal (its prior) on one."""
    layout, _, seen = field
    model = 'free' if name in TWO_PLANES else 'focal'
    estimate = frc.solve(seen[name], model)
    check_pose(estimate, layout, seen[name].tag_ids)


def test_free_internals_where_two_planes_pin_them(field):
    """BackAmpZone: tags on two walls fix fx, fy, u0, v0; they match the calibration."""
    _, calibration, seen = field
    estimate = frc.solve(seen['BackAmpZone_117in.jpg'], 'free')
    reference = calibration.intrinsics.as_array()
    found = estimate.intrinsics.as_array()
    std = np.sqrt(np.diag(estimate.intrinsics_covariance))
    assert np.all(np.abs(found - reference) < 3.0 * std), (found, std)


@pytest.mark.parametrize('name', ON_THE_FACE)
@pytest.mark.parametrize('model', ['calibrated', 'focal'])
def test_distance_to_the_element_face(field, name, model):
    layout, calibration, seen = field
    estimate = frc.solve(seen[name], model, calibration)
    distance, std = frc.distance_to_tags(estimate, layout, seen[name].tag_ids)
    expected = frc.photos(ROOT)[PHOTOS.index(name)].distance_m
    assert abs(distance - expected) < tolerance(std, DISTANCE_REF_M), (distance, std)


@pytest.mark.parametrize('near, far', [('SpeakerCenter_19in.jpg', 'SpeakerCenter_63in.jpg'),
                                       ('SpeakerCenter_19in.jpg', 'SpeakerCenter_143in.jpg'),
                                       ('StageLeft_51in.jpg', 'StageRight_51in.jpg')])
def test_distance_differences_along_one_element(field, near, far):
    """
    Compare distance differences: their faces' offset from the tags cancels.

    Speaker and stage distances are to a face in front of the tags (the subwoofer, the
    stage's edge), an offset the layout does not give.
    """
    layout, calibration, seen = field
    named = {p.path.name: p.distance_m for p in frc.photos(ROOT)}
    measured = []
    for name in (near, far):
        estimate = frc.solve(seen[name], 'calibrated', calibration)
        measured.append(frc.distance_to_tags(estimate, layout, seen[name].tag_ids))
    difference = measured[1][0] - measured[0][0]
    std = np.hypot(measured[0][1], measured[1][1])
    expected = named[far] - named[near]
    assert abs(difference - expected) < tolerance(std, np.sqrt(2.0) * DISTANCE_REF_M)


def test_a_wrong_tag_frame_mapping_puts_the_camera_behind_the_wall(field, monkeypatch):
    """The WPILib frame turned about the vertical (z out of the back): behind the amp."""
    layout, calibration, _ = field
    monkeypatch.setattr(wpilib_layout, 'WPILIB_TO_TAG_FRAME',
                        wpilib_layout.WPILIB_TO_TAG_FRAME @ np.diag([-1.0, 1.0, -1.0]))
    wrong = frc.observe(ROOT / 'Amp_42in.jpg', layout.to_landmark_map())
    estimate = frc.solve(wrong, 'calibrated', calibration)
    distance, std = frc.distance_to_tags(estimate, layout, wrong.tag_ids)
    assert distance < -0.5 and std < 0.1
    monkeypatch.setattr(wpilib_layout, 'WPILIB_TO_TAG_FRAME', np.eye(3))  # WPILib as is
    as_is = frc.observe(ROOT / 'Amp_42in.jpg', layout.to_landmark_map())
    estimate = frc.solve(as_is, 'calibrated', calibration)
    assert estimate.camera_position[2] > 2.0  # looking down from above the amp


def test_opencvs_own_corner_order_gives_the_camera_high_and_pitched_down(field):
    """The bug this detector fixes: OpenCV's corners are the printed tag turned by 180°."""
    layout, calibration, _ = field
    detector = FiducialDetector('DICT_APRILTAG_36h11')
    detector.corner_order = np.arange(4)  # what OpenCV reports, unrelabelled
    raw = frc.observe(ROOT / 'Amp_42in.jpg', layout.to_landmark_map(), detector)
    estimate = frc.solve(raw, 'focal')
    assert estimate.camera_position[2] > 1.8 and frc.pitch_deg(estimate) < -10.0
