"""Rotations: exp/log round trips (including near 0 and pi) and quaternions in ROS order."""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from uncal_localizer.core.rotations import (angle_between, exp_so3, hat, is_rotation, log_so3,
                                            project_to_so3, quaternion_to_rotation,
                                            random_rotation, rotation_to_quaternion, vee)


def test_exp_matches_matrix_exponential():
    rng = np.random.default_rng(0)
    for _ in range(50):
        w = rng.standard_normal(3) * rng.uniform(1e-9, 3.0)
        assert np.allclose(exp_so3(w), expm(hat(w)), atol=1e-13)


@pytest.mark.parametrize('angle', [0.0, 1e-12, 1e-7, 1e-4, 0.5, 2.0, np.pi - 1e-6,
                                   np.pi - 1e-10, np.pi])
def test_log_inverts_exp_near_zero_and_pi(angle):
    rng = np.random.default_rng(1)
    for _ in range(20):
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        w = angle * axis
        back = log_so3(exp_so3(w))
        assert np.allclose(exp_so3(back), exp_so3(w), atol=1e-12)
        if angle < np.pi - 1e-6:
            assert np.allclose(back, w, atol=1e-9)
        assert np.linalg.norm(back) <= np.pi + 1e-12


def test_quaternion_order_and_sign_match_scipy():
    rng = np.random.default_rng(2)
    for _ in range(100):
        r = random_rotation(rng)
        q = rotation_to_quaternion(r)
        ref = Rotation.from_matrix(r).as_quat()  # scipy is (x, y, z, w) too
        ref = -ref if ref[3] < 0 else ref
        assert np.allclose(q, ref, atol=1e-12)
        assert q[3] >= 0.0
        assert np.allclose(quaternion_to_rotation(q), r, atol=1e-12)


def test_quaternion_of_half_turns():
    for axis in np.eye(3):
        r = exp_so3(np.pi * axis)
        q = rotation_to_quaternion(r)
        assert np.allclose(np.abs(q[:3]), axis, atol=1e-12) and abs(q[3]) < 1e-12


def test_helpers():
    rng = np.random.default_rng(3)
    r = random_rotation(rng)
    assert is_rotation(r)
    assert not is_rotation(-r)
    noisy = r + 1e-3 * rng.standard_normal((3, 3))
    assert is_rotation(project_to_so3(noisy)) and angle_between(project_to_so3(noisy), r) < 5e-3
    w = np.array([0.1, -0.2, 0.3])
    assert np.allclose(vee(hat(w)), w)
    assert angle_between(r, exp_so3(w) @ r) == pytest.approx(np.linalg.norm(w))
    with pytest.raises(ValueError):
        quaternion_to_rotation(np.zeros(4))
