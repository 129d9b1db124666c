"""
Distortion axis of the peers benchmark: pose with unknown internals AND lens distortion.

``python -m bench.distortion [--quick] [--scenes N]`` draws seeded scenes as issue 17 does
(4 x 4 x 2 m box, camera 3-6 m away, fx = fy = 800, principal point (330, 250), 640 x 480)
and distorts the pixels with

* ``none``; ``div-0.1`` / ``div-0.2``: the one-parameter division model on offsets from the
  principal point normalised by the half-diagonal (400 px), q_u = q_d / (1 + k |q_d|^2 / s0^2),
  k = -0.2 moves the corners by about 80 px;
* ``brown-0.15`` / ``brown-0.3``: plumb_bob k1 (normalised coordinates); ``brown+0.15``:
  a pincushion lens (what auto's barrel-sided test at small n costs there),

then Gaussian noise sigma. Rows (median camera-centre error in m, failure share = refused or
> 0.5 m off, median ms):

* ``uncal_none``: ``solve_pose`` free, distortion 'none' (today's model; the control);
* ``uncal_auto``, ``uncal_radial1``, ``uncal_radial2``: the same with distortion 'auto',
  'radial1', 'radial2';
* ``ml_truth``: the maximum-likelihood fit of the data's own model (fx, fy, u0, v0, its k)
  started from the truth (scipy least_squares; the floor the issue's targets refer to);
* ``calibrate_k1`` / ``calibrate_k1k2``: cv2.calibrateCamera on the one view, zero
  tangential, k1 (and k2) free, from the fixed initial K = diag(800, 800) at the image
  centre;
* ``colmap_simple_radial`` / ``colmap_radial``: pycolmap estimate_and_refine_absolute_pose
  with SIMPLE_RADIAL / RADIAL (principal point at the image centre, focal and k refined);
* ``poselib_1d``: PoseLib 2.0.5's 1-D radial pose (its RANSAC + refinement, centre at the
  image centre) + the linear upgrade of ``core.solvers.radial1d`` (no further refinement).

Ratios printed: auto's and radial1's median over ml_truth's (targets: <= 1.25 at n = 8,
<= 1.10 from n = 12, failure share <= ml_truth's + 1 point; undistorted data: auto <= 1.05 x
uncal_none); auto's over the best peer's (target < 1 from n = 12) and over the best
fixed-principal-point peer's (colmap_*, poselib_1d; target <= 0.8 from n = 20); speed of
radial1 / auto against the pinhole solve and calibrate_k1, every solver timed in turn on
each scene so that the load of a shared machine hits them alike (cold and warm, n = 30;
targets: cold <= 6 / 5 and warm <= 0.7 / 0.5 of the pinhole solve's); the published
CameraInfo (n = 30, sigma 0.5 px, Brown k1 = -0.3, radial1): cv2.undistortPoints with the
estimated K and D against the truly undistorted points, beside the same figure for the ML
fit started from the truth and after the homography between the two pinhole images; and
the tracker's CameraInfo (``tracker_camera_info``: the pipeline in tracking mode with
distortion 'auto' on the fixed-zoom ``distorted_fixed`` scenario, every published K and D
after the first second against the true undistortion; ratio to the 0.3 px bound).
``--paths``: per cell, the share of views on each lens auto chose (pinhole, division or
plumb_bob, radial1 / radial2) and, on those views, the median error of auto, the floor, the
pinhole fit and radial1 forced (a selection loss apart from a model one; also in the JSON).
Writes bench_out/distortion.json.
"""

import argparse
import json
import math
import os
from pathlib import Path
import time

import cv2
import numpy as np
from scipy.optimize import least_squares

from uncal_localizer import solve_pose
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.rotations import exp_so3
from uncal_localizer.core.solvers import radial1d
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SIZE = (640, 480)
CENTRE = np.array([0.5 * SIZE[0], 0.5 * SIZE[1]])
HALF_DIAGONAL = 0.5 * math.hypot(*SIZE)
TRUE_K = Intrinsics(800.0, 800.0, 330.0, 250.0)
CONFIG = SceneConfig(intrinsics=TRUE_K)
THRESHOLD_PX = 6.0
GROSS_M = 0.5
CAMERA_INFO_BOUND_PX = 0.3
# The tracker's CameraInfo is judged once its cold start has settled (1 s at 30 Hz).
TRACK_SETTLE_S = 1.0
DISTORTIONS = {'none': ('none', 0.0), 'div-0.1': ('division', -0.1),
               'div-0.2': ('division', -0.2), 'brown-0.15': ('brown', -0.15),
               'brown-0.3': ('brown', -0.3), 'brown+0.15': ('brown', 0.15)}
