"""Tracking mode: beats frame mode, detects zoom steps, survives gaps, outliers and resets."""

from dataclasses import replace

import numpy as np
import pytest

from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.pose import PoseEstimate, solve_pose
from uncal_localizer.core.synthetic import look_at
from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.simulation.scenarios import build


def _observations(scenario, seed=0):
    """Yield (frame, points, pixels, correctly identified mask) for a scenario run."""
    lm = scenario.landmark_map
    for frame in scenario.frames(seed):
        index, found = lm.lookup(frame.ids)
        yield frame, lm.positions[index[found]], frame.pixels[found], ~frame.wrong_id[found]


def _run(scenario, seed=0, config=None, model='free'):
    """Return the tracker's results (None allowed) and the frames, in order."""
    config = config or TrackerConfig()
    tracker = Tracker(model, replace(config, image_size=scenario.image_size))
    results, frames = [], []
    for frame, points, pixels, _ in _observations(scenario, seed):
        results.append(tracker.update(frame.stamp_ns, points, pixels))
        frames.append(frame)
    return results, frames


def _frame_mode(scenario, seed=0):
    """Return per-frame solve_pose estimates warm-started as the pipeline does (or None)."""
    rng = np.random.default_rng(seed)
    prior, prior_ns, out = None, None, []
    for frame, points, pixels, _ in _observations(scenario, seed):
        estimate = None
        warm = prior if prior is not None and (frame.stamp_ns - prior_ns) < 5e8 else None
        try:
            estimate = solve_pose(points, pixels, prior=warm, image_size=scenario.image_size,
                                  inlier_threshold_px=4.0, rng=rng)
        except LocalizationError:
            pass
        if estimate is not None and (estimate.ambiguous or estimate.num_inliers < 6):
            estimate = None
        if estimate is not None:
            prior, prior_ns = estimate, frame.stamp_ns
        out.append(estimate)
    return out


def _error(result, frame) -> float:
    return float(np.linalg.norm(result.camera_position - frame.truth.camera_position))


@pytest.mark.parametrize('name', ['smooth_zoom', 'fixed_internals'])
def test_tracker_error_is_below_frame_mode(name):
    scenario = build(name, duration_s=4.0)
    results, frames = _run(scenario)
    frame_mode = _frame_mode(scenario)
    tracked, single = [], []
    for result, estimate, frame in zip(results, frame_mode, frames):
        if result is not None and result.accepted and estimate is not None:
            tracked.append(_error(result, frame))
            single.append(_error(estimate, frame))
    assert len(tracked) >= 0.9 * len(frames)
    rms_tracked = np.sqrt(np.mean(np.square(tracked)))
    rms_single = np.sqrt(np.mean(np.square(single)))
    assert rms_tracked < 0.85 * rms_single, (rms_tracked, rms_single)
    assert results[0].status == 'initialised' and results[0].cold_start
    assert all(r.status == 'tracking' for r in results[1:])


def _stepped(scenario, step_s=2.0):
    """Return the scenario with one zoom step 480 -> 760 px at step_s."""
    def intrinsics_at(t):
        fx = 480.0 if t < step_s else 760.0
        return Intrinsics(fx, 0.985 * fx, 322.0 + 0.01 * (fx - 480.0), 238.0)
    return replace(scenario, intrinsics_at=intrinsics_at)


def test_zoom_step_releases_internals_and_recovers():
    scenario = _stepped(build('zoom_steps', duration_s=3.0))
    results, frames = _run(scenario)
    step = next(i for i, f in enumerate(frames) if f.truth.intrinsics.fx > 600.0)
    assert not any(r.internals_released for r in results[:step])
    assert results[step].internals_released and results[step].status == 'tracking'
    assert 'internals_released' in results[step].flags
    lm = scenario.landmark_map
    errors, bounds = [], []
    for offset in range(0, 4):
        result, frame = results[step + offset], frames[step + offset]
        assert result.accepted
        index, _ = lm.lookup(frame.ids)
        bound = cramer_rao_bound(frame.truth, lm.positions[index], scenario.sigma_px)
        errors.append(_error(result, frame))
        bounds.append(bound.position_rms)
        assert errors[-1] < 3.0 * bounds[-1]
    # Within 1.5x the single-frame bound over the step frame and the 3 after it (RMS).
    assert np.sqrt(np.mean(np.square(errors))) < 1.5 * np.sqrt(np.mean(np.square(bounds)))
    late = results[step + 3]
    assert abs(late.intrinsics.fx / frames[step + 3].truth.intrinsics.fx - 1.0) < 0.02
    assert all(r.status == 'tracking' for r in results[step:])


