"""Anonymous landmarks (issue 19): contract, five-point invariants, index, cold start."""

import math
import time

import numpy as np
import pytest

from uncal_localizer.core.association import anonymous_mask, build_index, localize_anonymous
from uncal_localizer.core.association import cold_start, generation, lookup, search
from uncal_localizer.core.association.five_point import (all_orders, features, hull_orders,
                                                         invariants, log_jacobian,
                                                         neighbour_groups, ordered_groups,
                                                         vertex_keys)
from uncal_localizer.core.association.index import (map_digest, quadratic_coefficients,
                                                    quadratic_terms)
from uncal_localizer.core.association.scenes import (anonymous_frame, PLANAR_MOUNT, ROOM,
                                                     room_map)
from uncal_localizer.core.association.storage import load_index, save_index
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.candidate import Candidate
from uncal_localizer.core.rotations import exp_so3
from uncal_localizer.maps.landmark_map import LandmarkMap, MapError


def test_anonymous_ids_in_either_id_type():
    assert anonymous_mask(np.array([-1, 0, 7, -2]), 5).tolist() == [True, False, False,
                                                                    False]
    assert anonymous_mask(np.array([0xFFFFFFFF, 3]), 6).tolist() == [True, False]
    with pytest.raises(ValueError, match='neither INT32'):
        anonymous_mask(np.array([1]), 7)


def test_map_marks_anonymous_landmarks():
    def anonymous(**params):
        return LandmarkMap.from_parameters([9, 3, 5], [0.0] * 9, **params).anonymous_ids

    assert anonymous().tolist() == []
    assert anonymous(all_anonymous=True).tolist() == [3, 5, 9]
    assert anonymous(anonymous_ids=[9, 3]).tolist() == [3, 9]
    with pytest.raises(MapError, match='not a landmark of the map'):
        anonymous(anonymous_ids=[4])
    with pytest.raises(MapError, match='not both'):
        anonymous(anonymous_ids=[3], all_anonymous=True)
    with pytest.raises(MapError, match='twice'):
        anonymous(anonymous_ids=[3, 3])
    with pytest.raises(MapError, match='true or false'):
        anonymous(all_anonymous='yes')


def test_five_point_invariants_survive_any_homography_and_order():
    rng = np.random.default_rng(4)
    for _ in range(50):
        plane = rng.uniform(-1.0, 1.0, (5, 2))
        _, (stored,) = hull_orders(plane, all_orders=False)
        key = features(invariants(plane[list(stored)][None]))[0]
        if not np.isfinite(key).all():
            continue
        h = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
        h[2] = (0.1 * rng.standard_normal(2)).tolist() + [1.0]  # vanishing line far away
        q = np.column_stack((plane, np.ones(5))) @ h.T
        assert np.all(q[:, 2] > 0.0)
        image = q[:, :2] / q[:, 2:] * 300.0 + 200.0
        image = image[rng.permutation(5)]
        _, orders = hull_orders(image, all_orders=True)
        keys = features(invariants(image[np.asarray(orders)]))
        assert np.min(np.linalg.norm(keys - key, axis=1)) < 1e-8