NS = (8, 12, 20, 30, 50)
SIGMAS = (0.5, 1.0, 2.0)
ROWS = ('uncal_none', 'uncal_auto', 'uncal_radial1', 'uncal_radial2', 'ml_truth',
        'calibrate_k1', 'calibrate_k1k2', 'colmap_simple_radial', 'colmap_radial',
        'poselib_1d')
PEERS = ('calibrate_k1', 'calibrate_k1k2', 'colmap_simple_radial', 'colmap_radial',
         'poselib_1d')
FIXED_PP_PEERS = ('colmap_simple_radial', 'colmap_radial', 'poselib_1d')


class Refused(Exception):
    """A peer gave no pose."""


def division_distort(q_u: np.ndarray, k: float) -> np.ndarray:
    """Return distorted offsets q_d with q_u = q_d / (1 + k |q_d|^2 / s0^2)."""
    ru = np.linalg.norm(q_u, axis=1) / HALF_DIAGONAL
    if k == 0.0:
        return q_u.copy()
    # k ru rd^2 - rd + ru = 0, the root that tends to ru as k -> 0.
    disc = np.sqrt(np.maximum(1.0 - 4.0 * k * ru * ru, 0.0))
    with np.errstate(divide='ignore', invalid='ignore'):
        rd = np.where(ru > 1e-12, (1.0 - disc) / (2.0 * k * ru), 0.0)
        scale = np.where(ru > 1e-12, rd / ru, 1.0)
    return q_u * scale[:, None]


def project_model(kind: str, points, rotation, translation, k: np.ndarray) -> np.ndarray:
    """Project with internals k = (fx, fy, u0, v0, c[, c2]) of the data's model."""
    cam = points @ rotation.T + translation
    ab = cam[:, :2] / cam[:, 2:3]
    if kind == 'brown':
        r2 = np.sum(ab * ab, axis=1)
        c2 = k[5] if len(k) > 5 else 0.0
        ab = ab * (1.0 + r2 * (k[4] + c2 * r2))[:, None]
        return ab * k[:2] + k[2:4]
    q = ab * k[:2]
    if kind == 'division':
        q = division_distort(q, k[4])
    return q + k[2:4]


def distorted_pixels(kind: str, coefficient: float, scene) -> np.ndarray:
    """Return the scene's noise-free pixels through the distortion."""
    truth = scene.truth
    k = np.array([*truth.intrinsics.as_array(), coefficient])
    return project_model(kind, scene.points_world, truth.rotation, truth.translation, k)


def ml_truth(kind: str, coefficient: float, points, pixels, truth: Candidate) -> np.ndarray:
    """Return the camera centre of the ML fit of the data's model started from the truth."""
    k0 = np.array([*truth.intrinsics.as_array(), coefficient])
    model = kind if kind != 'none' else 'brown'

    def residuals(x):
        rotation = exp_so3(x[:3]) @ truth.rotation
        return (project_model(model, points, rotation, x[3:6], x[6:]) - pixels).ravel()

    x0 = np.concatenate((np.zeros(3), truth.translation, k0))
    fit = least_squares(residuals, x0, method='lm', x_scale='jac')
    rotation = exp_so3(fit.x[:3]) @ truth.rotation
    return -rotation.T @ fit.x[3:6]


def _uncal(distortion):
    def solve(points, pixels, seed, prior=None):
        est = solve_pose(points, pixels, image_size=SIZE, inlier_threshold_px=THRESHOLD_PX,
                         rng=seed, distortion=distortion, prior=prior)
        return est.camera_position, est
    return solve


