"""
Tracking benchmark: the Tracker against the single-frame CRB and against frame mode.

For every scenario and run (seed) the same frames go through (a) the Tracker and (b) frame
mode: solve_pose per frame warm-started from the last accepted pose (if at most 0.5 s
old) with the pipeline's gates (>= 6 inliers, RMS <= 2.5 px, position std <= 1 m, not
ambiguous). Figures, all measured in the same run:

* tracker RMS camera-centre error / RMS single-frame CRB (cramer_rao_bound at the frame's
  truth with its correctly identified landmarks and the scenario's sigma), over the
  frames the tracker accepted (target <= 0.6 with smooth zoom and fixed internals);
* tracker RMS error / frame-mode RMS error over the frames both accepted (<= 1.05);
* after each zoom step: RMS error / RMS CRB at 0, 1, 2, ... frames after the step
  (target <= 1.5 within 3 frames);
* camera-position NEES (3 dof) of both; its 95 % band for the run-averaged NEES at a
  time step (chi2(3 K) / K, K runs) and the share of time steps inside it;
* frames per second of both (wall clock, noisy on a shared machine).

Scenarios added here: ``few_landmarks`` (smooth_zoom, 8 random detections per frame),
``irregular_rate`` (smooth_zoom with 1-4 frames skipped at random: 7.5-30 Hz),
``fast_zoom`` (focal length +-50 % over a 4 s period) and ``small_zoom_steps`` (10 %
steps, near the detection limit).

Distortion section (the scenarios of DISTORTED: ``distorted_zoom``, k1 following the zoom,
and ``distorted_fixed``, k1 = -0.25, k2 = 0.05): the bound is the single-frame CRB of the
distorted model with the data's terms (radial1 for k2 = 0, else radial2: pose, fx, fy, u0,
v0 and the coefficients unknown), and the trackers are the pinhole Tracker (what tracking
mode had without distortion in its state), ``RadialTracker`` with radial1 and radial2
(core.tracking.lens) and the pipeline in tracking mode with ``distortion: auto`` (the cold
start's model selection picks the tracker); frame mode solves with distortion 'auto'
(target: tracker / CRB <= 0.6, NEES mean <= 5).

Run: ``.venv/bin/python -m bench.tracking [--runs 3] [--duration 20] [--only NAME ...]``.
Writes bench_out/tracking.json.
"""

import argparse
from dataclasses import dataclass, replace
import time
from typing import Dict, Iterator, List

from bench.figures import write_figures
import numpy as np
from scipy.stats import chi2

from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.cameras import CameraModel
from uncal_localizer.core.cameras.radial import (distortion_coefficients, make_radial_model,
                                                 RadialCameraModel)
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.pose import solve_pose
from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.core.tracking.lens import RadialTracker
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.scenarios import build, Scenario, SCENARIOS, SimFrame
from uncal_localizer.simulation.walls import WALL_SCENARIOS

EXTRA = ('few_landmarks', 'irregular_rate', 'fast_zoom', 'small_zoom_steps')
DISTORTED = ('distorted_zoom', 'distorted_fixed')
TRACKERS = ('pinhole', 'radial1', 'radial2', 'auto')
FRAME_PRIOR_AGE_S = 0.5
STEP_OFFSETS = 6


def _fast_zoom(t: float) -> Intrinsics:
    fx = 520.0 * (1.0 + 0.5 * np.sin(2.0 * np.pi * t / 4.0))
    return Intrinsics(fx, 0.985 * fx, 322.0 + 0.01 * (fx - 520.0), 238.0)