def test_vertex_keys_need_no_order_and_survive_homographies_and_mirrors():
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(100):
        plane = rng.uniform(-1.0, 1.0, (5, 2))
        size, key, _ = vertex_keys(plane[None])
        h = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
        h[2] = (0.1 * rng.standard_normal(2)).tolist() + [1.0]
        q = np.column_stack((plane, np.ones(5))) @ h.T
        if not np.all(q[:, 2] > 0.0):
            continue
        image = (q[:, :2] / q[:, 2:] * 300.0 + 200.0)[rng.permutation(5)]
        image[:, 0] *= -1.0 if checked % 2 else 1.0  # seen from behind: a mirror image
        size2, key2, cov = vertex_keys(image[None], sigma_px=1.0)
        assert size2[0] == size[0] and 3 <= size[0] <= 5
        hull = int(size[0])
        assert np.allclose(key2[0, :hull], key[0, :hull], atol=1e-9)
        assert np.all(np.isnan(key2[0, hull:]))
        assert np.all(np.linalg.eigvalsh(cov[0, :hull, :hull]) > -1e-12)
        checked += 1
    assert checked > 50
    # A different configuration has a different key.
    other = vertex_keys(np.array([[[0, 0], [1, 0], [1, 1], [0, 1], [0.3, 0.6]]], float))[1]
    square = vertex_keys(np.array([[[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]], float))[1]
    assert np.nanmax(np.abs(other - square)) > 0.1


def test_log_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    points = rng.uniform(0.0, 100.0, (4, 5, 2))
    step = 1e-6
    numeric = np.zeros((4, 2, 10))
    for c in range(10):
        shift = np.zeros((5, 2))
        shift.flat[c] = step
        plus = np.log(np.abs(invariants(points + shift)))
        minus = np.log(np.abs(invariants(points - shift)))
        numeric[:, :, c] = (plus - minus) / (2.0 * step)
    assert np.allclose(log_jacobian(points), numeric, atol=1e-6)


def test_index_finds_the_room_planes_and_detects_a_changed_map():
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    ids = np.arange(100) * 3 + 7
    index = build_index(ids, positions)
    assert sum(len(p.members) for p in index.planes) == 100
    for plane in index.planes:
        assert np.abs((positions[plane.members] - plane.origin) @ plane.basis[2]).max() < 1e-6
    assert len(index.groups) > 0 and index.nbytes > index.groups.nbytes
    moved = positions.copy()
    moved[10, 0] += 1e-3
    assert map_digest(ids, moved) != index.map_digest
    with pytest.raises(ValueError, match='unique'):
        build_index(np.zeros(100, int), positions)


def test_cold_start_finds_the_pose_and_the_association():
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    ids = np.arange(100) * 3 + 7
    index = build_index(ids, positions)
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0)
    assert result.status == 'localized' and not result.ambiguous
    error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
    assert error < 0.05
    truth = np.where(frame.truth_index >= 0, ids[np.maximum(frame.truth_index, 0)], -1)
    matched = result.association >= 0
    assert np.count_nonzero(matched) >= 9
    assert np.array_equal(result.association[matched], truth[matched])
    assert result.stats.tried >= 1 and result.stats.seconds > 0.0


def _seed_20_room_frame(number: int, m: int = 100) -> tuple:
    """Return (positions, index, frame) of bench.anonymous's room of m, seed 20."""
    from bench.anonymous import scaled_room
    rng = np.random.default_rng(20)
    room = scaled_room(m)
    positions = room_map(rng, m, room)
    index = build_index(np.arange(m), positions)
    for _ in range(number + 1):
        frame = anonymous_frame(rng, positions, room=room)
    return positions, index, frame


@pytest.mark.parametrize('number', [15, 36, 37])
def test_seed_20s_near_misses_are_localized_right(number):
    """
    bench.anonymous's room, M = 100, seed 20: three frames once published off their bound.

    Frame 15: 11 matches, two of them detections shifted to a landmark 16-20 px from their
    own, absorbed by the free internals (1.69 px RMS, chi^2 31.2 on 12 dof: inside
    CHI2_TAIL; no single match stands out), 0.46 m off, 6.6 x the bound. Its chi^2 lies in
    SUSPECT_TAIL, and its least contested matches lead to the 12 true ones
    (``_Checker._unless_repaired``).
    Frame 36: a clutter detection matched to a landmark beside the 12 true matches (1.72
    px RMS, inside the chi^2 test; 0.18 m off, 3.5 x the error bound); the other matches
    predict it 32 px away, and it is now dropped (``_without_misfits``). Frame 37: 11
    right matches predicted the 12th landmark 17 px away, beyond the extension's 15 px
    (0.14 m off, 3.9 x the bound; the next detection 51 px away); EXTEND_GATE 4 takes it.
    Since the rough poses are IPPE's, frame 37's one true hypothesis (one stored group in
    view) explains 8 detections within the ranking gate, too few to be verified: it is
    not found, and must not be published wrong.
    """
    positions, index, frame = _seed_20_room_frame(number)
    result = localize_anonymous(index, frame.pixels, frame.image_size,
                                rng=np.random.default_rng(number), time_budget_s=30.0)
    if number == 37 and result.status == 'not_found':
        assert result.pose is None and np.all(result.association == -1)
        return
    assert result.status == 'localized'
    matched = result.association >= 0
    assert np.array_equal(result.association[matched], frame.truth_index[matched])
    assert np.count_nonzero(matched) == 12
    true = frame.truth_index >= 0
    bound = cramer_rao_bound(frame.camera, positions[frame.truth_index[true]], 1.0)
    error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
    assert error < 3.0 * bound.position_rms