def _calibrate(terms: int):
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
             | (cv2.CALIB_FIX_K2 if terms == 1 else 0))
    guess = np.array([[800.0, 0.0, CENTRE[0]], [0.0, 800.0, CENTRE[1]], [0.0, 0.0, 1.0]])

    def solve(points, pixels, seed, prior=None):
        try:
            _, _, _, rvecs, tvecs = cv2.calibrateCamera(
                [points.astype(np.float32)], [pixels.astype(np.float32)], SIZE, guess.copy(),
                np.zeros(5), flags=flags)
        except cv2.error as error:
            raise Refused(str(error)[-60:]) from None
        rotation = cv2.Rodrigues(rvecs[0])[0]
        return -rotation.T @ np.asarray(tvecs[0]).ravel(), None
    return solve


def _colmap(model: str):
    def solve(points, pixels, seed, prior=None):
        import pycolmap
        params = [800.0, CENTRE[0], CENTRE[1], 0.0] + ([0.0] if model == 'RADIAL' else [])
        camera = pycolmap.Camera(model=model, width=SIZE[0], height=SIZE[1], params=params)
        estimation = pycolmap.AbsolutePoseEstimationOptions()
        estimation.estimate_focal_length = True
        estimation.ransac.max_error = THRESHOLD_PX
        estimation.ransac.random_seed = seed
        refinement = pycolmap.AbsolutePoseRefinementOptions()
        refinement.refine_focal_length = True
        refinement.refine_extra_params = True
        result = pycolmap.estimate_and_refine_absolute_pose(pixels, points, camera,
                                                            estimation, refinement)
        if result is None:
            raise Refused('pycolmap returned no pose')
        pose = result['cam_from_world']
        rotation = pose.rotation.matrix()
        return -rotation.T @ np.asarray(pose.translation).ravel(), None
    return solve


def _poselib(points, pixels, seed, prior=None):
    import poselib
    offsets = pixels - CENTRE
    pose, _ = poselib.estimate_1D_radial_absolute_pose(
        offsets, points, {'max_reproj_error': THRESHOLD_PX, 'seed': seed})
    p12 = np.column_stack((pose.R[:2], pose.t[:2]))
    found = radial1d.upgrade(points, offsets, p12, tuple(CENTRE), True, 1, HALF_DIAGONAL)
    if not found:
        raise Refused('upgrade found no camera')
    return found[0].camera_position, None


SOLVERS = {'uncal_none': _uncal('none'), 'uncal_auto': _uncal('auto'),
           'uncal_radial1': _uncal('radial1'), 'uncal_radial2': _uncal('radial2'),
           'calibrate_k1': _calibrate(1), 'calibrate_k1k2': _calibrate(2),
           'colmap_simple_radial': _colmap('SIMPLE_RADIAL'), 'colmap_radial': _colmap('RADIAL'),
           'poselib_1d': _poselib}


def available() -> dict:
    """Return {row: '' or why it cannot run}."""
    status = dict.fromkeys(ROWS, '')
    for row, module in (('colmap_simple_radial', 'pycolmap'), ('colmap_radial', 'pycolmap'),
                        ('poselib_1d', 'poselib')):
        try:
            __import__(module)
        except ImportError:
            status[row] = f'{module} not installed (pip install -r bench/requirements.txt)'
    return status


def run_cell(name: str, n: int, sigma: float, scenes: int, seed: int, rows) -> dict:
    """Return {row: {median_m, fail, ms}} over ``scenes`` seeded scenes."""
    kind, coefficient = DISTORTIONS[name]
    rng = np.random.default_rng([seed, n, int(1000 * sigma), list(DISTORTIONS).index(name)])
    errors = {row: [] for row in rows}
    times = {row: [] for row in rows}
    paths = []
    for index in range(scenes):
        scene = random_scene(rng, n, CONFIG)
        clean = distorted_pixels(kind, coefficient, scene)
        pixels = clean + sigma * rng.standard_normal(clean.shape)
        centre = scene.truth.camera_position
        for row in rows:
            started = time.perf_counter()
            try:
                if row == 'ml_truth':
                    position = ml_truth(kind, coefficient, scene.points_world, pixels,
                                        scene.truth)
                else:
                    position, est = SOLVERS[row](scene.points_world, pixels, index)
                    if row == 'uncal_auto':
                        paths.append(auto_path(est))
                error = float(np.linalg.norm(position - centre))
            except Exception:  # noqa: B902 - a refusal or a peer's failure counts as failed
                error = math.inf
                if row == 'uncal_auto':
                    paths.append('refused')
            times[row].append(time.perf_counter() - started)
            errors[row].append(error if math.isfinite(error) else math.inf)
    out = {}
    for row in rows:
        e = np.array(errors[row])
        out[row] = {'median_m': float(np.median(e)), 'fail': float(np.mean(e > GROSS_M)),
                    'ms': 1000.0 * float(np.median(times[row]))}
    if 'uncal_auto' in rows:
        out['uncal_auto']['paths'] = path_figures(paths, errors)
    return out