def test_dropouts_and_a_long_gap_reinitialise_without_a_stale_pose():
    scenario = replace(build('dropouts', duration_s=4.0), gaps_s=((1.5, 3.0),))
    config = TrackerConfig(max_gap_s=1.0)
    tracker = Tracker('free', replace(config, image_size=scenario.image_size))
    statuses = []
    last_accepted_ns = None
    for frame, points, pixels, _ in _observations(scenario):
        t = (frame.stamp_ns - scenario.start_ns) * 1e-9
        result = tracker.update(frame.stamp_ns, points, pixels)
        prediction = tracker.predict(frame.stamp_ns)
        if len(points) == 0:
            if last_accepted_ns is not None and (frame.stamp_ns - last_accepted_ns) > 1e9:
                # Past max_gap_s: no pose at all, not even a prediction.
                assert result is None and prediction is None
            else:
                # A dropped frame inside max_gap_s: flagged, never published.
                assert result is not None and result.status == 'rejected'
                assert not result.accepted and result.stamp_ns == frame.stamp_ns
                assert not result.inliers.any()
            statuses.append('empty')
            continue
        assert result is not None and result.accepted
        last_accepted_ns = frame.stamp_ns
        if t > 2.99 and 'reinitialised' not in statuses:
            assert result.status == 'reinitialised' and result.cold_start
            assert 'max_gap_s' in result.reason
        elif statuses:
            assert result.status == 'tracking'
        assert _error(result, frame) < 0.15
        statuses.append(result.status)
    assert statuses.count('reinitialised') == 1
    assert statuses.count('empty') > 45


def test_dropped_frames_widen_the_prediction_with_elapsed_time():
    scenario = build('fixed_internals', duration_s=1.0)
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    for frame, points, pixels, _ in _observations(scenario):
        tracker.update(frame.stamp_ns, points, pixels)
    stamp = frame.stamp_ns
    near = tracker.predict(stamp + 33_000_000)
    far = tracker.predict(stamp + 500_000_000)
    assert tracker.predict(stamp + 1_500_000_000) is None
    assert tracker.predict(stamp - 1) is None
    assert np.trace(far.covariance[:3, :3]) > 4.0 * np.trace(near.covariance[:3, :3])
    # The prediction moves with the estimated velocity (0.4 m/s orbit).
    moved = np.linalg.norm(far.camera_position - near.camera_position)
    assert 0.1 < moved < 0.35
    pixels, covariances = near.project(scenario.landmark_map.positions[:3])
    assert pixels.shape == (3, 2) and covariances.shape == (3, 2, 2)
    assert np.all(np.linalg.eigvalsh(covariances) > 0.0)


def test_wrong_ids_are_rejected():
    scenario = build('outliers', duration_s=4.0)
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    wrong_kept = wrong_total = good_dropped = good_total = 0
    errors = []
    for frame, points, pixels, good in _observations(scenario):
        result = tracker.update(frame.stamp_ns, points, pixels)
        if result is None or not result.accepted or result.cold_start:
            continue
        wrong_kept += np.count_nonzero(result.inliers & ~good)
        wrong_total += np.count_nonzero(~good)
        good_dropped += np.count_nonzero(~result.inliers & good)
        good_total += np.count_nonzero(good)
        errors.append(_error(result, frame))
    assert len(errors) > 90
    assert wrong_kept <= 0.01 * wrong_total
    assert good_dropped <= 0.02 * good_total
    assert np.sqrt(np.mean(np.square(errors))) < 0.04


