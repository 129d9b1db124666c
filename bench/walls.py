"""
Wall benchmark: landmarks on one wall (or two at a corner) with an uncalibrated camera.

For every wall scenario (uncal_localizer.simulation.walls: principal point 16-35 px off
the centre, aspect 1.00-1.02, zoom 500-800 px, sigma 0.5-1 px, 20 s at 30 Hz) and run
(seed), the same frames go through the localizer pipeline (its gates included) in three
configurations, all tracking mode with the image size given:

* ``default``: model free, every other setting at its default (the internals prior is
  the image centre and square pixels with their default spreads);
* ``focal``: model focal (principal point at the image centre, square pixels: wrong here);
* ``oracle``: the same tracker given the true principal point and aspect (prior spreads
  0.01 px and 1e-5, no drift), the reference for the accuracy ratio.

Figures over the frames after the first 3 s (targets of issue 16 in brackets):
availability (published poses / frames, >= 95 %), median camera-centre error and its ratio
to the oracle's (<= 1.5), NEES of the camera centre (3 dof) mean (<= 5) and the share of
published poses with NEES > 16.3, the 99.9 % point of chi2_3 (<= 1 %).

Run: ``.venv/bin/python -m bench.walls [--runs 2] [--duration 20] [--only NAME ...]``.
Writes bench_out/walls.json.
"""

import argparse
from dataclasses import replace
from typing import Dict, List

from bench.figures import write_figures
import numpy as np
from scipy.stats import chi2

from uncal_localizer.core.tracking import TrackerConfig
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.pipeline import _tracker_config, LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.scenarios import build, Scenario
from uncal_localizer.simulation.walls import WALL_SCENARIOS

CONFIGS = ('default', 'focal', 'oracle')
SETTLE_S = 3.0
NEES_LIMIT = float(chi2.ppf(0.999, 3))  # 16.27


def pipeline(sc: Scenario, name: str, seed: int) -> LocalizerPipeline:
    """Return the localizer pipeline of configuration ``name`` for the scenario."""
    base = PipelineConfig(image_size=sc.image_size, seed=seed)
    if name == 'default':
        return LocalizerPipeline(sc.landmark_map, base)
    if name == 'focal':
        return LocalizerPipeline(sc.landmark_map, replace(base, model='focal'))
    truth = sc.intrinsics_at(0.0)
    config = replace(base, principal_point=(truth.u0, truth.v0), principal_point_std_px=0.01,
                     aspect=truth.fx / truth.fy, aspect_std=1e-5)
    oracle: TrackerConfig = replace(_tracker_config(config), principal_point_noise_px=0.0,
                                    aspect_noise=0.0,
                                    initial_principal_point_rate_std_px=1e-6)
    return LocalizerPipeline(sc.landmark_map, config, tracker_config=oracle)


def run(sc: Scenario, name: str, seed: int) -> Dict[str, np.ndarray]:
    """Return per-frame (after SETTLE_S) published flag, error (m) and NEES of one run."""
    localizer = pipeline(sc, name, seed)
    published, errors, nees = [], [], []
    start = None
    for f in sc.frames(seed):
        start = f.stamp_ns if start is None else start
        result = localizer.process(DetectionFrame(f.stamp_ns, 'camera', f.ids, f.pixels))
        if (f.stamp_ns - start) * 1e-9 < SETTLE_S:
            continue
        published.append(result.accepted)
        if result.accepted:
            d = result.estimate.camera_position - f.truth.camera_position
            errors.append(float(np.linalg.norm(d)))
            nees.append(float(d @ np.linalg.solve(result.estimate.covariance[:3, :3], d)))
    return {'published': np.array(published, bool), 'errors': np.array(errors),
            'nees': np.array(nees)}


def summarise(runs: List[Dict[str, np.ndarray]]) -> dict:
    """Return the figures of one configuration over its runs."""
    published = np.concatenate([r['published'] for r in runs])
    errors = np.concatenate([r['errors'] for r in runs])
    nees = np.concatenate([r['nees'] for r in runs])
    empty = not len(errors)
    return {'frames': int(len(published)), 'published': int(np.count_nonzero(published)),
            'availability': float(np.mean(published)) if len(published) else 0.0,
            'median_error_m': float('nan') if empty else float(np.median(errors)),
            'p95_error_m': float('nan') if empty else float(np.percentile(errors, 95)),
            'nees_mean': float('nan') if empty else float(np.mean(nees)),
            'nees_above_limit': float('nan') if empty else float(np.mean(nees > NEES_LIMIT))}


def main(argv=None) -> int:
    """Run the benchmark, print the wall table and write bench_out/walls.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--runs', type=int, default=2, help='runs (seeds) per scenario')
    parser.add_argument('--duration', type=float, default=20.0, help='seconds per run')
    parser.add_argument('--only', nargs='*', choices=tuple(WALL_SCENARIOS),
                        default=list(WALL_SCENARIOS))
    parser.add_argument('--out', default='bench_out/walls.json')
    args = parser.parse_args(argv)
    figures = {'runs': args.runs, 'duration_s': args.duration, 'settle_s': SETTLE_S,
               'nees_limit': NEES_LIMIT, 'scenarios': {}}
    print(f'## Walls ({args.runs} runs x {args.duration:g} s per scenario, 30 Hz; figures '
          f'after the first {SETTLE_S:g} s)')
    print('default: model free, tracking, image size given; focal: model focal; oracle: the '
          'same tracker given the true principal point and aspect. Targets: availability '
          ">= 95 %, median error <= 1.5 x the oracle's, NEES mean <= 5, NEES > 16.3 on "
          '<= 1 % of published poses')
    print('| scenario | config | availability | median error | / oracle | p95 error | '
          'NEES mean | NEES > 16.3 |')
    print('|---|---|---|---|---|---|---|---|')
    for scenario_name in args.only:
        sc = build(scenario_name, args.duration)
        results = {name: summarise([run(sc, name, seed) for seed in range(args.runs)])
                   for name in CONFIGS}
        oracle = results['oracle']['median_error_m']
        for name, s in results.items():
            s['over_oracle'] = s['median_error_m'] / oracle if oracle > 0 else float('nan')
            print(f"| {scenario_name} | {name} | {100 * s['availability']:.1f} % | "
                  f"{100 * s['median_error_m']:.2f} cm | {s['over_oracle']:.2f} | "
                  f"{100 * s['p95_error_m']:.2f} cm | {s['nees_mean']:.2f} | "
                  f"{100 * s['nees_above_limit']:.2f} % |")
        figures['scenarios'][scenario_name] = results
    return write_figures(args.out, figures)


if __name__ == '__main__':
    raise SystemExit(main())
