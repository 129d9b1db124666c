"""Frame mode's covariance: derived tag centres left out, pooled variance, persistent misfit."""

from dataclasses import replace

import numpy as np
import pytest
from uncal_localizer.core.frame_covariance import FrameCovariance, FrameCovarianceConfig
from uncal_localizer.core.pose import solve_pose
from uncal_localizer.core.synthetic import look_at, random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.tag_centres import derived_centres, diagonal_centres, map_tags
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.pipeline import EXACT_FIT_REASON, LocalizerPipeline, PipelineConfig

SIZE = (640, 480)
TAGS = (3, 7, 12, 20)


def _tag_map() -> LandmarkMap:
    """Four 0.3 m tags on two walls, facing +x and +y (two planes: free internals solve)."""
    poses = []
    for k, tag in enumerate(TAGS):
        if k < 2:   # on the wall x = 0, facing +x: tag x -> map -y, tag y -> map z
            poses += [0.0, 0.6 * k, 1.0 + 0.3 * k, 0.5, -0.5, -0.5, 0.5]
        else:       # on the wall y = 0, facing +y: tag x -> map x, tag y -> map z
            poses += [0.6 * (k - 1), 0.0, 1.2, 0.7071068, 0.0, 0.0, 0.7071068]
    return LandmarkMap.from_parameters([], [], tag_ids=list(TAGS), tag_sizes=[0.3] * 4,
                                       tag_poses=poses)


def _project(points: np.ndarray, position: np.ndarray, target: np.ndarray) -> np.ndarray:
    rotation = look_at(position, target)
    cam = (points - position) @ rotation.T
    return np.column_stack((700.0 * cam[:, 0] / cam[:, 2] + 320.0,
                            700.0 * cam[:, 1] / cam[:, 2] + 240.0))


def _tag_frame(the_map: LandmarkMap, rng, sigma: float, derived: bool) -> tuple:
    """Return (ids, pixels): noisy corners; centres derived from them or measured apart."""
    pixels = _project(the_map.positions, np.array([3.0, 3.0, 1.6]), np.array([0.3, 0.3, 1.2]))
    pixels = pixels + sigma * rng.standard_normal(pixels.shape)
    if derived:
        for row in map_tags(the_map):
            index, _ = the_map.lookup(row)
            pixels[index[0]] = diagonal_centres(pixels[index[1:]][None])[0]
    return the_map.ids.copy(), pixels