def test_position_nees_is_consistent():
    nees = []
    for seed in (0, 1):
        scenario = build('smooth_zoom', duration_s=3.0)
        results, frames = _run(scenario, seed=seed)
        for result, frame in zip(results[30:], frames[30:]):
            d = result.camera_position - frame.truth.camera_position
            nees.append(float(d @ np.linalg.solve(result.covariance[:3, :3], d)))
    # Expected 3 (chi2, 3 dof); correlated frames, so a generous band.
    assert 1.5 < np.mean(nees) < 5.0
    assert abs(results[-1].sigma_px - scenario.sigma_px) < 0.1


def test_reset_and_time_going_backwards_reinitialise():
    scenario = build('fixed_internals', duration_s=1.0)
    observations = list(_observations(scenario))
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    for frame, points, pixels, _ in observations[:10]:
        result = tracker.update(frame.stamp_ns, points, pixels)
    assert result.status == 'tracking' and tracker.tracking
    frame, points, pixels, _ = observations[3]
    back = tracker.update(frame.stamp_ns, points, pixels)
    assert back.status == 'reinitialised' and back.cold_start
    assert 'backwards' in back.reason
    assert _error(back, frame) < 0.15
    tracker.reset()
    assert not tracker.tracking and tracker.predict(frame.stamp_ns) is None
    frame, points, pixels, _ = observations[12]
    fresh = tracker.update(frame.stamp_ns, points, pixels)
    assert fresh.status == 'initialised' and fresh.cold_start
    estimate = fresh.as_pose_estimate()
    assert isinstance(estimate, PoseEstimate) and estimate.method == 'tracking'
    assert estimate.covariance.shape == (6, 6)
    assert estimate.intrinsics_covariance.shape == (4, 4)


def test_too_few_landmarks_never_start_a_track():
    scenario = build('fixed_internals', duration_s=0.2)
    frame, points, pixels, _ = next(_observations(scenario))
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    assert tracker.update(frame.stamp_ns, points[:4], pixels[:4]) is None
    assert tracker.update(frame.stamp_ns + 1, np.zeros((0, 3)), np.zeros((0, 2))) is None
    assert not tracker.tracking


def test_few_landmarks_still_update_the_track():
    scenario = build('fixed_internals', duration_s=2.0)
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    errors = []
    for i, (frame, points, pixels, _) in enumerate(_observations(scenario)):
        if i >= 30:  # below the 6 a cold start needs; the prior carries the rest
            points, pixels = points[:4], pixels[:4]
        result = tracker.update(frame.stamp_ns, points, pixels)
        if i >= 30:
            assert result.status == 'tracking'
            errors.append(_error(result, frame))
    assert np.max(errors) < 0.1


@pytest.mark.parametrize('motion, internals', [('random_walk', 'random_walk'),
                                               ('constant_velocity', 'random_walk')])
def test_other_process_models_track(motion, internals):
    scenario = build('fixed_internals', duration_s=2.0)
    config = TrackerConfig(motion_model=motion, internals_model=internals,
                           linear_accel_noise=0.3, angular_accel_noise=0.3, focal_noise=0.02)
    results, frames = _run(scenario, config=config)
    assert all(r is not None and r.accepted for r in results)
    errors = [_error(r, f) for r, f in zip(results[15:], frames[15:])]
    assert np.sqrt(np.mean(np.square(errors))) < 0.05


def test_given_sigmas_and_calibrated_model():
    scenario = build('fixed_internals', duration_s=1.5)
    truth = scenario.intrinsics_at(0.0)
    config = TrackerConfig(image_size=scenario.image_size, intrinsics=truth)
    tracker = Tracker('calibrated', config)
    errors = []
    for frame, points, pixels, _ in _observations(scenario):
        result = tracker.update(frame.stamp_ns, points, pixels,
                                sigmas=np.full(len(points), scenario.sigma_px))
        assert result.accepted and result.intrinsics == truth
        assert result.intrinsics_covariance.shape == (0, 0)
        errors.append(_error(result, frame))
    assert np.sqrt(np.mean(np.square(errors[10:]))) < 0.02


