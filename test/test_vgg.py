"""
Real data: Oxford VGG Model House and Corridor (not shipped; see PROVENANCE.md there).

Reads ../shared/data/vgg beside the repository, or $UNCAL_VGG_DIR; skips when absent.
(a) triangulation from the reference poses with free internals, against the reference
3D points; (b) localisation of every view from the reference points with free internals,
against the reference poses. Errors are relative to the scene size (bounding-box
diagonal: house ~9 units, corridor ~88). Thresholds are the measured values with margin;
the remaining error is mostly the skew of the given P (up to 26 px), which the zero-skew
model of Eq. 2 cannot represent.
"""

import numpy as np
import pytest

from uncal_localizer.core.pose import solve_pose
from uncal_localizer.core.rotations import angle_between
from uncal_localizer.core.structure import triangulate, View
from uncal_localizer.datasets.vgg import default_root, ENV_VAR, load_vgg

ROOT = default_root()
SCENES = {'house': 'house', 'corridor': 'bt'}

# Measured: house median 0.047, p90 0.058; corridor 0.035, 0.110 (triangulation);
# house centre 0.011, 2.1 deg; corridor 0.0016, 1.9 deg (localisation); limits add margin.
TRIANGULATION_LIMITS = {'house': (0.07, 0.09), 'corridor': (0.05, 0.15)}
LOCALISATION_LIMITS = {'house': (0.02, 3.0), 'corridor': (0.004, 3.0)}

pytestmark = pytest.mark.skipif(
    ROOT is None or not (ROOT / 'house').is_dir(),
    reason=f'VGG data not found at {ROOT} (set {ENV_VAR} to the folder holding house/ and '
           'corridor/); the project never ships it')


def _scene(folder: str):
    scene = load_vgg(ROOT / folder, SCENES[folder])
    return scene, float(np.linalg.norm(np.ptp(scene.points, axis=0)))


@pytest.mark.parametrize('folder', sorted(SCENES))
def test_triangulation_from_reference_poses(folder):
    scene, size = _scene(folder)
    views = [View(v.rotation, v.translation, v.ids, v.pixels) for v in scene.views]
    result = triangulate(views, model='free')
    errors = np.array([np.linalg.norm(result.positions[i] - scene.points[i])
                       for i in result.positions]) / size
    median, p90 = np.median(errors), np.percentile(errors, 90)
    print(f'{folder}: {len(result.positions)}/{len(scene.points)} points, median '
          f'{median:.4f}, p90 {p90:.4f} of {size:.1f}, rms {result.rms_px:.2f} px')
    assert len(result.positions) >= 0.85 * len(scene.points)
    limit_median, limit_p90 = TRIANGULATION_LIMITS[folder]
    assert median < limit_median and p90 < limit_p90
    assert result.rms_px < 1.0
    rejected = sum(int(np.count_nonzero(~m)) for m in result.inliers)
    assert 0 < rejected < 0.1 * sum(len(v.ids) for v in views)


@pytest.mark.parametrize('folder', sorted(SCENES))
def test_localisation_from_reference_points(folder):
    scene, size = _scene(folder)
    centre_errors, angle_errors = [], []
    for view in scene.views:
        estimate = solve_pose(scene.points[view.ids], view.pixels, model='free',
                              rng=np.random.default_rng(0))
        truth = -view.rotation.T @ view.translation
        centre_errors.append(np.linalg.norm(estimate.camera_position - truth) / size)
        angle_errors.append(np.degrees(angle_between(estimate.rotation, view.rotation)))
    print(f'{folder}: centre error max {max(centre_errors):.4f} of {size:.1f}, rotation '
          f'max {max(angle_errors):.2f} deg')
    limit_centre, limit_angle = LOCALISATION_LIMITS[folder]
    assert max(centre_errors) < limit_centre
    assert max(angle_errors) < limit_angle
