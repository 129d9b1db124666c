"""The fisheye lens a track estimated, kept for the cold starts after it (lens_memory)."""

from dataclasses import replace

import numpy as np

from uncal_localizer.core.association.lens_memory import (FORGET_AFTER_NS, lens_spread_px,
                                                          LensMemory)
from uncal_localizer.core.cameras.fisheye import FisheyeIntrinsics
from uncal_localizer.core.cameras.radial import DistortionEstimate, RadialIntrinsics
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.pose import PoseEstimate

LENS = FisheyeIntrinsics(288.7, 288.9, 417.8, 399.4, -0.001, 0.02)


def _raw(angles: np.ndarray, azimuths: np.ndarray) -> tuple:
    """Return (raw fisheye pixels, their pinhole pixels of the same K) of rays off axis."""
    theta_d = angles * (1.0 + angles ** 2 * (LENS.k1 + LENS.k2 * angles ** 2))
    r = np.tan(angles)
    direction = np.column_stack((np.cos(azimuths), np.sin(azimuths)))
    raw = np.column_stack((LENS.fx * theta_d * direction[:, 0] + LENS.u0,
                           LENS.fy * theta_d * direction[:, 1] + LENS.v0))
    pinhole = np.column_stack((LENS.fx * r * direction[:, 0] + LENS.u0,
                               LENS.fy * r * direction[:, 1] + LENS.v0))
    return raw, pinhole


def test_undistorts_through_the_remembered_fisheye_only():
    memory = LensMemory()
    angles = np.radians([0.0, 10.0, 40.0, 73.0])
    raw, pinhole = _raw(angles, np.radians([0.0, 30.0, 200.0, 300.0]))
    seen, usable = memory.undistort(raw)
    assert usable.all() and np.array_equal(seen, raw)  # no lens: the pixels as given
    memory.remember(Intrinsics(300.0, 300.0, 420.0, 400.0))
    memory.remember(RadialIntrinsics(300.0, 300.0, 420.0, 400.0, -0.2, 0.0))
    assert memory.intrinsics is None  # a pinhole's or plumb_bob's internals are no fisheye
    memory.remember(LENS)
    seen, usable = memory.undistort(raw)
    assert usable.all()
    np.testing.assert_allclose(seen, pinhole, atol=1e-6)
    # Beyond 90 degrees off axis the pinhole image has no point: not usable.
    far, _ = _raw(np.array([1.2 * np.pi / 2.0]), np.array([0.5]))
    _, usable = memory.undistort(far)
    assert not usable.any()


def test_forgotten_after_searches_that_find_nothing_for_a_while():
    memory = LensMemory()
    memory.remember(LENS)
    memory.searched(0, found=False)
    memory.searched(FORGET_AFTER_NS // 2, found=True)  # a success restarts the clock
    memory.searched(FORGET_AFTER_NS, found=False)
    memory.searched(FORGET_AFTER_NS + FORGET_AFTER_NS - 1, found=False)
    assert memory.intrinsics == LENS
    memory.searched(2 * FORGET_AFTER_NS, found=False)
    assert memory.intrinsics is None
    memory.remember(LENS)
    memory.forget()
    assert memory.intrinsics is None and memory.failing_since_ns is None


def test_the_sharpest_lens_is_kept():
    memory = LensMemory()
    memory.remember(LENS, 4.0)
    wild = replace(LENS, u0=451.5, k1=-0.172, k2=0.827)
    memory.remember(wild, 489.0)  # a frame of two tags: the real stairs, every 4th frame
    assert memory.intrinsics == LENS
    sharper = replace(LENS, k2=0.021)
    memory.remember(sharper, 3.0)
    assert memory.intrinsics == sharper and memory.spread_px == 3.0


def test_the_lens_spread_is_the_pixel_spread_one_radian_off_axis():
    covariance = np.diag([4.0, 9.0, 16.0, 25.0])  # fx, fy, u0, v0
    distortion = DistortionEstimate('fisheye2', np.array([LENS.k1, LENS.k2]),
                                    np.array([[1e-4, -5e-5], [-5e-5, 1e-4]]))
    estimate = PoseEstimate(np.eye(3), np.zeros(3), LENS, np.eye(6), covariance,
                            np.ones(8, bool), 0.5, 3, False, (), 'free', 'reprojection',
                            True, intrinsics_names=('fx', 'fy', 'u0', 'v0'),
                            distortion=distortion)
    expected = np.sqrt(LENS.fx ** 2 * 1e-4 + 16.0 + 25.0)  # var(k1 + k2) = 1e-4
    assert abs(lens_spread_px(estimate) - expected) < 1e-9
    assert lens_spread_px(replace(estimate, distortion=None)) == float('inf')