def test_the_extension_takes_a_true_match_predicted_beyond_three_thresholds():
    """
    bench.anonymous's room, M = 100, seed 20, frame 37, each true detection left out in turn.

    The pose of the other 11 true matches, its predictions shifted 17 px (beyond the
    rematch's 3 thresholds of 5 px, within EXTEND_GATE's 4: frame 37's case before the IPPE
    rough poses, when its 11 right matches predicted the 12th 17 px away), is extended
    (``_Checker._extended``): the left-out match must come back, right, and the refit
    explain all 12. At EXTEND_GATE 3 it came back for 1 of the 12.
    """
    import dataclasses
    from uncal_localizer.core.candidate import Intrinsics
    from uncal_localizer.core.pose import solve_pose
    positions, index, frame = _seed_20_room_frame(37)
    check = cold_start._checker(index, frame.pixels, frame.image_size, 5.0, 9,
                                cold_start.MAX_CLUTTER_SHARE, 1.0, np.random.default_rng(0),
                                None)
    true = np.flatnonzero(frame.truth_index >= 0)
    back = 0
    for left_out in true:
        rest = true[true != left_out]
        pose = solve_pose(positions[frame.truth_index[rest]], frame.pixels[rest], model='free',
                          image_size=frame.image_size, rng=np.random.default_rng(0))
        association = np.full(len(frame.pixels), -1)
        association[rest] = frame.truth_index[rest]
        k = pose.intrinsics
        shifted = dataclasses.replace(pose, intrinsics=Intrinsics(k.fx, k.fy, k.u0 + 17.0, k.v0))
        extended = check._extended(search.Accepted(shifted, association))
        made = extended.association >= 0
        assert np.array_equal(extended.association[made], frame.truth_index[made])
        assert np.all(made[rest])
        back += int(made[left_out])
    assert back >= 10


def test_a_weak_pose_with_a_shifted_match_gives_way_to_the_true_one():
    """
    M = 1,000, seed 20, frame 39, with a search that completes (30 s budget).

    It published 10 matches, one a detection taken for the landmark 24 px from its own
    (the free internals bent to fit it), 0.40 m off, 4.1 x the bound: weak (below
    min_inliers + EARLY_EXIT_MARGIN), published because nothing cut the search. Its 7
    least contested matches lead to 11 true ones (``_Checker._unless_repaired``).
    """
    positions, index, frame = _seed_20_room_frame(39, 1000)
    result = localize_anonymous(index, frame.pixels, frame.image_size,
                                rng=np.random.default_rng(39), time_budget_s=30.0)
    assert result.status == 'localized'
    matched = result.association >= 0
    assert np.array_equal(result.association[matched], frame.truth_index[matched])
    assert np.count_nonzero(matched) >= 11
    true = frame.truth_index >= 0
    bound = cramer_rao_bound(frame.camera, positions[frame.truth_index[true]], 1.0)
    error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
    assert error < 3.0 * bound.position_rms


def test_a_suspect_6dof_pose_is_not_published_a_planar_one_is(monkeypatch):
    """
    Refuse every 6-DOF pose when SUSPECT_TAIL is near 1, but no planar one.

    Every 6-DOF pose is then suspect: none is published, not even the true one of frame
    37. Planar poses are exempt (their fit has fewer unknowns).
    """
    from uncal_localizer.core.association import verification
    monkeypatch.setattr(verification, 'SUSPECT_TAIL', 0.999)
    _, index, frame = _seed_20_room_frame(37)
    result = localize_anonymous(index, frame.pixels, frame.image_size,
                                rng=np.random.default_rng(37), time_budget_s=1.0,
                                max_hypotheses=100)
    assert result.status == 'not_found' and result.pose is None
    positions = room_map(np.random.default_rng(1), 100)
    planar = anonymous_frame(np.random.default_rng(9), positions, camera_in_base=PLANAR_MOUNT)
    result = localize_anonymous(build_index(np.arange(100), positions), planar.pixels,
                                planar.image_size, time_budget_s=30.0, motion='planar',
                                camera_in_base=PLANAR_MOUNT)
    assert result.status == 'localized'


def test_planar_cold_start_uses_the_mount_and_returns_a_planar_pose():
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(9), positions, camera_in_base=PLANAR_MOUNT)
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                motion='planar', camera_in_base=PLANAR_MOUNT)
    assert result.status == 'localized' and result.pose.method == 'planar'
    error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
    assert error < 0.05
    assert abs(result.pose.camera_position[2] - PLANAR_MOUNT[2, 3]) < 1e-6  # the mount's
    matched = result.association >= 0
    assert np.array_equal(result.association[matched], frame.truth_index[matched])
    # A mount that does not match the frames (camera 0.6 m lower, pitched down): most
    # hypotheses' rough poses disagree with it (a third as many promising as the search
    # without a mount: 107 against 316), and none verifies, so nothing is published.
    wrong_mount = PLANAR_MOUNT.copy()
    wrong_mount[2, 3] = 0.6
    wrong_mount[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    tilt = 0.6
    pitch = np.array([[np.cos(tilt), 0.0, np.sin(tilt)], [0.0, 1.0, 0.0],
                      [-np.sin(tilt), 0.0, np.cos(tilt)]])
    wrong_mount[:3, :3] = pitch @ wrong_mount[:3, :3]
    refused = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                 motion='planar', camera_in_base=wrong_mount)
    assert refused.status != 'localized' and refused.pose is None
    free = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0)
    assert refused.stats.promising < 0.5 * free.stats.promising
    with pytest.raises(ValueError, match='camera_in_base'):
        localize_anonymous(index, frame.pixels, frame.image_size, motion='planar')
    with pytest.raises(ValueError, match='motion'):
        localize_anonymous(index, frame.pixels, frame.image_size, motion='flying')


