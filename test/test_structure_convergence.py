"""The structure solvers call a fit converged only when a test was met at a finite cost."""

import math

import numpy as np
import pytest
from test_structure import _scene as free_scene
from uncal_localizer.core import lm_rules as rules
from uncal_localizer.core import structure
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import DegenerateConfigurationError
from uncal_localizer.core.rotations import exp_so3
from uncal_localizer.core.structure import (interpolate_pose, NotConvergedError, Observations,
                                            triangulate, View)
from uncal_localizer.core.synthetic import look_at
from uncal_localizer.mapping import solve_job, TriangulationJob

K = Intrinsics(800.0, 780.0, 320.0, 240.0)


def _view(points, centre, target, roll, k=K, noise=0.0, rng=None):
    rotation = look_at(centre, target, roll=roll)
    translation = -rotation @ centre
    cam = points @ rotation.T + translation
    pixels = np.column_stack((k.fx * cam[:, 0] / cam[:, 2] + k.u0,
                              k.fy * cam[:, 1] / cam[:, 2] + k.v0))
    if noise:
        pixels = pixels + noise * rng.standard_normal(pixels.shape)
    return View(rotation, translation, np.arange(len(points)), pixels)


def _scene(seed: int, n_views: int, n_points: int, noise: float = 0.0):
    """Points in a 2 m cube, shared internals, cameras 4-6 m away in all directions."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (n_points, 3))
    views = []
    for _ in range(n_views):
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        views.append(_view(points, direction * rng.uniform(4.0, 6.0),
                           rng.uniform(-0.3, 0.3, 3), rng.uniform(-3.0, 3.0), noise=noise,
                           rng=rng))
    return points, views


def test_step_rules():
    # NaN and infinity are never taken, nor a larger cost; an equal one is.
    assert not rules.accept(math.nan, 1.0) and not rules.accept(math.inf, 1.0)
    assert not rules.accept(1.0 + 1e-15, 1.0) and rules.accept(1.0, 1.0)
    assert rules.raise_damping(1e-3) > 1e-3 > rules.lower_damping(1e-3)
    # A small decrease of a heavily damped step proves nothing; undamped it converges.
    assert rules.after_accept(10.0, 10.0 - 1e-13, 1e3, 1e-12) is None
    assert rules.after_accept(10.0, 10.0 - 1e-13, 1e-4, 1e-12) == rules.CONVERGED
    assert rules.after_accept(10.0, math.inf, 1e-4, 1e-12) == rules.NON_FINITE
    # No step taken: converged only when the undamped model promised nothing.
    assert rules.after_rejections(10.0, 1e-12) == rules.CONVERGED
    assert rules.after_rejections(10.0, 0.5) == rules.STALLED
    assert rules.after_rejections(10.0, math.nan) == rules.STALLED
    assert rules.after_rejections(math.inf, 0.0) == rules.NON_FINITE
    assert rules.final_status(rules.CONVERGED, math.nan) == rules.NON_FINITE
    assert rules.final_status(rules.BEHIND_CAMERA, math.inf) == rules.BEHIND_CAMERA
    # Residuals consistent to 1e-10 px: a decrease below their rounding is negligible.
    power = rules.rounding_power(np.full((40, 2), 500.0), np.ones(40))
    assert rules.negligible(1e-21, 1e-20, power) and not rules.negligible(1e-21, 1e-20)


def _joint_problem(seed: int = 5):
    """Return (data, layout, points, internals, rotation, translation, mask) as interpolate."""
    points, views = _scene(seed, 5, 6)
    data = structure._flatten(views)
    unknown = len(views) - 1
    layout = structure._Layout('shared', len(views), unknown)
    start = np.array([points[i] for i in data.point_ids])
    internals = np.tile(K.as_array(), (len(views), 1))
    return (data, layout, start, internals, data.rotation.copy(), data.translation.copy(),
            np.ones(len(data.view), dtype=bool))


def test_variable_projection_started_behind_the_camera_is_not_converged():
    """Was: scipy's success on the flat 1e6 plateau labelled the inf-cost result converged."""
    data, layout, start, internals, rotation, translation, mask = _joint_problem()
    flip = np.diag([-1.0, 1.0, -1.0])   # half a turn about the camera's y axis
    rotation[layout.unknown] = flip @ rotation[layout.unknown]
    translation[layout.unknown] = flip @ translation[layout.unknown]
    fit = structure._variable_projection(data, 'shared', layout, start, internals, rotation,
                                         translation, mask, 100)
    assert fit.status != rules.CONVERGED
    assert fit.status == rules.BEHIND_CAMERA