def test_map_tags_are_the_centres_on_both_diagonals():
    the_map = _tag_map()
    assert sorted(map_tags(the_map)[:, 0] // 10) == list(TAGS)
    # Five ids 40..44 that are no tag: the "centre" is off the corners' diagonals.
    square = np.array([[0, 0, 0], [0, 1, 1], [0, 2, 1], [0, 2, 0], [0, 1, 0]], float)
    off = LandmarkMap(np.arange(40, 45), square + [5.0, 0.0, 0.0])
    assert map_tags(off).shape == (0, 5)


def test_derived_centres_are_left_out_measured_ones_kept():
    the_map, rng = _tag_map(), np.random.default_rng(5)
    ids, pixels = _tag_frame(the_map, rng, 0.3, derived=True)
    keep = derived_centres(ids, pixels, map_tags(the_map))
    assert keep is not None and sorted(ids[~keep]) == [10 * t for t in TAGS]
    ids, pixels = _tag_frame(the_map, rng, 0.3, derived=False)
    assert derived_centres(ids, pixels, map_tags(the_map)) is None
    ids, pixels = _tag_frame(the_map, rng, 0.3, derived=True)
    missing = ids != 71                       # tag 7 lost a corner: its centre stays
    keep = derived_centres(ids[missing], pixels[missing], map_tags(the_map))
    assert sorted(ids[missing][~keep]) == [30, 120, 200]


def test_frame_mode_counts_derived_centres_as_nothing():
    """
    Centres computed from the corners are not detections the solve counts.

    One tag and a point off its wall is too few without its centre; three tags give 12
    corners; all four 16 (20 with the centres, as before).
    """
    the_map = _tag_map()
    ids, pixels = _tag_frame(the_map, np.random.default_rng(2), 0.3, derived=True)
    pipeline = LocalizerPipeline(the_map, PipelineConfig(mode='frame', image_size=SIZE))
    one = (ids // 10 == 3) | (ids == 121)
    result = pipeline.process(DetectionFrame(1, 'camera', ids[one], pixels[one]))
    assert not result.accepted and 30 not in result.landmark_ids
    three = ids // 10 != 20
    result = pipeline.process(DetectionFrame(2, 'camera', ids[three], pixels[three]))
    assert result.accepted and not np.any(result.landmark_ids % 10 == 0)
    assert len(result.landmark_ids) == 12 and result.estimate.covariance[0, 0] > 1e-8
    result = pipeline.process(DetectionFrame(3, 'camera', ids, pixels))
    assert result.accepted and len(result.landmark_ids) == 16


def test_an_exact_fit_is_not_published():
    scene = random_scene(np.random.default_rng(3), 12)
    estimate = solve_pose(scene.points_world, scene.pixels, image_size=SIZE)
    _, factor = FrameCovariance().report(estimate, scene.points_world, scene.pixels)
    assert factor.total == np.inf
    ids = np.arange(12)
    pipeline = LocalizerPipeline(LandmarkMap(ids, scene.points_world),
                                 PipelineConfig(mode='frame', image_size=SIZE))
    result = pipeline.process(DetectionFrame(1, 'camera', ids, scene.pixels))
    assert not result.accepted and result.rejected_reason == EXACT_FIT_REASON
    assert result.covariance_inflation == np.inf


def test_the_result_says_how_much_the_covariance_grew():
    scene = random_scene(np.random.default_rng(8), 20)
    ids = np.arange(20)
    plain = LocalizerPipeline(LandmarkMap(ids, scene.points_world),
                              PipelineConfig(mode='frame', image_size=SIZE))
    misfit = 1.2 * np.random.default_rng(4).standard_normal(scene.pixels.shape)
    rng = np.random.default_rng(9)
    for stamp in range(1, 41):
        result = plain.process(DetectionFrame(stamp * 10**8, 'camera', ids,
                                              scene.noisy_pixels(rng, 0.5) + misfit))
    assert result.accepted and result.covariance_inflation > 3.0
    solved = solve_pose(scene.points_world, scene.noisy_pixels(rng, 0.5) + misfit,
                        image_size=SIZE)
    ratio = result.estimate.covariance[0, 0] / solved.covariance[0, 0]
    assert 0.3 * result.covariance_inflation < ratio < 3.0 * result.covariance_inflation


def _estimates(scene, rng, frames, misfit=None):
    for _ in range(frames):
        pixels = scene.noisy_pixels(rng, 0.5)
        if misfit is not None:
            pixels = pixels + misfit
        yield solve_pose(scene.points_world, pixels, image_size=SIZE), pixels


def test_white_residuals_leave_the_covariance_nearly_alone():
    scene = random_scene(np.random.default_rng(8), 20)
    covariance = FrameCovariance()
    factors = [covariance.report(e, scene.points_world, p)[1]
               for e, p in _estimates(scene, np.random.default_rng(9), 40)]
    assert np.median([f.correlation for f in factors]) < 1.3
    assert np.median([f.variance for f in factors]) < 1.5


def test_a_misfit_that_repeats_inflates_and_reset_forgets_it():
    scene = random_scene(np.random.default_rng(8), 20)
    misfit = 2.0 * np.random.default_rng(4).standard_normal(scene.pixels.shape)
    covariance = FrameCovariance()
    for estimate, pixels in _estimates(scene, np.random.default_rng(9), 40, misfit):
        reported, factor = covariance.report(estimate, scene.points_world, pixels)
    assert factor.correlation > 3.0
    assert np.allclose(reported.covariance, estimate.covariance * factor.total)
    covariance.reset()
    _, factor = covariance.report(estimate, scene.points_world, pixels)
    assert factor.total == 1.0


def test_a_frame_worse_than_the_earlier_ones_keeps_its_own_variance():
    scene = random_scene(np.random.default_rng(8), 20)
    covariance = FrameCovariance(FrameCovarianceConfig(
        consistency=replace(FrameCovarianceConfig().consistency, enabled=False)))
    for estimate, pixels in _estimates(scene, np.random.default_rng(9), 10):
        covariance.report(estimate, scene.points_world, pixels)
    noisy = scene.noisy_pixels(np.random.default_rng(3), 3.0)
    _, factor = covariance.report(solve_pose(scene.points_world, noisy, image_size=SIZE),
                                  scene.points_world, noisy)
    assert factor.total == 1.0
    quiet = scene.noisy_pixels(np.random.default_rng(3), 0.05)
    _, factor = covariance.report(solve_pose(scene.points_world, quiet, image_size=SIZE),
                                  scene.points_world, quiet)
    assert factor.variance > 3.0


@pytest.mark.parametrize('prior_dof, forgetting', [(-1.0, 0.98), (30.0, 0.0), (30.0, 1.5)])
def test_bad_settings_are_refused(prior_dof, forgetting):
    with pytest.raises(ValueError):
        FrameCovarianceConfig(prior_dof=prior_dof, forgetting=forgetting)