def auto_path(estimate) -> str:
    """Return the lens ``auto`` chose for a view: 'pinhole' or '<solved in> <model>'."""
    if estimate.distortion is None:
        return 'pinhole'
    return f"{estimate.distortion.solved_in or 'plumb_bob'} {estimate.distortion.model}"


def path_figures(paths, errors: dict) -> dict:
    """
    Return, per lens ``auto`` chose, its share of the views and the rows' median errors there.

    On the views of each path: auto's, the ML floor's, the pinhole fit's (uncal_none) and
    forced radial1's median camera-centre error, where those rows ran, so a selection loss
    (the pinhole kept where radial1 is better) shows apart from a model one.
    """
    chosen = np.array(paths)
    out = {}
    for path in sorted(set(paths)):
        views = chosen == path
        figures = {'share': float(np.mean(views))}
        for row in ('uncal_auto', 'ml_truth', 'uncal_none', 'uncal_radial1'):
            if row in errors:
                figures[f'{row}_median_m'] = float(np.median(np.array(errors[row])[views]))
        out[path] = figures
    return out


def speed(seed: int, repeats: int) -> dict:
    """
    Return median cold and warm times (ms, n = 30, brown k1 = -0.15, sigma 1) per solver.

    Every solver runs in turn on each scene (cold, then warm from its own cold fit), so a
    shared machine's load changes the ratios less than timing one solver after another.
    """
    rng = np.random.default_rng(seed)
    solvers = {row: _uncal(row) for row in ('none', 'radial1', 'auto')}
    calibrate = _calibrate(1)
    cold = {row: [] for row in (*solvers, 'calibrate_k1')}
    warm = {row: [] for row in solvers}
    for index in range(repeats):
        scene = random_scene(rng, 30, CONFIG)
        clean = distorted_pixels('brown', -0.15, scene)
        first = clean + rng.standard_normal(clean.shape)
        second = clean + rng.standard_normal(clean.shape)
        for row, solve in solvers.items():
            started = time.perf_counter()
            _, est = solve(scene.points_world, first, index)
            cold[row].append(time.perf_counter() - started)
            started = time.perf_counter()
            solve(scene.points_world, second, index, prior=est)
            warm[row].append(time.perf_counter() - started)
        started = time.perf_counter()
        calibrate(scene.points_world, first, index)
        cold['calibrate_k1'].append(time.perf_counter() - started)
    out = {row: {'cold_ms': 1000 * float(np.median(cold[row])),
                 'warm_ms': 1000 * float(np.median(warm[row]))} for row in solvers}
    out['calibrate_k1'] = {'cold_ms': 1000 * float(np.median(cold['calibrate_k1']))}
    return out


def _undistorted(pixels: np.ndarray, intrinsics) -> np.ndarray:
    """Return cv2.undistortPoints of pixels with K and plumb_bob D, into P = K."""
    return cv2.undistortPoints(pixels.reshape(-1, 1, 2).astype(np.float64), intrinsics.matrix,
                               np.array(intrinsics.plumb_bob), P=intrinsics.matrix).reshape(-1, 2)


