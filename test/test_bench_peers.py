"""The tracking sequences of bench.peers: what they claim to be, and no side effects."""

import numpy as np
import pytest

from uncal_localizer.core.synthetic import random_scene, SceneConfig, visible

# bench/ lives in the source tree only (not installed): skip where it cannot be imported.
peers = pytest.importorskip('bench.peers')


def test_sequence_ends_at_the_scene_moves_as_documented_and_keeps_landmarks_in_view():
    config = SceneConfig()
    scene = random_scene(np.random.default_rng(3), 20, config)
    truth = scene.truth
    cameras, all_visible = peers.sequence_cameras(np.random.default_rng(4), truth,
                                                  scene.points_world, config)
    assert len(cameras) == peers.SEQ_FRAMES
    assert cameras[-1] is truth
    assert all_visible
    assert all(visible(c, scene.points_world, config).all() for c in cameras)
    duration = (peers.SEQ_FRAMES - 1) / peers.SEQ_RATE_HZ
    travelled = np.linalg.norm(cameras[0].camera_position - truth.camera_position)
    assert travelled == pytest.approx(peers.SEQ_SPEED_M_S * duration, rel=1e-9)
    zoom = 1.0 - peers.SEQ_ZOOM_PER_S * duration
    assert cameras[0].intrinsics.fx == pytest.approx(zoom * truth.intrinsics.fx, rel=1e-12)
    assert cameras[0].intrinsics.u0 == truth.intrinsics.u0
    # The camera keeps looking at a fixed point of the last optical axis.
    depth = np.median(scene.points_world @ truth.rotation[2] + truth.translation[2])
    target = truth.camera_position + depth * truth.rotation[2]
    principal = np.array([truth.intrinsics.u0, truth.intrinsics.v0])
    for camera in cameras:
        np.testing.assert_allclose(camera.project(target[None])[0], principal, atol=1e-6)
    steps = [np.linalg.norm(b.camera_position - a.camera_position)
             for a, b in zip(cameras, cameras[1:])]
    np.testing.assert_allclose(steps, peers.SEQ_SPEED_M_S / peers.SEQ_RATE_HZ, rtol=1e-9)


def test_sequences_leave_the_single_view_peers_unchanged_and_track_an_easy_box():
    alone = peers.run_cell('box', 12, 1.0, 2, 7, ['uncal'])
    both = peers.run_cell('box', 12, 1.0, 2, 7, ['uncal'], sequences=2)
    assert set(alone['peers']) == {'uncal'}
    assert both['peers']['uncal'] == alone['peers']['uncal']
    tracking = both['peers']['uncal_tracking']
    assert tracking['scenes'] == 2 and both['peers']['uncal_pipeline']['scenes'] == 2
    assert tracking['failure_rate'] == 0.0, both['first_refusal']
    assert tracking['paired_scenes'] == 2
    assert both['sequences']['all_visible_share'] == 1.0