def _small_steps(t: float) -> Intrinsics:
    fx = (520.0, 572.0, 520.0, 468.0)[int(t // 5.0) % 4]
    return Intrinsics(fx, 0.985 * fx, 322.0, 238.0)


def scenario(name: str, duration_s: float) -> Scenario:
    """Return a simulator scenario or one of EXTRA (built from smooth_zoom)."""
    if name in SCENARIOS:
        return build(name, duration_s)
    base = build('smooth_zoom', duration_s)
    if name == 'fast_zoom':
        return replace(base, name=name, intrinsics_at=_fast_zoom)
    if name == 'small_zoom_steps':
        return replace(base, name=name, intrinsics_at=_small_steps)
    return replace(base, name=name)


def frames(sc: Scenario, seed: int) -> Iterator[SimFrame]:
    """Yield the scenario's frames, thinned or subsampled for the EXTRA scenarios."""
    rng = np.random.default_rng([seed, 77])
    skip = 0
    for frame in sc.frames(seed):
        if sc.name == 'irregular_rate':
            if skip > 0:
                skip -= 1
                continue
            skip = int(rng.integers(0, 4))
        if sc.name == 'few_landmarks' and len(frame.ids) > 8:
            keep = np.sort(rng.choice(len(frame.ids), 8, replace=False))
            frame = replace(frame, ids=frame.ids[keep], pixels=frame.pixels[keep],
                            wrong_id=frame.wrong_id[keep])
        yield frame


def _frame_mode_gates(estimate) -> bool:
    std = float(np.sqrt(max(np.max(np.diag(estimate.covariance)[:3]), 0.0)))
    return (estimate.num_inliers >= 6 and estimate.rms_px <= 2.5 and std <= 1.0
            and not estimate.ambiguous)


@dataclass
class _Published:
    """The pipeline's answer for a frame, as the benchmark reads a TrackResult."""

    accepted: bool
    camera_position: np.ndarray = None
    covariance: np.ndarray = None
    internals_released: bool = False


class _PipelineTracker:
    """The pipeline in tracking mode with distortion auto, behind Tracker.update's call."""

    def __init__(self, sc: Scenario, seed: int, config: TrackerConfig) -> None:
        self.pipeline = LocalizerPipeline(
            sc.landmark_map, PipelineConfig(image_size=sc.image_size, distortion='auto',
                                            seed=seed),
            tracker_config=replace(config, image_size=sc.image_size, seed=seed))

    def update(self, frame: SimFrame) -> _Published:
        result = self.pipeline.process(DetectionFrame(frame.stamp_ns, 'camera', frame.ids,
                                                      frame.pixels))
        if not result.accepted:
            return _Published(False)
        return _Published(True, result.estimate.camera_position, result.estimate.covariance,
                          result.internals_released)


def _tracker(kind: str, sc: Scenario, seed: int, config: TrackerConfig):
    """Return (tracker, update(frame, points, pixels)) for a TRACKERS kind."""
    config = replace(config, image_size=sc.image_size, seed=seed)
    if kind == 'auto':
        tracker = _PipelineTracker(sc, seed, config)
        return tracker, lambda frame, points, pixels: tracker.update(frame)
    if kind == 'pinhole':
        tracker = Tracker('free', config)
    else:
        tracker = RadialTracker('free', config, kind)

    def update(frame, points, pixels):
        return tracker.update(frame.stamp_ns, points, pixels)
    return tracker, update


def bound_model(sc: Scenario) -> CameraModel:
    """Return the camera model of the scenario's single-frame bound (its lens's terms)."""
    k1, k2 = distortion_coefficients(sc.internals_at(0.0))
    if not (k1 or k2):
        return CameraModel('free')
    return make_radial_model(CameraModel('free'), 'radial2' if k2 else 'radial1')


def run(sc: Scenario, seed: int, config: TrackerConfig,
        kind: str = 'pinhole') -> Dict[str, np.ndarray]:
    """Return per-frame squared errors, CRBs, NEES and flags for tracker and frame mode."""
    lm = sc.landmark_map
    tracker, update = _tracker(kind, sc, seed, config)
    model = bound_model(sc)
    distortion = 'auto' if isinstance(model, RadialCameraModel) else 'none'
    rng = np.random.default_rng(seed)
    prior, prior_ns = None, None
    rows: List[tuple] = []
    tracker_time = frame_time = 0.0
    previous_fx = None
    for f in frames(sc, seed):
        index, found = lm.lookup(f.ids)
        points = lm.positions[index[found]]
        pixels = f.pixels[found]
        good = ~f.wrong_id[found]
        truth = f.truth.camera_position
        started = time.perf_counter()
        result = update(f, points, pixels)
        tracker_time += time.perf_counter() - started
        t_err2 = t_nees = np.nan
        if result is not None and result.accepted:
            d = result.camera_position - truth
            t_err2 = float(d @ d)
            t_nees = float(d @ np.linalg.solve(result.covariance[:3, :3], d))
        f_err2 = f_nees = np.nan
        started = time.perf_counter()
        estimate = None
        if len(points) >= 6:
            warm = prior if prior is not None and (
                f.stamp_ns - prior_ns) * 1e-9 <= FRAME_PRIOR_AGE_S else None
            try:
                estimate = solve_pose(points, pixels, prior=warm, image_size=sc.image_size,
                                      inlier_threshold_px=4.0, rng=rng,
                                      distortion=distortion)
            except LocalizationError:
                estimate = None
            if estimate is not None and not _frame_mode_gates(estimate):
                estimate = None
        frame_time += time.perf_counter() - started
        if estimate is not None:
            prior, prior_ns = estimate, f.stamp_ns
            d = estimate.camera_position - truth
            f_err2 = float(d @ d)
            f_nees = float(d @ np.linalg.solve(estimate.covariance[:3, :3], d))
        crb2 = np.nan
        if np.count_nonzero(good) >= 6:
            try:
                with np.errstate(invalid='ignore'):
                    crb2 = cramer_rao_bound(f.truth, points[good], sc.sigma_px,
                                            model).position_rms ** 2
            except np.linalg.LinAlgError:
                crb2 = np.nan  # singular Fisher information: no finite bound
        fx = f.truth.intrinsics.fx
        step = previous_fx is not None and abs(fx / previous_fx - 1.0) > 0.05
        previous_fx = fx
        released = bool(result is not None and result.internals_released)
        rows.append((t_err2, f_err2, crb2, t_nees, f_nees, float(step), float(released)))
    table = np.array(rows, dtype=float).reshape(-1, 7)
    keys = ('tracker_err2', 'frame_err2', 'crb2', 'tracker_nees', 'frame_nees', 'step',
            'released')
    out = {key: table[:, i] for i, key in enumerate(keys)}
    out['tracker_time_s'] = np.array(tracker_time)
    out['frame_time_s'] = np.array(frame_time)
    return out


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values))) if len(values) else float('nan')