def camera_info(seed: int, scenes: int) -> dict:
    """
    Return median RMS [px] of the published undistortion against the truly undistorted points.

    Brown k1 = -0.3, n = 30, sigma 0.5 px, radial1: ``published`` (the estimate's K and D,
    each point set into its own pinhole image, P = K), ``ml_truth`` (the same for the ML
    fit started from the truth: the floor) and ``homography`` (the published points after
    the best homography onto the true ones: what is left once the two pinhole images'
    different K is taken out, i.e. how far from a pinhole image the rectification is).
    """
    from uncal_localizer.core.cameras import make_camera_model
    from uncal_localizer.core.cameras.radial import make_radial_model, RadialIntrinsics
    from uncal_localizer.core.refine import refine
    rng = np.random.default_rng([seed, 30, 500])
    model = make_radial_model(make_camera_model('free', image_size=SIZE), 'radial1')
    truth_k = RadialIntrinsics(*TRUE_K.as_array(), -0.3, 0.0)
    figures = {'published': [], 'ml_truth': [], 'homography': []}
    rms = _rms

    for index in range(scenes):
        scene = random_scene(rng, 30, CONFIG)
        clean = distorted_pixels('brown', -0.3, scene)
        pixels = clean + 0.5 * rng.standard_normal(clean.shape)
        _, est = _uncal('radial1')(scene.points_world, pixels, index)
        start = Candidate(scene.truth.rotation, scene.truth.translation, truth_k)
        ml = refine(scene.points_world, pixels, start, model, robust_loss='linear')
        true = _undistorted(pixels, truth_k)
        published = _undistorted(pixels, est.intrinsics)
        figures['published'].append(rms(published, true))
        figures['ml_truth'].append(rms(_undistorted(pixels, ml.candidate.intrinsics), true))
        homography, _ = cv2.findHomography(published, true, 0)
        mapped = cv2.perspectiveTransform(published.reshape(-1, 1, 2), homography)
        figures['homography'].append(rms(mapped.reshape(-1, 2), true))
    return {key: float(np.median(values)) for key, values in figures.items()}


def tracker_camera_info(seed: int, duration_s: float, settle_s: float = TRACK_SETTLE_S,
                        scenario: str = 'distorted_fixed') -> dict:
    """
    Return the tracker's CameraInfo figures: undistortion RMS [px] and what is left in K, D.

    The pipeline in tracking mode with distortion 'auto' (its cold start selects the
    distortion, the RadialTracker carries k1, k2 in its state) runs ``scenario`` (fixed
    zoom, Brown k1 = -0.25, k2 = 0.05, sigma 0.5 px, the room's 20-26 landmarks a frame);
    on every frame it publishes after ``settle_s`` s, the detections are undistorted with
    the published K and D (camera_info's, P = K) and with the true ones, as in
    ``camera_info``. Figures are medians over those frames (``rms_p90``: their 90th
    percentile; ``homography``: the RMS left after the best homography between the two;
    ``d_*``: median absolute error of fx, fy, u0, v0 [px] and k1, k2).
    """
    from uncal_localizer.detections.frame import DetectionFrame
    from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
    from uncal_localizer.simulation.scenarios import build
    sc = build(scenario, duration_s)
    pipeline = LocalizerPipeline(sc.landmark_map, PipelineConfig(
        image_size=sc.image_size, distortion='auto', seed=seed, mode='tracking'))
    rows = []
    for index, frame in enumerate(sc.frames(seed)):
        result = pipeline.process(DetectionFrame(frame.stamp_ns, 'camera', frame.ids,
                                                 frame.pixels))
        if not result.accepted or index / sc.rate_hz < settle_s:
            continue
        k, truth = result.estimate.intrinsics, frame.truth.intrinsics
        published = cv2.undistortPoints(
            frame.pixels.reshape(-1, 1, 2).astype(np.float64), k.matrix,
            np.array(result.distortion or (0.0,) * 5, dtype=float), P=k.matrix).reshape(-1, 2)
        true = _undistorted(frame.pixels, truth)
        homography, _ = cv2.findHomography(published, true, 0)
        mapped = cv2.perspectiveTransform(published.reshape(-1, 1, 2), homography)
        d = tuple(result.distortion[:2]) if result.distortion else (0.0, 0.0)
        rows.append((_rms(published, true), _rms(mapped.reshape(-1, 2), true), len(frame.ids),
                     *np.abs(np.subtract(k.as_array(), truth.as_array())),
                     abs(d[0] - truth.k1), abs(d[1] - truth.k2)))
    if not rows:
        return {'frames': 0}
    table = np.array(rows)
    out = {'frames': len(rows), 'rms': float(np.median(table[:, 0])),
           'rms_p90': float(np.percentile(table[:, 0], 90)),
           'homography': float(np.median(table[:, 1])), 'n': float(np.median(table[:, 2]))}
    for column, name in enumerate(('fx', 'fy', 'u0', 'v0', 'k1', 'k2'), start=3):
        out[f'd_{name}'] = float(np.median(table[:, column]))
    return out


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def peer_ratios(cell: dict, rows) -> tuple:
    """Return auto's median over the best peer's and over the best fixed-pp peer's (NaN: none)."""
    def best(names):
        values = [cell[name]['median_m'] for name in names if name in rows]
        return min(values) if values else math.nan
    auto = cell['uncal_auto']['median_m']
    return auto / best(PEERS), auto / best(FIXED_PP_PEERS)