@pytest.mark.parametrize('field, value', [('motion_model', 'jerk'), ('max_gap_s', 0.0),
                                          ('nis_alpha', 1.5), ('min_init_landmarks', 3)])
def test_config_refuses_bad_settings(field, value):
    with pytest.raises(ValueError):
        TrackerConfig(**{field: value})


def _zoom_moves_principal_point(kappa: float):
    """Return the smooth_zoom scenario, 8 s, its zoom +-50 % in 4 s, u0 = 322 + kappa dfx."""
    def intrinsics_at(t: float) -> Intrinsics:
        fx = 520.0 * (1.0 + 0.5 * np.sin(2.0 * np.pi * t / 4.0))
        return Intrinsics(fx, 0.985 * fx, 322.0 + kappa * (fx - 520.0), 238.0)
    return replace(build('smooth_zoom', 8.0), intrinsics_at=intrinsics_at)


@pytest.mark.parametrize('kappa', [0.01, 0.0])
def test_principal_point_that_moves_with_the_zoom_is_followed(kappa):
    scenario = _zoom_moves_principal_point(kappa)
    runs = {}
    for bound in (0.05, 0.0):  # learned coupling, and none
        tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size,
                                                max_principal_point_zoom_coupling=bound))
        u0_errors = []
        for frame, points, pixels, _ in _observations(scenario):
            result = tracker.update(frame.stamp_ns, points, pixels)
            if result is not None and result.accepted and frame.stamp_ns > 4e9 + 1e9:
                u0_errors.append(result.intrinsics.u0 - frame.truth.intrinsics.u0)
        runs[bound] = (np.sqrt(np.mean(np.square(u0_errors))),
                       tracker._zoom_coupling() if bound else None)
    (learned_rms, learned), (fixed_rms, _) = runs[0.05], runs[0.0]
    if kappa:
        # u0 follows fx by kappa (+-2.6 px here); v0 stays put.
        assert 0.5 * kappa < learned[0] < 1.5 * kappa and abs(learned[1]) < 0.3 * kappa
        assert learned_rms < 0.95 * fixed_rms, (learned_rms, fixed_rms)
    else:
        assert np.all(np.abs(learned) < 0.004)
        assert learned_rms < 1.05 * fixed_rms, (learned_rms, fixed_rms)


class _CountingTracker(Tracker):
    """A Tracker that counts its cold-start solves (initialisation and verification)."""

    cold_solves = 0

    def _cold_solves(self, points, pixels, sigmas):
        self.cold_solves += 1
        return super()._cold_solves(points, pixels, sigmas)


def _box_sequence(thickness_m: float, frames: int = 150, seed: int = 0):
    """Yield (stamp, points, pixels) at 30 Hz: 30 landmarks in a slab, a slowly moving camera."""
    rng = np.random.default_rng(seed)
    points = rng.uniform((-1.5, -1.2, 5.0 - thickness_m / 2), (1.5, 1.2, 5.0 + thickness_m / 2),
                         size=(30, 3))
    for index in range(frames):
        t = index / 30.0
        position = np.array([0.3 * np.cos(0.4 * t), 0.2 * np.sin(0.4 * t), 0.0])
        rotation = look_at(position, np.array([0.0, 0.0, 5.0]))
        camera = Candidate(rotation, -rotation @ position, Intrinsics(500.0, 500.0, 320.0, 240.0))
        # Every third frame has one gross outlier, so no frame run stays 'clean' for long.
        pixels = camera.project(points) + 0.5 * rng.standard_normal((30, 2))
        if index % 3 == 2:
            pixels[index % 30] += 40.0
        yield 1_000_000_000 + round(t * 1e9), points, pixels