def test_variable_projection_converges_from_the_truth_and_near_it():
    data, layout, start, internals, rotation, translation, mask = _joint_problem()
    truth_rotation = rotation[layout.unknown].copy()
    truth_centre = -truth_rotation.T @ translation[layout.unknown]
    for offset in (0.0, 1e-12, 1e-6, 1e-3):
        rot, tra = rotation.copy(), translation.copy()
        rot[layout.unknown] = exp_so3(np.full(3, offset)) @ truth_rotation
        tra[layout.unknown] = translation[layout.unknown] * (1.0 + offset)
        fit = structure._variable_projection(data, 'shared', layout, start, internals, rot,
                                             tra, mask, 100)
        assert fit.status == rules.CONVERGED and math.isfinite(fit.cost)
        centre = -fit.rotation[layout.unknown].T @ fit.translation[layout.unknown]
        assert np.linalg.norm(centre - truth_centre) < 1e-8, offset


def _perturbed(how, rng):
    def perturb(rotation, translation):
        if how == 'ulp':
            return np.nextafter(rotation, 2.0), np.nextafter(translation, np.inf)
        return (exp_so3(how * rng.standard_normal(3)) @ rotation,
                translation * (1.0 + how * rng.standard_normal(3)))
    return perturb


@pytest.mark.parametrize('how', ['ulp', 1e-12, 1e-6, 1e-3])
@pytest.mark.parametrize('model,eliminate', [('shared', False), ('shared', True),
                                             ('free', False), ('free', True)])
def test_interpolation_from_a_perturbed_start_gives_the_same_answer(
        monkeypatch, how, model, eliminate):
    """
    0.5 px noise: the pose from a start moved by 1 ulp ... 1e-3 matches the plain one.

    Was, with variable projection and free internals: 3e-6 m apart after a 1-ulp move (the
    inner solves started wherever the last evaluation left them); now within 1e-7 m.
    """
    if model == 'shared':
        _, views = _scene(11, 6, 7, noise=0.5)
    else:
        _, views, _ = free_scene(np.random.default_rng(1), 6, 8, noise=0.5)
    known, last = views[:-1], views[-1]
    unknown = Observations(last.ids, last.pixels)
    plain = interpolate_pose(known, unknown, model=model, eliminate_structure=eliminate,
                             robust=False)
    starts = structure._pose_starts
    perturb = _perturbed(how, np.random.default_rng(0))

    def moved(*args, **kwargs):
        return [(*perturb(r, t), k) for r, t, k in starts(*args, **kwargs)]

    monkeypatch.setattr(structure, '_pose_starts', moved)
    again = interpolate_pose(known, unknown, model=model, eliminate_structure=eliminate,
                             robust=False)
    assert again.structure.status == plain.structure.status == rules.CONVERGED
    assert np.linalg.norm(again.camera_position - plain.camera_position) < 5e-7
    assert abs(again.rms_px - plain.rms_px) < 1e-9


def _one_centre_views(seed: int = 0, n_views: int = 5):
    """Return views that differ by rotation only: one camera centre."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (12, 3))
    centre = np.array([0.0, 0.0, -5.0])
    return [_view(points, centre, rng.uniform(-0.3, 0.3, 3), rng.uniform(-3.0, 3.0),
                  noise=0.5, rng=rng) for _ in range(n_views)]


@pytest.mark.parametrize('model', ['free', 'shared', 'calibrated'])
def test_views_from_one_centre_refused_with_reason(model):
    """Was: numpy's bare 'Singular matrix' from the covariances."""
    views = _one_centre_views()
    with pytest.raises(DegenerateConfigurationError, match='single camera centre'):
        triangulate(views, model=model, intrinsics=K if model == 'calibrated' else None)


def test_point_seen_from_one_centre_only_is_undetermined():
    points, views = _scene(3, 4, 10)
    # Two more views from view 0's centre, turned; the last point is seen only from there.
    centre = -views[0].rotation.T @ views[0].translation
    extra = [_view(points, centre, np.array([dx, 0.1, 0.0]), roll)
             for dx, roll in ((0.2, 0.3), (-0.2, -0.4))]
    last = len(points) - 1
    trimmed = [View(v.rotation, v.translation, v.ids[:-1], v.pixels[:-1]) for v in views[1:]]
    result = triangulate([views[0]] + trimmed + extra, model='calibrated', intrinsics=K)
    assert last not in result.positions
    assert 'single camera centre' in result.undetermined[last]
    assert max(np.linalg.norm(result.positions[i] - points[i])
               for i in result.positions) < 1e-8
    assert result.status == rules.CONVERGED


def test_unconverged_fit_is_refused_not_returned():
    _, views = _scene(4, 4, 10, noise=1.0)
    with pytest.raises(NotConvergedError, match="status 'max_iterations' after 1 iter"):
        triangulate(views, model='shared', robust=False, max_iterations=1)


def test_structure_node_job_reports_the_refusal():
    """The structure node's solve (mapping.solve_job) gets no result and the reason."""
    views = _one_centre_views()
    job = TriangulationJob(views=tuple(views), keyframe_indices=tuple(range(len(views))),
                           landmark_ids=tuple(range(12)), seen_counts=dict.fromkeys(range(12), 5),
                           model='free', intrinsics=None, min_views=3,
                           inlier_threshold_px=3.0)
    result, error, _ = solve_job(job)
    assert result is None
    assert error.startswith('DegenerateConfigurationError') and 'single camera centre' in error