def verdicts(name: str, n: int, cell: dict, rows) -> list:
    """Return the issue-17 targets this cell misses (short texts)."""
    missed = []
    ml = cell['ml_truth']
    auto = cell['uncal_auto']
    if name == 'none':
        if auto['median_m'] > 1.05 * cell['uncal_none']['median_m']:
            missed.append('auto > 1.05 x none')
        return missed
    bound = 1.25 if n < 12 else 1.10
    if auto['median_m'] > bound * ml['median_m']:
        missed.append(f'auto > {bound:g} x ml')
    if auto['fail'] > ml['fail'] + 0.01 + 1e-9:
        missed.append('auto fails > ml + 1 pt')
    peer, fixed = peer_ratios(cell, rows)
    if n >= 12 and not peer < 1.0:
        missed.append('auto >= best peer')
    if n >= 20 and not fixed <= 0.8:
        missed.append('auto > 0.8 x fixed-pp peer')
    return missed


def cells(quick: bool, full: bool, only_ns=None) -> list:
    """Return the (distortion, n, sigma) cells to run (``full``: every n of NS)."""
    ns = NS if full else (8, 12, 30, 50)
    if only_ns:
        return [(name, n, 1.0) for name in DISTORTIONS for n in only_ns]
    out = [(name, n, 1.0) for name in DISTORTIONS for n in ns]
    out += [(name, 30, sigma) for name in ('div-0.2',) for sigma in SIGMAS if sigma != 1.0]
    if quick:
        out = [(name, n, 1.0) for name in ('none', 'div-0.2', 'brown-0.3') for n in (8, 12, 30)]
    return out


def print_paths(results) -> None:
    """Print, per cell, the share of views on each of auto's paths and the errors there."""
    print('\nWhat auto chose (share of the views; median error [m] there of auto, the ML '
          'floor, the pinhole fit, radial1 forced):\n')
    print('| distortion | n | sigma | path | share | auto | ml | none | radial1 |')
    print('|---|---|---|---|---|---|---|---|---|')
    for result in results:
        for path, f in result['rows']['uncal_auto']['paths'].items():
            values = ' | '.join(f"{f[f'{row}_median_m']:.4f}" if f'{row}_median_m' in f else '-'
                                for row in ('uncal_auto', 'ml_truth', 'uncal_none',
                                            'uncal_radial1'))
            print(f"| {result['distortion']} | {result['n']} | {result['sigma']:g} | {path} | "
                  f"{f['share']:.2f} | {values} |")