def summarise(runs: List[Dict[str, np.ndarray]]) -> dict:
    """Return the figures of one scenario over its runs."""
    cat = {key: np.concatenate([np.atleast_1d(r[key]) for r in runs]) for key in runs[0]
           if runs[0][key].ndim}
    t, fm, crb = cat['tracker_err2'], cat['frame_err2'], cat['crb2']
    on_crb = np.isfinite(t) & np.isfinite(crb)
    both = np.isfinite(t) & np.isfinite(fm)
    frames_total = len(t)
    out = {
        'frames': int(frames_total),
        'tracker_accepted': int(np.count_nonzero(np.isfinite(t))),
        'frame_accepted': int(np.count_nonzero(np.isfinite(fm))),
        'tracker_rms_m': _rms(t[on_crb]),
        'crb_rms_m': _rms(crb[on_crb]),
        'tracker_over_crb': _rms(t[on_crb]) / _rms(crb[on_crb]),
        # Per-frame normalised: sqrt(mean(err^2 / crb^2)); not dominated by the few
        # near-degenerate frames whose bound is metres.
        'tracker_over_crb_per_frame': float(np.sqrt(np.mean(t[on_crb] / crb[on_crb]))),
        'frame_over_crb_per_frame': float(np.sqrt(np.mean(
            fm[np.isfinite(fm) & np.isfinite(crb)] / crb[np.isfinite(fm) & np.isfinite(crb)]))),
        'tracker_over_frame_per_frame': float(np.sqrt(np.mean(t[both] / fm[both]))),
        'frame_over_crb': _rms(fm[np.isfinite(fm) & np.isfinite(crb)])
        / _rms(crb[np.isfinite(fm) & np.isfinite(crb)]),
        'tracker_over_frame': _rms(t[both]) / _rms(fm[both]),
        'tracker_nees': float(np.nanmean(cat['tracker_nees'])),
        'tracker_nees_median': float(np.nanmedian(cat['tracker_nees'])),
        'frame_nees': float(np.nanmean(cat['frame_nees'])),
        'frame_nees_median': float(np.nanmedian(cat['frame_nees'])),
        'releases': int(np.sum(cat['released'])),
        'steps': int(np.sum(cat['step'])),
    }
    # Run-averaged NEES per time step against its 95 % band.
    length = min(len(r['tracker_nees']) for r in runs)
    stacked = np.array([r['tracker_nees'][:length] for r in runs])
    valid = np.all(np.isfinite(stacked), axis=0)
    k = len(runs)
    low, high = chi2.ppf(0.025, 3 * k) / k, chi2.ppf(0.975, 3 * k) / k
    averaged = stacked[:, valid].mean(axis=0)
    out['nees_band'] = [float(low), float(high)]
    out['nees_share_in_band'] = float(np.mean((averaged >= low) & (averaged <= high)))
    # Recovery after zoom steps.
    if out['steps']:
        ratios = []
        for offset in range(STEP_OFFSETS):
            err, bound = [], []
            for r in runs:
                for i in np.flatnonzero(r['step']):
                    j = i + offset
                    if j < len(r['step']) and np.isfinite(r['tracker_err2'][j]) and \
                            np.isfinite(r['crb2'][j]):
                        err.append(r['tracker_err2'][j])
                        bound.append(r['crb2'][j])
            ratios.append(_rms(np.array(err)) / _rms(np.array(bound)) if err else float('nan'))
        out['after_step_over_crb'] = ratios
    out['tracker_fps'] = frames_total / float(sum(r['tracker_time_s'] for r in runs))
    out['frame_fps'] = frames_total / float(sum(r['frame_time_s'] for r in runs))
    return out