def test_cold_start_at_a_thousand_landmarks():
    rng = np.random.default_rng(19)
    scale = np.sqrt(10.0)
    room = (ROOM[0] * scale, ROOM[1] * scale, ROOM[2])
    positions = room_map(rng, 1000, room)
    index = build_index(np.arange(1000), positions)
    assert len(index.groups) > 10 * 3000
    assert index.group_nearby.shape == (len(index.groups), 48)
    frame = anonymous_frame(np.random.default_rng(2), positions, room=room, sigma_px=0.5)
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                sigma_px=0.5)
    assert result.status == 'localized'
    error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
    assert error < 0.05


def test_index_round_trips_through_its_file(tmp_path):
    rng = np.random.default_rng(1)
    index = build_index(np.arange(60), room_map(rng, 60))
    path = tmp_path / 'room.index.npz'
    save_index(index, str(path))
    loaded = load_index(str(path))
    assert np.array_equal(loaded.group_keys, index.group_keys, equal_nan=True)
    assert np.array_equal(loaded.group_nearby, index.group_nearby)
    assert set(loaded.trees) == set(index.trees)
    key = index.group_keys[:1]
    hull = int(index.group_hull[0])
    assert 0 in loaded.query(hull, key, 1e-9)[0]


def test_symmetric_map_is_ambiguous_not_guessed():
    rng = np.random.default_rng(2)
    half = room_map(rng, 50)
    lx, ly, _ = ROOM
    twin = half * [-1.0, -1.0, 1.0] + [lx, ly, 0.0]  # a half turn about the room's axis
    positions = np.vstack((half, twin))
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(5), positions, clutter=0.0, sigma_px=0.3)
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0)
    assert result.status == 'ambiguous'
    assert result.pose is None and np.all(result.association == -1)
    assert len(result.rivals) >= 2


def test_bad_input_is_refused_and_too_little_is_not_found():
    rng = np.random.default_rng(1)
    index = build_index(np.arange(100), room_map(rng, 100))
    with pytest.raises(ValueError, match='finite'):
        localize_anonymous(index, np.array([[np.nan, 1.0]] * 9), (640, 480))
    with pytest.raises(ValueError, match='image_size'):
        localize_anonymous(index, np.zeros((9, 2)), (0, 480))
    few = localize_anonymous(index, rng.uniform(0, 400, (4, 2)), (640, 480))
    assert few.status == 'not_found' and few.pose is None
    clutter = localize_anonymous(index, rng.uniform(0, 480, (16, 2)), (640, 480),
                                 time_budget_s=5.0)
    assert clutter.status == 'not_found' and np.all(clutter.association == -1)


def test_coarse_guided_matching_keeps_mutual_nearest_pairs():
    # A rough pose projects two landmarks 12 px apart, each 3 px from its own detection:
    # within a 32 px gate neither pair is unique, but each pair is mutually nearest.
    from scipy.spatial import cKDTree

    from uncal_localizer.core.association.verification import _guided
    from uncal_localizer.core.candidate import Candidate, Intrinsics
    camera = Candidate(np.eye(3), np.zeros(3), Intrinsics(500.0, 500.0, 320.0, 240.0))
    positions = np.array([[0.0, 0.0, 5.0], [12.0 / 100.0, 0.0, 5.0], [0.0, 3.0, 5.0]])
    pixels = np.array([[323.0, 240.0], [329.0, 240.0], [50.0, 50.0]])
    tree = cKDTree(pixels)
    assert np.all(_guided(camera, positions, pixels, 32.0, tree) == -1)
    mutual = _guided(camera, positions, pixels, 32.0, tree, mutual=True)
    assert mutual.tolist() == [0, 1, -1]


