"""The rough pose of a planar group from its homography (core/association/plane_pose.py)."""

import numpy as np

from uncal_localizer.core.association import build_index, cold_start, generation, lookup
from uncal_localizer.core.association.plane_pose import ippe_poses
from uncal_localizer.core.association.scenes import anonymous_frame, room_map
from uncal_localizer.core.rotations import exp_so3


def _planar_views(rng: np.random.Generator, count: int) -> tuple:
    """Return random plane frames, 5 plane points each and cameras 2-8 m in front, tilted."""
    origins = rng.uniform(-3.0, 3.0, (count, 3))
    bases = np.stack([exp_so3(rng.normal(size=3)) for _ in range(count)])
    src = rng.uniform(-0.6, 0.6, (count, 5, 2))
    rotations, translations = [], []
    for i in range(count):
        normal = bases[i, 2]
        # A camera on the normal's side, 2-8 m away, 0-60 degrees off the normal, aimed at
        # the group's centroid.
        off = exp_so3(np.cross(normal, rng.normal(size=3)) * rng.uniform(0.0, 1.0)) @ normal
        centroid = origins[i] + src[i].mean(axis=0) @ bases[i, :2]
        centre = centroid + rng.uniform(2.0, 8.0) * off / np.linalg.norm(off)
        forward = (centroid - centre) / np.linalg.norm(centroid - centre)
        right = np.cross(forward, rng.normal(size=3))
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack((right, down, forward))
        rotations.append(rotation)
        translations.append(-rotation @ centre)
    return src, origins, bases, np.stack(rotations), np.stack(translations)


def _homographies(src, origins, bases, rotations, translations, f):
    """Return the exact homographies from plane coordinates to centred pixels."""
    # X = o + x e1 + y e2: X_cam = R e1 x + R e2 y + (R o + t).
    columns = np.stack((np.einsum('hij,hj->hi', rotations, bases[:, 0]),
                        np.einsum('hij,hj->hi', rotations, bases[:, 1]),
                        np.einsum('hij,hj->hi', rotations, origins) + translations), axis=2)
    return np.diag([1.0, 1.0, 1.0 / f]) @ columns


def test_an_exact_homography_gives_the_true_pose():
    rng = np.random.default_rng(4)
    count, f = 300, 500.0
    src, origins, bases, rotations, translations = _planar_views(rng, count)
    hc = _homographies(src, origins, bases, rotations, translations, f)
    rotation, translation, _, valid = ippe_poses(src, hc, np.ones(count, bool),
                                                 np.full(count, f), origins, bases)
    assert valid.all()
    # Exact up to rounding (amplified by the square roots near a fronto-parallel view).
    assert np.abs(rotation - rotations).max() < 1e-7
    assert np.abs(translation - translations).max() < 1e-6


def test_a_group_behind_the_camera_or_an_unsolvable_homography_is_invalid():
    rng = np.random.default_rng(5)
    src, origins, bases, rotations, translations = _planar_views(rng, 4)
    hc = _homographies(src, origins, bases, rotations, translations, 500.0)
    solvable = np.array([True, False, True, True])
    hc[2] = np.zeros((3, 3))  # no homography at all
    _, _, _, valid = ippe_poses(src, hc, solvable, np.full(4, 500.0), origins, bases)
    assert valid.tolist() == [True, False, False, True]


def test_the_true_hypotheses_rough_poses_predict_their_frames_landmarks():
    """
    bench.anonymous's room, M = 1,000, seed 19, 20 frames: every true five-point hypothesis.

    At the true focal length and at 1.25 x it (about the focal grid's spacing), the rough
    pose must put most of the frame's 12 true landmarks within 32 px of their detections.
    (IPPE: 9.9 and 8.7 on average.) The homography's Gram-Schmidt decomposition used
    before put 7.8 there at the true focal length (3.8 at 1.25 x, over all 40 frames).
    """
    from bench.anonymous import scaled_room
    m = 1000
    rng = np.random.default_rng(19)
    room = scaled_room(m)
    positions = room_map(rng, m, room)
    index = build_index(np.arange(m), positions)
    counts = {1.0: [], 1.25: []}
    for _ in range(20):
        frame = anonymous_frame(rng, positions, room=room)
        pixels, truth = frame.pixels, frame.truth_index
        size = frame.image_size
        centre, diagonal = (0.5 * size[0], 0.5 * size[1]), float(np.hypot(*size))
        keys = lookup.image_keys(pixels, cold_start.IMAGE_NEIGHBOURS,
                                 lookup.DEFAULT_RADIUS, 1.0,
                                 cold_start.IMAGE_RING_NEIGHBOURS)
        source, groups = lookup.query_hypotheses(index, keys, np.arange(len(keys.reach)))
        true = np.all(truth[keys.rows[source]] == index.groups[groups], axis=1)
        source, groups = source[true], groups[true]
        hc, solvable, _ = generation._homographies(index, pixels, keys.rows, source, groups,
                                                   centre, diagonal)
        seen = truth >= 0
        for ratio in counts:
            f = np.full(len(groups), ratio * frame.camera.intrinsics.fx)
            rotation, translation, _, valid = generation._poses(index, groups, hc, solvable, f)
            cam = np.einsum('hij,kj->hki', rotation, positions[truth[seen]]) \
                + translation[:, None, :]
            with np.errstate(divide='ignore', invalid='ignore'):
                image = f[:, None, None] * cam[:, :, :2] / cam[:, :, 2:3] + np.array(centre)
            near = (np.linalg.norm(image - pixels[seen], axis=2) < 32.0) & (cam[:, :, 2] > 0.0)
            counts[ratio].extend(np.where(valid, near.sum(axis=1), 0).tolist())
    for ratio, found in counts.items():
        assert len(found) > 200
        assert np.mean(found) > {1.0: 9.0, 1.25: 8.0}[ratio], ratio