def distortion_section(names, runs: int, duration: float, config: TrackerConfig) -> dict:
    """Run and print the distortion section: every TRACKERS kind on each scenario."""
    print(f'\n## Tracking with lens distortion ({runs} runs x {duration:g} s, 30 Hz)')
    print('trk/CRB: tracker RMS error / RMS single-frame CRB of the distorted model (the '
          "data's terms) [per-frame normalised]; frame: frame mode with distortion auto; "
          'target trk/CRB <= 0.6, NEES mean <= 5')
    print('| scenario | bound model | tracker | trk/CRB | frame/CRB | trk/frame | NEES trk '
          '| accepted trk/frame | fps trk |')
    print('|---|---|---|---|---|---|---|---|---|')
    out = {}
    for name in names:
        sc = scenario(name, duration)
        model = bound_model(sc)
        for kind in TRACKERS:
            s = summarise([run(sc, seed, config, kind) for seed in range(runs)])
            out[f'{name}/{kind}'] = s
            print(f"| {name} | {model.distortion} | {kind} | {s['tracker_over_crb']:.2f} "
                  f"[{s['tracker_over_crb_per_frame']:.2f}] | {s['frame_over_crb']:.2f} | "
                  f"{s['tracker_over_frame']:.2f} | {s['tracker_nees']:.2f} "
                  f"[{s['tracker_nees_median']:.2f}] | {s['tracker_accepted']}/"
                  f"{s['frame_accepted']} of {s['frames']} | {s['tracker_fps']:.0f} |",
                  flush=True)
    return out


def main(argv=None) -> int:
    """Run the benchmark, print the figures and write bench_out/tracking.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    # The wall scenarios have their own benchmark (bench.walls): no single-frame bound there.
    names = tuple(name for name in SCENARIOS if name not in WALL_SCENARIOS) + EXTRA
    parser.add_argument('--runs', type=int, default=3, help='runs (seeds) per scenario')
    parser.add_argument('--duration', type=float, default=20.0, help='seconds per run')
    parser.add_argument('--only', nargs='*', choices=names, default=list(names))
    parser.add_argument('--out', default='bench_out/tracking.json')
    args = parser.parse_args(argv)
    config = TrackerConfig()
    figures = {'runs': args.runs, 'duration_s': args.duration, 'scenarios': {}}
    print(f'## Tracking ({args.runs} runs x {args.duration:g} s per scenario, 30 Hz)')
    print('trk/CRB, frame/CRB: RMS error / RMS CRB [per-frame normalised sqrt(mean(e^2/crb^2))];'
          ' trk/frame: RMS ratio on the frames both accepted; NEES: mean [median] (3 = '
          'consistent); in band: time steps whose run-averaged NEES is inside its 95 % band')
    print('| scenario | trk/CRB | frame/CRB | trk/frame | NEES trk | NEES frame | in band '
          '| accepted trk/frame | fps trk/frame |')
    print('|---|---|---|---|---|---|---|---|---|')
    for name in [name for name in args.only if name not in DISTORTED]:
        sc = scenario(name, args.duration)
        runs = [run(sc, seed, config) for seed in range(args.runs)]
        s = summarise(runs)
        figures['scenarios'][name] = s
        print(f"| {name} | {s['tracker_over_crb']:.2f} [{s['tracker_over_crb_per_frame']:.2f}]"
              f" | {s['frame_over_crb']:.2f} [{s['frame_over_crb_per_frame']:.2f}] | "
              f"{s['tracker_over_frame']:.2f} | {s['tracker_nees']:.2f} "
              f"[{s['tracker_nees_median']:.2f}] | {s['frame_nees']:.3g} "
              f"[{s['frame_nees_median']:.2f}] | {100 * s['nees_share_in_band']:.0f} % | "
              f"{s['tracker_accepted']}/"
              f"{s['frame_accepted']} of {s['frames']} | {s['tracker_fps']:.0f}/"
              f"{s['frame_fps']:.0f} |")
    print('\nAfter a zoom step: tracker RMS error / RMS CRB at 0, 1, 2, ... frames after it')
    for name, s in figures['scenarios'].items():
        if 'after_step_over_crb' in s:
            ratios = ', '.join(f'{x:.2f}' for x in s['after_step_over_crb'])
            print(f"  {name}: {ratios} (steps {s['steps']}, releases {s['releases']})")
    distorted = [name for name in args.only if name in DISTORTED]
    if distorted:
        figures['distortion'] = distortion_section(distorted, args.runs, args.duration,
                                                   config)
    return write_figures(args.out, figures)


if __name__ == '__main__':
    raise SystemExit(main())