def _bench_room_frame(number: int) -> tuple:
    """Return (index, frame): the anonymous bench's room (seed 19, M = 100), frame ``number``."""
    rng = np.random.default_rng(19)
    positions = room_map(rng, 100)
    index = build_index(np.arange(100), positions)
    for _ in range(number + 1):
        frame = anonymous_frame(rng, positions)
    return index, frame


def test_hypotheses_of_all_image_groups_are_ranked_together():
    # The pool spans every image group (not one batch) and is ordered by rough support;
    # a true hypothesis (five true detections, their landmarks in the stored order)
    # ranks near its top, whichever image group it came from.
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(11), positions)
    width, height = frame.image_size
    diagonal = math.hypot(width, height)
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 1.0)
    assert len(keys.reach) > 2 * cold_start.CHUNK_KEYS
    pool = cold_start._generate(index, frame.pixels, keys, None, 9,
                                (width / 2, height / 2), diagonal,
                                cold_start.COARSE_GATE_SHARE * diagonal,
                                time.perf_counter(), 60.0)
    assert len(pool.groups) and np.all(np.diff(pool.support) <= 0)
    true = np.all(frame.truth_index[keys.rows[pool.source]] == index.groups[pool.groups],
                  axis=1)
    assert np.flatnonzero(true)[0] < 20
    owners = {int(np.flatnonzero((keys.orders == row).any(axis=1))[0]) for row in pool.source}
    assert max(owners) >= cold_start.CHUNK_KEYS  # later chunks are in the same ranking


def test_an_obliquely_seen_group_is_still_looked_up():
    # Bench room (seed 19, M = 100), frame 3: its one stored group in view is seen so
    # obliquely that its key's gate is 4.7 long along one direction (the old 1.6 cut
    # dropped it and the frame had no true hypothesis), yet it holds only ~60 stored keys.
    index, frame = _bench_room_frame(3)
    seen = set(frame.truth_index[frame.truth_index >= 0].tolist())
    stored = [g for g, members in enumerate(index.groups) if set(members.tolist()) <= seen]
    assert len(stored) == 1
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 1.0)
    mapped = frame.truth_index[keys.rows]
    mine = [u for u in range(len(keys.reach))
            if set(mapped[keys.orders[u, 0]].tolist()) == set(index.groups[stored[0]].tolist())]
    assert len(mine) == 1 and keys.reach[mine[0]] > 1.6
    source, groups = lookup.query_hypotheses(index, keys, np.array(mine))
    assert len(groups) < 200  # the ellipsoid, not its longest axis, sets the cost
    true = np.all(mapped[source] == index.groups[groups], axis=1)
    assert np.array_equal(np.unique(groups[true]), stored)


def test_a_strong_pose_ends_the_generation_and_a_twin_is_still_found():
    # A pose explaining min_inliers + EARLY_EXIT_MARGIN detections stops looking up
    # further image groups; the symmetric twin (same image group, same key) is already
    # in the pool, so the symmetric map stays ambiguous.
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 0.5)
    every = len(lookup.query_hypotheses(index, keys, np.arange(len(keys.reach)))[1])
    result = localize_anonymous(index, frame.pixels, frame.image_size, sigma_px=0.5,
                                time_budget_s=30.0)
    assert result.status == 'localized'
    assert np.linalg.norm(result.pose.camera_position - frame.camera.camera_position) < 0.05
    assert result.stats.hypotheses < every
    rng = np.random.default_rng(2)
    half = room_map(rng, 50)
    lx, ly, _ = ROOM
    positions = np.vstack((half, half * [-1.0, -1.0, 1.0] + [lx, ly, 0.0]))
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(5), positions, clutter=0.0, sigma_px=0.3)
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 0.3)
    every = len(lookup.query_hypotheses(index, keys, np.arange(len(keys.reach)))[1])
    result = localize_anonymous(index, frame.pixels, frame.image_size, sigma_px=0.3,
                                time_budget_s=30.0)
    assert result.status == 'ambiguous' and result.stats.hypotheses < every