@pytest.mark.parametrize('thickness_m, weak', [(2.0, False), (0.02, True)])
def test_track_checks_run_on_weak_frames_only(thickness_m, weak):
    # A frame whose inliers (>= 80 %, >= 12) spread in depth fixes the camera: it settles
    # the confirmation after the start and the periodic check without a cold start. A
    # near-planar slab still gets both: a cold start on each confirmation frame and then
    # about one a second.
    config = TrackerConfig(image_size=(640, 480), confirm_frames=5)
    tracker = _CountingTracker('focal', config)  # a slab leaves the free model unsolved
    history = []  # (status, cold solves so far) per frame
    for frame in _box_sequence(thickness_m):
        result = tracker.update(*frame)
        history.append((None if result is None else result.status, tracker.cold_solves))
    start = next(i for i, (status, _) in enumerate(history) if status == 'initialised')
    assert len(history) - start > 120
    assert all(status == 'tracking' for status, _ in history[start + 1:])
    checks = history[-1][1] - history[start][1]
    if weak:
        assert checks >= config.confirm_frames + 3  # over 4 s of tracking: ~one a second
    else:
        assert checks == 0


def test_gate_bounds_never_pass_a_landmark_its_distance_would_gate():
    """_below's |r|^2 / sigma^2 (and / (sigma^2 - tr B)) bounds imply the exact distances."""
    from uncal_localizer.core.tracking import tracker

    rng = np.random.default_rng(7)
    gate = float(tracker.chi2.ppf(0.999, 2))
    checked = {+1: 0, -1: 0}
    for _ in range(400):
        n = 20
        variances = rng.uniform(0.2, 2.0, n)
        jac_t = rng.normal(size=(6, 2 * n))
        scale = rng.uniform(0.001, 0.05)
        half = rng.normal(size=(6, 6))
        blocks = tracker._blocks(jac_t, scale * half @ half.T / 6.0)
        residuals = rng.normal(size=2 * n) * np.sqrt(np.concatenate((variances, variances)))
        residuals *= rng.uniform(0.3, 1.5)
        if tracker._below(residuals, variances, gate):
            checked[+1] += 1
            assert np.all(tracker._mahalanobis(residuals, blocks, variances, +1) < gate)
        traces = blocks[0] + blocks[1]
        if traces.max() < tracker.HAT_LIMIT * variances.min() and \
                tracker._below(residuals, variances - traces, gate):
            checked[-1] += 1
            fitted = tracker._mahalanobis(residuals, blocks, variances, -1, clamp=False)
            assert np.all(fitted < gate)
    # Both bounds decided often enough for the check to mean something.
    assert min(checked.values()) > 50


def test_a_restart_that_misfits_its_frame_is_not_sure_of_itself_by_the_pooled_noise():
    # The pixel noise pooled over a track (a few tenths of a pixel on real detections)
    # once weighed every later start, so a start whose own frame fits 4-6 x worse (the
    # real stairs with every id hidden at 7.5 Hz: 0.66-0.90 px against a pooled
    # 0.15-0.18 px) published a covariance 14-36 x too small (NEES 19-108 there).
    scenario = build('fixed_internals', duration_s=3.0)
    frames = list(_observations(scenario))
    config = replace(TrackerConfig(max_gap_s=0.5), image_size=scenario.image_size)
    restart = next(f for f in frames if f[0].stamp_ns - scenario.start_ns > 2.0e9)
    noisy = restart[2] + np.random.default_rng(3).normal(0.0, 1.2, restart[2].shape)
    stds = []
    for pixels in (restart[2], noisy):
        tracker = Tracker('free', config)
        for frame, points, seen, _ in frames:
            if frame.stamp_ns - scenario.start_ns > 1.0e9:
                break
            tracker.update(frame.stamp_ns, points, seen)
        pooled = tracker.sigma_px
        result = tracker.update(restart[0].stamp_ns, restart[1], pixels)
        assert result is not None and result.accepted and result.cold_start, tracker.start_failure
        assert result.status == 'reinitialised'
        stds.append(np.sqrt(np.trace(result.covariance[:3, :3])))
    # The noisy frame's residuals say about 1.3 px against a pooled 0.49 px: its start's
    # position std is 2.6 x larger (measured 2.99 x; with the pooled noise 1.01 x).
    assert stds[1] > 2.0 * stds[0], (stds, pooled)