def main(argv=None) -> int:
    """Run the distortion cells and the speed check; print a markdown section."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--scenes', type=int, default=None)
    parser.add_argument('--seed', type=int, default=17)
    parser.add_argument('--full', action='store_true', help='every n of NS, 100 scenes')
    parser.add_argument('--ns', type=lambda text: [int(v) for v in text.split(',')],
                        default=None, help='only these n (comma-separated), sigma 1 px')
    parser.add_argument('--paths', action='store_true',
                        help="per cell, the lens auto chose and the rows' errors on each")
    parser.add_argument('--speed-only', action='store_true',
                        help='only the speed check (and CameraInfo), no accuracy cells')
    args = parser.parse_args(argv)
    scenes = args.scenes or (30 if args.quick else (100 if args.full else 50))
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    status = available()
    rows = [row for row in ROWS if not status[row]]
    print('## Distortion (issue 17): median camera-centre error [m] (failure share)\n')
    print(f'{scenes} scenes a cell; fx = fy = 800, principal point (330, 250); '
          f'failure = refused or > {GROSS_M} m. One core; the machine may be shared.')
    for row, why in status.items():
        if why:
            print(f'- {row}: skipped, {why}')
    results = []
    header = ('| distortion | n | sigma | ' + ' | '.join(rows)
              + ' | auto / ml | radial1 / ml | auto / best peer | auto / best fixed-pp | missed |')
    print('\n' + header)
    print('|' + '---|' * (header.count('|') - 1))
    for name, n, sigma in ([] if args.speed_only else cells(args.quick, args.full, args.ns)):
        cell = run_cell(name, n, sigma, scenes, args.seed, rows)
        results.append({'distortion': name, 'n': n, 'sigma': sigma, 'rows': cell})
        ml = cell['ml_truth']['median_m']
        text = ' | '.join(f"{cell[row]['median_m']:.4f} ({cell[row]['fail']:.2f})"
                          for row in rows)
        peer, fixed = peer_ratios(cell, rows)
        missed = verdicts(name, n, cell, rows)
        results[-1]['missed'] = missed
        print(f'| {name} | {n} | {sigma:g} | {text} | '
              f"{cell['uncal_auto']['median_m'] / ml:.2f} | "
              f"{cell['uncal_radial1']['median_m'] / ml:.2f} | {peer:.2f} | {fixed:.2f} | "
              f"{', '.join(missed) or '-'} |", flush=True)
    print(f"\nCells missing a target: {sum(bool(r['missed']) for r in results)} of "
          f'{len(results)}')
    if args.paths and results:
        print_paths(results)
    timing = speed(args.seed, 15 if args.quick else (200 if args.speed_only else 60))
    print('\nSpeed at n = 30 (brown k1 = -0.15, sigma 1 px; median ms, one core; ratios are '
          'what counts on a shared machine):\n')
    print('| solve | cold ms | warm ms | cold / pinhole cold (target 1.2) | warm / pinhole warm '
          '(target 1.4) | cold / calibrate_k1 |')
    print('|---|---|---|---|---|---|')
    base = timing['none']
    for row in ('none', 'radial1', 'auto'):
        t = timing[row]
        print(f"| {row} | {t['cold_ms']:.2f} | {t['warm_ms']:.2f} | "
              f"{t['cold_ms'] / base['cold_ms']:.2f} | {t['warm_ms'] / base['warm_ms']:.2f} | "
              f"{t['cold_ms'] / timing['calibrate_k1']['cold_ms']:.2f} |")
    out = Path('bench_out')
    out.mkdir(exist_ok=True)
    info = camera_info(args.seed, 10 if args.quick else 20)
    print('\nCameraInfo (n = 30, sigma 0.5 px, Brown k1 = -0.3, radial1; median RMS px of '
          'cv2.undistortPoints with the K and D against the truly undistorted points; '
          'target <= 0.3):\n')
    print(f"- one view, published K, D: {info['published']:.2f} px "
          f"({info['published'] / CAMERA_INFO_BOUND_PX:.2f} x the bound); the ML fit "
          f"started from the truth: {info['ml_truth']:.2f} px (the floor); published after "
          f"the homography between the two pinhole images: {info['homography']:.2f} px")
    tracked = tracker_camera_info(args.seed, 5.0 if args.quick else 20.0)
    if tracked['frames']:
        print(f'- tracker (pipeline, tracking mode, distortion auto; distorted_fixed: Brown '
              f"k1 = -0.25, k2 = 0.05, sigma 0.5 px, median n = {tracked['n']:.0f}; "
              f"{tracked['frames']} frames after {TRACK_SETTLE_S:g} s): published K, D "
              f"{tracked['rms']:.2f} px ({tracked['rms'] / CAMERA_INFO_BOUND_PX:.2f} x the "
              f"{CAMERA_INFO_BOUND_PX:g} px bound; p90 {tracked['rms_p90']:.2f} px), after "
              f"the homography {tracked['homography']:.2f} px; median |error| fx "
              f"{tracked['d_fx']:.2f}, fy {tracked['d_fy']:.2f}, u0 {tracked['d_u0']:.2f}, "
              f"v0 {tracked['d_v0']:.2f} px, k1 {tracked['d_k1']:.4f}, k2 "
              f"{tracked['d_k2']:.4f}")
    else:
        print('- tracker: no frame published')
    (out / 'distortion.json').write_text(json.dumps(
        {'scenes': scenes, 'cells': results, 'speed': timing, 'camera_info': info,
         'tracker_camera_info': tracked}, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