def test_the_rough_pose_uses_all_five_pairs():
    # Bench room (seed 19, M = 100), frame 16: one stored group in view, small in the
    # image. The exact homography of four of its pairs put the rough pose 1.1 m off
    # (5 detections explained: cut before ranking); all five pairs keep it in the pool.
    index, frame = _bench_room_frame(16)
    width, height = frame.image_size
    diagonal = math.hypot(width, height)
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 1.0)
    pool = cold_start._generate(index, frame.pixels, keys, None, 9,
                                (width / 2, height / 2), diagonal,
                                cold_start.COARSE_GATE_SHARE * diagonal,
                                time.perf_counter(), 60.0)
    true = np.all(frame.truth_index[keys.rows[pool.source]] == index.groups[pool.groups],
                  axis=1)
    assert true.any()
    best = np.flatnonzero(true)[0]
    centre = -pool.rotation[best].T @ pool.translation[best]
    assert np.linalg.norm(centre - frame.camera.camera_position) < 0.6
    # Noise-free pairs: the homography reproduces all five.
    h = generation._five_point_homographies(index.group_coords[pool.groups[:3]],
                                            index.group_coords[pool.groups[:3]] * 2.0 + 1.0)
    src = np.concatenate((index.group_coords[pool.groups[:3]], np.ones((3, 5, 1))), axis=2)
    image = np.einsum('hij,hkj->hki', h, src)
    assert np.allclose(image[..., :2] / image[..., 2:], index.group_coords[pool.groups[:3]]
                       * 2.0 + 1.0)


def test_a_weak_pose_is_not_published_when_a_limit_cut_the_search():
    # min_inliers 11: the true pose (12 of 16 detections) is weak (< 11 + 2). Found with
    # the whole search done, it is published; when max_hypotheses stops the search with
    # hypotheses unverified, it is not (a pose explaining more might be among them).
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    done = localize_anonymous(index, frame.pixels, frame.image_size, sigma_px=0.5,
                              min_inliers=11, time_budget_s=60.0, max_hypotheses=10 ** 6)
    assert done.status == 'localized'
    assert np.count_nonzero(done.association >= 0) < 11 + search.EARLY_EXIT_MARGIN
    assert np.linalg.norm(done.pose.camera_position - frame.camera.camera_position) < 0.05
    tried = done.stats.tried
    cut = localize_anonymous(index, frame.pixels, frame.image_size, sigma_px=0.5,
                             min_inliers=11, time_budget_s=60.0, max_hypotheses=tried - 1)
    assert cut.stats.poses_accepted >= 1 and cut.status == 'not_found'
    assert cut.pose is None and np.all(cut.association == -1)


def test_the_wider_image_ring_holds_a_group_the_nearest_neighbours_miss():
    # Bench room (seed 19, M = 100), frame 1: its one stored group in view needs 8 image
    # neighbours (projection and clutter reorder them); the ring of 8 adds it after the
    # groups of IMAGE_NEIGHBOURS, which do not hold it.
    index, frame = _bench_room_frame(1)
    seen = set(frame.truth_index[frame.truth_index >= 0].tolist())
    stored = [set(m.tolist()) for m in index.groups if set(m.tolist()) <= seen]
    assert len(stored) == 1

    def holds(keys):
        sets = [set(frame.truth_index[keys.rows[keys.orders[u, 0]]].tolist())
                for u in range(len(keys.reach))]
        return [u for u, s in enumerate(sets) if s == stored[0]]

    args = (frame.pixels, cold_start.IMAGE_NEIGHBOURS, lookup.DEFAULT_RADIUS, 1.0)
    assert not holds(lookup.image_keys(*args))
    wider = lookup.image_keys(*args, ring_neighbours=cold_start.IMAGE_RING_NEIGHBOURS)
    found = holds(wider)
    assert len(found) == 1
    # After the nearest groups of its hull size (hull sizes come first: triangles, the
    # best yield of true hypotheses per stored key hit, before quadrilaterals, pentagons).
    hull = wider.hulls[found[0]]
    nearest = lookup.image_keys(*args)
    assert np.all(wider.hulls[:found[0]] <= hull)
    assert np.count_nonzero(wider.hulls[:found[0]] == hull) >= np.count_nonzero(
        nearest.hulls == hull)


def test_the_accepted_pose_takes_the_true_detection_its_fit_left_out():
    # Bench room (seed 19, M = 100), frame 1: the fit of 11 true matches predicted the
    # 12th 10.8 px off and the pose was 1.02 x the bench's error bound (3 x the CRB of
    # the 12). The accepted pose's last rematch adds it, and no clutter.
    index, frame = _bench_room_frame(1)
    result = localize_anonymous(index, frame.pixels, frame.image_size,
                                rng=np.random.default_rng(1), time_budget_s=30.0)
    assert result.status == 'localized'
    true = frame.truth_index >= 0
    assert np.array_equal(result.association[true], frame.truth_index[true])
    assert np.all(result.association[~true] == -1)
    bound = cramer_rao_bound(frame.camera, index.positions[frame.truth_index[true]], 1.0)
    error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
    assert error < 3.0 * bound.position_rms


