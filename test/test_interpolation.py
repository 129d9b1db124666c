"""Sec. 2.4: predicting K, J at a known station from views of known pose; detection gating."""

import numpy as np
import pytest

from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import DegenerateConfigurationError, ShapeMismatchError
from uncal_localizer.core.interpolation import (_residual_and_jacobian, gate_detections,
                                                predict_invariants, View)
from uncal_localizer.core.invariants import measured_invariants
from uncal_localizer.core.synthetic import look_at

STATIONS = [((4, 1, 1), (800, 790, 320, 240)), ((1, 4, 0.5), (600, 610, 300, 250)),
            ((-3, 3, 1.5), (900, 880, 330, 230)), ((3, -3, 2), (700, 700, 310, 260)),
            ((-4, -1, 1), (750, 760, 320, 240))]


def cameras(rng):
    out = []
    for position, k in STATIONS:
        position = np.asarray(position, dtype=float)
        rotation = look_at(position, rng.uniform(-0.2, 0.2, 3))
        out.append(Candidate(rotation, -rotation @ position, Intrinsics(*k)))
    return out


def test_known_structure_prediction_is_eq6() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (7, 3))
    station = cameras(rng)[0]
    pred = predict_invariants(station.rotation, station.translation, points_world=pts)
    k, j = measured_invariants(station.project(pts), pred.triplets)
    assert np.allclose(pred.k, k, atol=1e-12) and np.allclose(pred.j, j, atol=1e-12)


@pytest.mark.parametrize('n_views', [3, 4])
def test_unknown_structure_noise_free(n_views: int) -> None:
    """Internals differ in every view; three views of known pose suffice (Sec. 2.2)."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 1, (8, 3))
    cams = cameras(rng)
    station = cams[-1]
    views = [View(c.rotation, c.translation, c.project(pts)) for c in cams[:n_views]]
    pred = predict_invariants(station.rotation, station.translation, views=views)
    k, j = measured_invariants(station.project(pts), pred.triplets)
    assert np.abs(pred.k - k).max() < 1e-9 and np.abs(pred.j - j).max() < 1e-9
    assert np.abs(pred.points_world - pts).max() < 1e-8


def test_unknown_structure_noisy() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (10, 3))
    cams = cameras(rng)
    station = cams[-1]
    views = [View(c.rotation, c.translation, c.project(pts) + 0.5 * rng.standard_normal((10, 2)))
             for c in cams[:4]]
    pred = predict_invariants(station.rotation, station.translation, views=views)
    k, j = measured_invariants(station.project(pts), pred.triplets)
    assert np.abs(pred.k - k).max() < 0.02 and np.abs(pred.j - j).max() < 0.02
    assert 0.3 < pred.reconstruction.rms_px < 0.7


def test_two_views_are_not_enough_contradicting_sec24_case_i() -> None:
    """
    Sec. 2.4 lists N = 3 stations (2 observed views) with n >= 8: wrong.

    The pixel Jacobian of 2 views is rank-deficient for any n (the appendix is right);
    3 views are full rank.
    """
    rng = np.random.default_rng(4)
    cams = cameras(rng)
    for n_views, deficient in ((2, True), (3, False)):
        pts = rng.uniform(-1, 1, (20, 3))
        cs = cams[:n_views]
        rot = np.array([c.rotation for c in cs])
        tra = np.array([c.translation for c in cs])
        pix = np.array([c.project(pts) for c in cs])
        x = np.concatenate((pts.ravel(), np.array([c.intrinsics.as_array() for c in cs]).ravel()))
        _, jac = _residual_and_jacobian(x, rot, tra, pix)
        sv = np.linalg.svd(jac / np.linalg.norm(jac, axis=0), compute_uv=False)
        assert (sv[-1] < 1e-12 * sv[0]) == deficient
    views = [View(c.rotation, c.translation, c.project(pts)) for c in cams[:2]]
    with pytest.raises(DegenerateConfigurationError, match='at least 3 views'):
        predict_invariants(cams[4].rotation, cams[4].translation, views=views)


def test_gate_flags_disagreeing_detections_with_changed_internals() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1, 1, (15, 3))
    cams = cameras(rng)
    previous = cams[0]
    pred = predict_invariants(previous.rotation, previous.translation, points_world=pts)
    zoomed = Candidate(previous.rotation, previous.translation, Intrinsics(950, 940, 300, 260))
    observed = zoomed.project(pts) + 0.5 * rng.standard_normal((15, 2))
    observed[[2, 7]] += [[25.0, -10.0], [-15.0, 30.0]]
    mask = gate_detections(pred.normalised, observed, 4.0)
    expected = np.ones(15, dtype=bool)
    expected[[2, 7]] = False
    assert np.array_equal(mask, expected)
    assert np.array_equal(gate_detections(pred.normalised, observed, 4.0,
                                          intrinsics=zoomed.intrinsics), expected)


def test_gate_refusals_and_small_inputs() -> None:
    with pytest.raises(ShapeMismatchError):
        gate_detections(np.zeros((3, 2)), np.zeros((4, 2)), 2.0)
    with pytest.raises(ShapeMismatchError):
        gate_detections(np.zeros((3, 2)), np.zeros((3, 2)), 0.0)
    assert gate_detections(np.zeros((2, 2)), np.ones((2, 2)), 1.0).all()