def test_all_stored_keys_in_one_product_match_the_one_by_one_distances():
    # The lookup's matrix product of quadratic terms gives each stored key's Mahalanobis
    # distance to each image key, as the direct (x - y)^T A (x - y) does.
    rng = np.random.default_rng(3)
    stored = rng.normal(size=(50, 4))
    centres = rng.normal(size=(3, 4))
    root = rng.normal(size=(3, 4, 4))
    weight = np.matmul(root, root.transpose(0, 2, 1)) + 0.1 * np.eye(4)
    product = quadratic_terms(stored) @ quadratic_coefficients(weight, centres).T
    delta = stored[:, None, :] - centres[None, :, :]
    direct = np.einsum('sci,cij,scj->sc', delta, weight, delta)
    assert np.allclose(product, direct)


def test_the_inner_shell_of_key_distances_holds_the_true_hypotheses_among_few():
    # The staged lookup: the shells of LOOKUP_STAGES split the full gate's hypotheses
    # exactly, and the innermost holds a true hypothesis with a minority of all hits.
    index, frame = _bench_room_frame(2)
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 1.0)
    pick = np.arange(len(keys.reach))
    every = lookup.query_hypotheses(index, keys, pick)
    bounds = (None,) + cold_start.LOOKUP_STAGES
    shells = [lookup.query_hypotheses(index, keys, pick, (lower, upper))
              for lower, upper in zip(bounds[:-1], bounds[1:])]
    assert sum(len(s[1]) for s in shells) == len(every[1])
    inner_rows, inner_groups = shells[0]
    true = np.all(frame.truth_index[keys.rows[inner_rows]] == index.groups[inner_groups],
                  axis=1)
    assert true.any() and len(inner_groups) < 0.5 * len(every[1])


def test_vectorized_orders_are_the_hull_consistent_orders_of_each_group():
    # all_orders lists, per group, exactly ordered_groups' hull-consistent orders (hulls
    # of 3, 4 and 5 points among them).
    points = np.random.default_rng(4).uniform(0.0, 640.0, (40, 2))
    groups = neighbour_groups(points, 7)
    sizes, rows, owner = ordered_groups(points, groups, all_orders=True)
    fast_sizes, fast_rows, fast_owner = all_orders(points, np.array(groups))
    assert set(sizes.tolist()) == {3, 4, 5}
    assert np.array_equal(owner, fast_owner) and np.array_equal(sizes, fast_sizes)
    for number in range(len(groups)):
        assert (set(map(tuple, rows[owner == number].tolist()))
                == set(map(tuple, fast_rows[fast_owner == number].tolist())))


def test_real_tag_points_with_collinear_triples_do_not_end_the_search():
    # A tag's centre lies on its diagonals: some orders of a tag's five points hold
    # collinear triples, whose feature covariance has no inverse (a LinAlgError ended the
    # search on the first real tags given to it).
    corners = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [0.0, 0.0]])
    points, pixels = [], []
    for wall, x0 in ((0.0, -1.0), (1.0, 0.4)):
        for k in range(4):
            local = 0.08 * corners + [0.35 * k, 0.3 * (k % 2)]
            world = np.column_stack((x0 + local[:, 0], np.full(5, wall), 1.0 + local[:, 1]))
            points.append(world)
    points = np.vstack(points)
    index = build_index(np.arange(len(points)), points)
    camera = np.array([0.0, -3.0, 1.2])
    cam = (points - camera)[:, [0, 2, 1]] * [1.0, -1.0, 1.0]
    pixels = 600.0 * cam[:, :2] / cam[:, 2:3] + [320.0, 240.0]
    result = localize_anonymous(index, pixels, (640, 480), time_budget_s=1.0)
    assert result.status in ('localized', 'ambiguous', 'not_found')


def test_a_pose_explaining_too_few_detections_is_not_accepted():
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    true = int(np.count_nonzero(frame.truth_index >= 0))
    # Clutter enough that the true detections are under 60 % of all.
    count = int(math.ceil(true / 0.55)) - len(frame.pixels)
    extra = np.random.default_rng(4).uniform([0.0, 0.0], frame.image_size, (count, 2))
    pixels = np.vstack((frame.pixels, extra))
    assert true < 0.6 * len(pixels)
    refused = localize_anonymous(index, pixels, frame.image_size, time_budget_s=30.0)
    assert refused.status == 'not_found' and refused.pose is None
    allowed = localize_anonymous(index, pixels, frame.image_size, time_budget_s=30.0,
                                 max_clutter_share=0.5)
    assert allowed.status == 'localized'
    error = np.linalg.norm(allowed.pose.camera_position - frame.camera.camera_position)
    assert error < 0.05
    with pytest.raises(ValueError, match='max_clutter_share'):
        localize_anonymous(index, pixels, frame.image_size, max_clutter_share=1.0)


def test_a_known_pose_proposes_and_the_cold_start_tests_verify():
    rng = np.random.default_rng(1)
    positions = room_map(rng, 100)
    ids = np.arange(100) * 3 + 7
    index = build_index(ids, positions)
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    camera = frame.camera
    truth = np.where(frame.truth_index >= 0, ids[np.maximum(frame.truth_index, 0)], -1)
    # A pose 0.2 m and 3 degrees off (an initialpose, a lost track's last pose).
    turn = exp_so3(np.radians([2.0, -2.0, 1.0]))
    near = Candidate(turn @ camera.rotation,
                     -(turn @ camera.rotation) @ (camera.camera_position + [0.15, -0.1, 0.08]),
                     camera.intrinsics)
    result = cold_start.verify_from_pose(index, frame.pixels, frame.image_size, near)
    assert result.status == 'localized'
    assert np.linalg.norm(result.pose.camera_position - camera.camera_position) < 0.05
    matched = result.association >= 0
    assert np.count_nonzero(matched) >= 9
    assert np.array_equal(result.association[matched], truth[matched])
    # From the far side of the room the proposal explains nothing: no pose, not a guess.
    far = Candidate(camera.rotation, -camera.rotation @ (camera.camera_position + [2.5, 0, 0]),
                    camera.intrinsics)
    result = cold_start.verify_from_pose(index, frame.pixels, frame.image_size, far)
    assert result.status == 'not_found' and result.pose is None
    assert np.all(result.association == -1)


def test_the_wide_rematch_keeps_true_landmarks_that_project_close_together():
    # Bench room (seed 19, M = 1,000), frames 5 and 12: two true landmarks project within
    # the wide rematch's 3 thresholds of each other, the unique rule dropped both and the
    # verification refused even from the true camera (8-9 matches kept, 10 needed). The
    # mutual nearest pairs it falls back to keep them; the final fit's tests still apply.
    rng = np.random.default_rng(19)
    scale = np.sqrt(10.0)
    room = (ROOM[0] * scale, ROOM[1] * scale, ROOM[2])
    positions = room_map(rng, 1000, room)
    index = build_index(np.arange(1000), positions)
    frames = [anonymous_frame(rng, positions, room=room) for _ in range(13)]
    for number in (5, 12):
        frame = frames[number]
        result = cold_start.verify_from_pose(index, frame.pixels, frame.image_size,
                                             frame.camera, rng=np.random.default_rng(number))
        assert result.status == 'localized', number
        matched = result.association >= 0
        assert np.count_nonzero(matched) >= 10
        assert np.array_equal(result.association[matched], frame.truth_index[matched])
        bound = cramer_rao_bound(frame.camera, positions[frame.truth_index[
            frame.truth_index >= 0]], 1.0)
        error = np.linalg.norm(result.pose.camera_position - frame.camera.camera_position)
        assert error < 3.0 * bound.position_rms


def test_the_eliminated_homography_is_the_least_squares_one_of_all_eight_unknowns():
    # The closed-form elimination against the 8 x 8 normal equations of the DLT
    # (H_33 = 1, source coordinates centred) on noisy pairs, at any offset of the source.
    rng = np.random.default_rng(3)
    source = rng.uniform(-2.0, 2.0, (200, 5, 2)) + rng.uniform(-5.0, 5.0, (200, 1, 2))
    truth = np.eye(3) + 0.3 * rng.standard_normal((200, 3, 3))
    truth[:, 2, :2] *= 0.1
    ones = np.concatenate((source, np.ones((200, 5, 1))), axis=2)
    image = np.einsum('hij,hkj->hki', truth, ones)
    target = image[..., :2] / image[..., 2:] + 0.01 * rng.standard_normal((200, 5, 2))
    got = generation._five_point_homographies(source, target)
    for h, src, dst in zip(got, source, target):
        mean = src.mean(axis=0)
        x, y = (src - mean).T
        u, v = dst.T
        zero, one = np.zeros(5), np.ones(5)
        a = np.vstack((np.column_stack((x, y, one, zero, zero, zero, -u * x, -u * y)),
                       np.column_stack((zero, zero, zero, x, y, one, -v * x, -v * y))))
        solution = np.linalg.lstsq(a, np.concatenate((u, v)), rcond=None)[0]
        shift = np.array([[1.0, 0.0, -mean[0]], [0.0, 1.0, -mean[1]], [0.0, 0.0, 1.0]])
        want = np.append(solution, 1.0).reshape(3, 3) @ shift
        assert np.allclose(h, want, rtol=1e-9, atol=1e-9)
