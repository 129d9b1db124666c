"""
Peers benchmark: accuracy against the free and calibrated Cramér-Rao bounds, and speed.

``python -m bench.peers [--quick] [--scenes N] [--tracking-scenes K]`` runs, on identical
seeded scenes (the standard setting of ``core.synthetic``: 4 x 4 x 2 m box, camera 3-6 m
away, fx 800, fy 780, u0 330, v0 250, 640 x 480), every solver in ``PEERS`` and the two
``SEQUENCE_ROWS``:

* ``uncal``: this package, ``solve_pose`` free model, frame mode (cold, LO-RANSAC);
* ``uncal_focal``: this package, focal model (principal point = image centre);
* ``ratio``: the paper-literal invariant-ratio solver (``method='ratio'``);
* ``pnp_true``: OpenCV SQPnP + LM with the TRUE intrinsics (the calibrated floor);
* ``pnp_stale``: the same with stale intrinsics (focal +20 %, principal point 15 px off);
* ``calibrate``: cv2.calibrateCamera on one view (free model, zero skew, no distortion,
  intrinsic guess f = image diagonal, principal point = image centre);
* ``poselib``: PoseLib p4pf in a seeded MSAC loop + PoseLib pose refinement (PoseLib 2.0.5's
  Python API has no focal refinement: the focal is that of the best 4-point sample);
* ``colmap``: pycolmap estimate_and_refine_absolute_pose with focal estimation and
  refine_focal_length (SIMPLE_PINHOLE, principal point = image centre);
* ``uncal_tracking``: this package in TRACKING mode (``LocalizerPipeline`` mode 'tracking',
  free model, the Tracker) over a 30-frame sequence (30 Hz) that ends at the scene;
* ``uncal_pipeline``: frame mode through the same ``LocalizerPipeline`` and gates, cold,
  on that sequence's last frame (so tracking / frame is measured on identical frames).

Tracking sequences (the first K scenes of every cell; by default a tenth of the scenes: a
sequence is 30 pipeline frames, a dozen of them with a cold solve). The last frame IS the
scene (same landmarks, same noisy pixels and wrong ids as the single-view peers), so both
rows are normalised by the same single-frame free and calibrated CRBs. Before it, the
camera moved at a constant 0.3 m/s in a random direction, turning to keep a fixed point of
the last optical axis (at the landmarks' median depth) at the principal point (so it turns
at up to ~0.1 rad/s), and zoomed at a constant +5 %/s (fx and fy scale, principal point
fixed): 0.29 m, up to ~5 degrees and 5 % over the sequence. That is the Tracker's own
motion model (constant velocity and zoom rate), the regime it is built for: a best case.
Up to 20 directions are drawn until all n landmarks stay in front and inside the image on
every frame (else the best one; each frame then has the landmarks in view). Every frame
has fresh noise sigma, and in ``outliers`` 30 % of the ids in view are wrong. The pipeline
keeps its defaults (min_inliers 6, position std <= 1 m, aspect and principal-point gates)
except the inlier threshold (6 px, as every peer) and max_rms_px = 2.5 px x max(1, sigma /
1 px); no per-landmark sigmas are given (the Tracker estimates the noise). For these two
rows a failure also includes "not published" (refused by a gate).

Layouts: ``box`` (n x sigma grid), ``thin`` (box 2 cm thick), ``planar`` (0 cm) and
``outliers`` (box, 30 % wrong ids). Errors: camera centre (m) and rotation angle (rad).
A failure is a refusal or an error > 10x the reference bound (the free CRB; the calibrated
one where the free CRB is infinite, i.e. planar). RMS figures are over the non-failed
scenes; medians over every solved scene. ``pos_rms_over_frame`` of ``uncal_tracking``
is its RMS position error / that of ``uncal_pipeline`` over the scenes neither failed.
Writes bench_out/peers.json.
"""

import argparse
from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
import time

import cv2
import numpy as np

from uncal_localizer import solve_pose
from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.rotations import exp_so3
from uncal_localizer.core.synthetic import random_scene, Scene, SceneConfig, visible
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig

SIZE = (640, 480)
CENTRE = (0.5 * SIZE[0], 0.5 * SIZE[1])
GUESS_F = math.hypot(*SIZE)
THRESHOLD_PX = 6.0
GROSS = 10.0
NS = (5, 6, 8, 12, 20, 30, 50)
SIGMAS = (0.25, 0.5, 1.0, 2.0)
OUTLIER_NS = (8, 12, 20, 30, 50)
OUTLIER_SHARE = 0.3
LAYOUTS = {
    'box': SceneConfig(),
    'thin': SceneConfig(box_min=(-2.0, -2.0, 0.99), box_max=(2.0, 2.0, 1.01)),
    'planar': SceneConfig(box_min=(-2.0, -2.0, 1.0), box_max=(2.0, 2.0, 1.0)),
}
PEERS = ('uncal', 'uncal_focal', 'ratio', 'pnp_true', 'pnp_stale', 'calibrate', 'poselib',
         'colmap')
SEQUENCE_ROWS = ('uncal_tracking', 'uncal_pipeline')
SEQ_FRAMES = 30
SEQ_RATE_HZ = 30.0
SEQ_SPEED_M_S = 0.3
SEQ_ZOOM_PER_S = 0.05
SEQ_TRIES = 20
SEQ_START_NS = 1_000_000_000
LABELS = {
    'uncal': 'uncal_localizer free (this package)',
    'uncal_focal': 'uncal_localizer focal',
    'ratio': 'paper ratio solver',
    'pnp_true': 'cv2 SQPnP+LM, true K',
    'pnp_stale': 'cv2 SQPnP+LM, stale K',
    'calibrate': 'cv2.calibrateCamera 1 view',
    'poselib': 'PoseLib p4pf',
    'colmap': 'pycolmap focal',
    'uncal_tracking': 'uncal_localizer TRACKING mode (LocalizerPipeline; last of 30 frames)',
    'uncal_pipeline': 'uncal_localizer frame mode via LocalizerPipeline gates (same frame)',
}
CALIB_FLAGS = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1
               | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)


class Refused(Exception):
    """A peer returned no pose (its own refusal or an exception)."""


@dataclass(frozen=True)
class Context:
    """What a peer may know about a scene besides points and pixels."""

    truth: Intrinsics
    seed: int
    robust: bool


def stale(k: Intrinsics) -> Intrinsics:
    """Return what a zoom does to a calibration: focal +20 %, principal point 15 px off."""
    return Intrinsics(1.2 * k.fx, 1.2 * k.fy, k.u0 + 15.0, k.v0)


def _uncal(points, pixels, ctx, prior=None):
    est = solve_pose(points, pixels, image_size=SIZE, rng=ctx.seed, prior=prior)
    return est.rotation, est.translation, est


def _uncal_focal(points, pixels, ctx, prior=None):
    est = solve_pose(points, pixels, model='focal', image_size=SIZE, rng=ctx.seed,
                     prior=prior)
    return est.rotation, est.translation, est


def _ratio(points, pixels, ctx, prior=None):
    est = solve_pose(points, pixels, method='ratio', image_size=SIZE, prior=prior)
    return est.rotation, est.translation, est


def _rodrigues(rvec):
    return cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0]


def _pnp(points, pixels, k: Intrinsics, ctx, prior=None):
    matrix = k.matrix
    pts = np.ascontiguousarray(points, dtype=np.float64)
    pix = np.ascontiguousarray(pixels, dtype=np.float64)
    if prior is not None:
        rvec = cv2.Rodrigues(prior[0])[0]
        ok, rvec, tvec = cv2.solvePnP(pts, pix, matrix, None, rvec.copy(),
                                      prior[1].reshape(3, 1).copy(), useExtrinsicGuess=True,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise Refused('solvePnP (extrinsic guess) failed')
        return _rodrigues(rvec), tvec.ravel(), None
    if ctx.robust:
        cv2.setRNGSeed(ctx.seed)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            pts, pix, matrix, None, reprojectionError=THRESHOLD_PX, confidence=0.99,
            iterationsCount=1000, flags=cv2.SOLVEPNP_SQPNP)
        if not ok or inliers is None or len(inliers) < 4:
            raise Refused('solvePnPRansac found no pose')
        keep = inliers.ravel()
        pts, pix = pts[keep], pix[keep]
    else:
        ok, rvec, tvec = cv2.solvePnP(pts, pix, matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            raise Refused('solvePnP failed')
    rvec, tvec = cv2.solvePnPRefineLM(pts, pix, matrix, None, rvec, tvec)
    return _rodrigues(rvec), tvec.ravel(), None


def _pnp_true(points, pixels, ctx, prior=None):
    return _pnp(points, pixels, ctx.truth, ctx, prior)


def _pnp_stale(points, pixels, ctx, prior=None):
    return _pnp(points, pixels, stale(ctx.truth), ctx, prior)


def _calibrate(points, pixels, ctx, prior=None):
    guess = np.array([[GUESS_F, 0.0, CENTRE[0]], [0.0, GUESS_F, CENTRE[1]], [0.0, 0.0, 1.0]])
    try:
        _, matrix, _, rvecs, tvecs = cv2.calibrateCamera(
            [points.astype(np.float32)], [pixels.astype(np.float32)], SIZE, guess,
            np.zeros(5), flags=CALIB_FLAGS)
    except cv2.error as error:
        raise Refused(f'calibrateCamera: {str(error).strip()[-80:]}') from None
    return _rodrigues(rvecs[0]), np.asarray(tvecs[0]).ravel(), matrix


def _score(points, centred, rotation, translation, focal):
    cam = points @ rotation.T + translation
    depth = cam[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        proj = focal * cam[:, :2] / depth[:, None]
    r2 = np.sum((proj - centred) ** 2, axis=1)
    r2[~(depth > 0.0) | ~np.isfinite(r2)] = np.inf
    return r2


def _poselib(points, pixels, ctx, prior=None):
    import poselib

    n = len(points)
    centred = pixels - np.asarray(CENTRE)
    if prior is None:
        rng = np.random.default_rng(ctx.seed)
        best, best_cost = None, np.inf
        needed, tried, limit = 30, 0, 1000
        t2 = THRESHOLD_PX ** 2
        while tried < min(needed, limit):
            tried += 1
            sample = rng.choice(n, 4, replace=False)
            poses, focals = poselib.p4pf(centred[sample], points[sample], False)
            for pose, focal in zip(poses, focals):
                if not (math.isfinite(focal) and focal > 0.0):
                    continue
                r2 = _score(points, centred, pose.R, pose.t.ravel(), focal)
                cost = float(np.sum(np.minimum(r2, t2)))
                if cost < best_cost:
                    best, best_cost = (pose, focal, r2 < t2), cost
                    share = np.count_nonzero(best[2]) / n
                    if 0.0 < share < 1.0:
                        needed = max(30, math.ceil(math.log(0.01) / math.log(1 - share ** 4)))
        if best is None:
            raise Refused('p4pf found no pose')
        pose, focal, inliers = best
        if np.count_nonzero(inliers) < 4:
            raise Refused('p4pf: fewer than 4 inliers')
    else:
        pose = poselib.CameraPose()
        pose.R, pose.t = prior[0], prior[1]
        focal, inliers = prior[2], np.ones(n, dtype=bool)
    camera = {'model': 'SIMPLE_PINHOLE', 'width': SIZE[0], 'height': SIZE[1],
              'params': [float(focal), CENTRE[0], CENTRE[1]]}
    refined, _ = poselib.refine_absolute_pose(pixels[inliers], points[inliers], pose, camera,
                                              {'loss_type': 'TRIVIAL'})
    return refined.R, refined.t.ravel(), focal


def _colmap(points, pixels, ctx, prior=None):
    import pycolmap

    focal = GUESS_F if prior is None else prior[2]
    camera = pycolmap.Camera(model='SIMPLE_PINHOLE', width=SIZE[0], height=SIZE[1],
                             params=[focal, CENTRE[0], CENTRE[1]])
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.refine_focal_length = True
    if prior is None:
        estimation = pycolmap.AbsolutePoseEstimationOptions()
        estimation.estimate_focal_length = True
        estimation.ransac.max_error = THRESHOLD_PX
        estimation.ransac.random_seed = ctx.seed
        result = pycolmap.estimate_and_refine_absolute_pose(pixels, points, camera,
                                                            estimation, refinement)
    else:
        start = pycolmap.Rigid3d(pycolmap.Rotation3d(prior[0]), prior[1])
        result = pycolmap.refine_absolute_pose(start, pixels, points,
                                               np.ones(len(points), dtype=bool), camera,
                                               refinement)
    if result is None:
        raise Refused('pycolmap returned no pose')
    pose = result['cam_from_world']
    return pose.rotation.matrix(), np.asarray(pose.translation).ravel(), camera.params[0]


SOLVERS = {'uncal': _uncal, 'uncal_focal': _uncal_focal, 'ratio': _ratio,
           'pnp_true': _pnp_true, 'pnp_stale': _pnp_stale, 'calibrate': _calibrate,
           'poselib': _poselib, 'colmap': _colmap}


def availability() -> tuple:
    """Return ({peer: '' or why it cannot be called}, {peer: label with the version})."""
    status = dict.fromkeys(PEERS, '')
    labels = dict(LABELS)
    for name in ('pnp_true', 'pnp_stale', 'calibrate'):
        labels[name] = f'{LABELS[name]} (OpenCV {cv2.__version__})'
    for name, module in (('poselib', 'poselib'), ('colmap', 'pycolmap')):
        try:
            imported = __import__(module)
            labels[name] = f"{LABELS[name]} {getattr(imported, '__version__', '')}".strip()
        except ImportError as error:
            status[name] = f'not installed ({error}); pip install -r bench/requirements.txt'
    return status, labels


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    cos = 0.5 * (np.trace(a @ b.T) - 1.0)
    return float(math.acos(min(1.0, max(-1.0, cos))))


def _bound(truth: Candidate, points: np.ndarray, sigma: float, model: str) -> tuple:
    """Return (position RMS m, rotation RMS rad); inf when the model is unobservable."""
    try:
        bound = cramer_rao_bound(truth, points, sigma, model=model)
    except np.linalg.LinAlgError:
        return math.inf, math.inf
    scale = 1.0 / np.sqrt(np.maximum(np.diag(bound.fisher), 1e-300))
    if np.linalg.cond(bound.fisher * np.outer(scale, scale)) > 1e12:
        return math.inf, math.inf  # rank-deficient (e.g. free model on a plane)
    p, r = bound.position_rms, bound.rotation_rms
    return (p, r) if math.isfinite(p) and math.isfinite(r) else (math.inf, math.inf)


def swap_ids(rng: np.random.Generator, pixels: np.ndarray, share: float) -> tuple:
    """Return (pixels with a share of ids cyclically swapped, mask of the correct rows)."""
    wrong = rng.choice(len(pixels), int(round(share * len(pixels))), replace=False)
    out = pixels.copy()
    out[wrong] = pixels[np.roll(wrong, 1)]
    good = np.ones(len(pixels), dtype=bool)
    good[wrong] = False
    return out, good


def sequence_cameras(rng: np.random.Generator, truth: Candidate, points: np.ndarray,
                     config: SceneConfig) -> tuple:
    """
    Return (SEQ_FRAMES cameras ending at ``truth``, whether every point is seen in all).

    The camera moved at SEQ_SPEED_M_S in a random direction, turning to keep a fixed point
    (on the last optical axis, at the points' median depth) at the principal point, and
    zoomed at SEQ_ZOOM_PER_S. Of up to SEQ_TRIES directions the first that keeps every
    point in front and inside the image wins, else the one with the most points in view.
    """
    k = truth.intrinsics
    last = truth.camera_position
    forward = truth.rotation[2]
    depth = float(np.median(points @ forward + truth.translation[2]))
    target = last + depth * forward
    best, best_seen = None, -1
    for _ in range(SEQ_TRIES):
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        cameras = []
        for j in range(SEQ_FRAMES):
            dt = (j - (SEQ_FRAMES - 1)) / SEQ_RATE_HZ  # <= 0: seconds before the last frame
            centre = last + SEQ_SPEED_M_S * dt * direction
            view = (target - centre) / np.linalg.norm(target - centre)
            axis = np.cross(forward, view)
            norm = float(np.linalg.norm(axis))
            turn = exp_so3(axis / norm * math.atan2(norm, float(forward @ view))) \
                if norm > 0.0 else np.eye(3)
            rotation = truth.rotation @ turn.T  # the optical axis turned onto ``view``
            zoom = 1.0 + SEQ_ZOOM_PER_S * dt
            cameras.append(Candidate(rotation, -rotation @ centre,
                                     Intrinsics(zoom * k.fx, zoom * k.fy, k.u0, k.v0)))
        cameras[-1] = truth
        seen = sum(int(np.count_nonzero(visible(c, points, config))) for c in cameras)
        if seen > best_seen:
            best, best_seen = cameras, seen
        if seen == len(points) * SEQ_FRAMES:
            break
    return best, best_seen == len(points) * SEQ_FRAMES


def pipeline_config(mode: str, sigma: float, seed: int) -> PipelineConfig:
    """Return the pipeline settings of the sequence rows (defaults but two, see the top)."""
    return PipelineConfig(mode=mode, image_size=SIZE, inlier_threshold_px=THRESHOLD_PX,
                          max_rms_px=2.5 * max(1.0, sigma), seed=seed)


def _published(result) -> tuple:
    """Return (rotation, translation, '') of an accepted FrameResult, else (None, None, why)."""
    if result.accepted:
        return result.estimate.rotation, result.estimate.translation, ''
    return None, None, result.rejected_reason or 'not published'


def run_sequence(rng: np.random.Generator, scene: Scene, last_pixels: np.ndarray,
                 layout: str, sigma: float, seed: int) -> dict:
    """
    Run tracking mode over a sequence ending at ``scene``, frame mode on its last frame.

    ``last_pixels`` are the last frame's detections (the single-view peers' input). Returns
    {row: (rotation, translation, why)} for SEQUENCE_ROWS plus 'all_visible' and
    'seconds' {row: s}.
    """
    config = LAYOUTS['box' if layout == 'outliers' else layout]
    points = scene.points_world
    n = len(points)
    cameras, all_visible = sequence_cameras(rng, scene.truth, points, config)
    landmarks = LandmarkMap(np.arange(n), points)
    tracking = LocalizerPipeline(landmarks, pipeline_config('tracking', sigma, seed))
    stamps = [SEQ_START_NS + round(j * 1e9 / SEQ_RATE_HZ) for j in range(SEQ_FRAMES)]
    started = time.perf_counter()
    for stamp, camera in zip(stamps[:-1], cameras[:-1]):
        seen = visible(camera, points, config)
        pixels = camera.project(points[seen])
        pixels += sigma * rng.standard_normal(pixels.shape)
        if layout == 'outliers':
            pixels, _ = swap_ids(rng, pixels, OUTLIER_SHARE)
        tracking.process(DetectionFrame(stamp, 'camera', np.flatnonzero(seen), pixels))
    frame = DetectionFrame(stamps[-1], 'camera', np.arange(n), last_pixels)
    out = {'uncal_tracking': _published(tracking.process(frame))}
    middle = time.perf_counter()
    frame_mode = LocalizerPipeline(landmarks, pipeline_config('frame', sigma, seed))
    out['uncal_pipeline'] = _published(frame_mode.process(frame))
    out['seconds'] = {'uncal_tracking': middle - started,
                      'uncal_pipeline': time.perf_counter() - middle}
    out['all_visible'] = all_visible
    return out


def _summary(rows: list) -> dict:
    """Summarise per-scene rows (pos, rot, ref_pos, ref_rot, free_pos, cal_pos) of a peer."""
    arr = np.array(rows, dtype=float).reshape(-1, 6)
    scenes = len(arr)
    solved = np.isfinite(arr[:, 0])
    ratio = arr[:, 0] / arr[:, 2]
    ok = solved & (ratio <= GROSS)
    out = {'scenes': scenes, 'refusal_rate': float(np.mean(~solved)) if scenes else math.nan,
           'failure_rate': float(np.mean(~ok)) if scenes else math.nan}

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v)))) if len(v) else math.nan

    def med(v):
        return float(np.median(v)) if len(v) else math.nan

    out['pos_rms_m'] = rms(arr[ok, 0])
    out['pos_median_m'] = med(arr[solved, 0])
    out['rot_rms_rad'] = rms(arr[ok, 1])
    out['rot_median_rad'] = med(arr[solved, 1])
    with np.errstate(divide='ignore', invalid='ignore'):
        out['pos_rms_over_crb_free'] = out['pos_rms_m'] / rms(arr[ok, 4])
        out['pos_rms_over_crb_cal'] = out['pos_rms_m'] / rms(arr[ok, 5])
        out['rot_rms_over_crb_ref'] = out['rot_rms_rad'] / rms(arr[ok, 3])
        out['pos_median_over_crb_free'] = med(arr[solved, 0] / arr[solved, 4])
        out['pos_median_over_crb_cal'] = med(arr[solved, 0] / arr[solved, 5])
        out['rot_median_over_crb_ref'] = med(arr[solved, 1] / arr[solved, 3])
    return _finite(out)


def _finite(out: dict) -> dict:
    """Return ``out`` with non-finite floats as None (JSON has no NaN)."""
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
            for k, v in out.items()}


def _paired(track_rows: list, frame_rows: list) -> dict:
    """Return tracking / frame RMS errors over the scenes where neither failed."""
    t = np.array(track_rows, dtype=float).reshape(-1, 6)
    f = np.array(frame_rows, dtype=float).reshape(-1, 6)
    with np.errstate(invalid='ignore'):
        both = (t[:, 0] / t[:, 2] <= GROSS) & (f[:, 0] / f[:, 2] <= GROSS)

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v)))) if len(v) else math.nan

    with np.errstate(divide='ignore', invalid='ignore'):
        return _finite({'paired_scenes': int(np.count_nonzero(both)),
                        'pos_rms_over_frame': rms(t[both, 0]) / rms(f[both, 0]),
                        'rot_rms_over_frame': rms(t[both, 1]) / rms(f[both, 1])})


def _errors(rotation, translation, truth: Candidate) -> tuple:
    """Return (camera-centre error m, rotation error rad); Refused when non-finite."""
    if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(translation))):
        raise Refused('non-finite pose')
    centre = -rotation.T @ translation
    return (float(np.linalg.norm(centre - truth.camera_position)),
            _rotation_angle(rotation, truth.rotation))


def run_cell(layout: str, n: int, sigma: float, scenes: int, seed: int, peers,
             sequences: int = 0) -> dict:
    """
    Return the bounds and every peer's summary over ``scenes`` scenes of one setting.

    The first ``sequences`` scenes also end a tracking sequence (SEQUENCE_ROWS; its
    randomness is separate, so the single-view peers see the same scenes either way).
    """
    config = LAYOUTS['box' if layout == 'outliers' else layout]
    key = [seed, sum(map(ord, layout)), n, int(100 * sigma)]
    rng = np.random.default_rng(key)
    sequences = min(sequences, scenes)
    names = list(peers) + (list(SEQUENCE_ROWS) if sequences else [])
    rows = {name: [] for name in names}
    bounds = []
    reasons = {}
    spent = dict.fromkeys(names, 0.0)
    all_visible = 0
    for i in range(scenes):
        scene = random_scene(rng, n, config)
        pixels = scene.noisy_pixels(rng, sigma)
        good = np.ones(n, dtype=bool)
        if layout == 'outliers':
            pixels, good = swap_ids(rng, pixels, OUTLIER_SHARE)
        free = _bound(scene.truth, scene.points_world[good], sigma, 'free')
        cal = _bound(scene.truth, scene.points_world[good], sigma, 'calibrated')
        ref = free if math.isfinite(free[0]) else cal
        bounds.append((free[0], free[1], cal[0], cal[1]))
        ctx = Context(scene.truth.intrinsics, seed * 100003 + i, layout == 'outliers')
        for name in peers:
            started = time.perf_counter()
            try:
                rotation, translation, _ = SOLVERS[name](scene.points_world, pixels, ctx)
                pos, rot = _errors(rotation, translation, scene.truth)
            except (ValueError, Refused, cv2.error, np.linalg.LinAlgError,
                    RuntimeError) as error:
                reasons.setdefault(name, f'{type(error).__name__}: {str(error)[:120]}')
                pos = rot = math.nan
            spent[name] += time.perf_counter() - started
            rows[name].append((pos, rot, ref[0], ref[1], free[0], cal[0]))
        if i < sequences:
            ran = run_sequence(np.random.default_rng(key + [i, 1]), scene, pixels, layout,
                               sigma, ctx.seed)
            all_visible += ran['all_visible']
            for name in SEQUENCE_ROWS:
                rotation, translation, why = ran[name]
                pos = rot = math.nan
                if why:
                    reasons.setdefault(name, why[:120])
                else:
                    pos, rot = _errors(rotation, translation, scene.truth)
                spent[name] += ran['seconds'][name]
                rows[name].append((pos, rot, ref[0], ref[1], free[0], cal[0]))
    b = np.array(bounds, dtype=float)
    summaries = {name: _summary(rows[name]) for name in names}
    extra = {}
    if sequences:
        summaries['uncal_tracking'].update(_paired(rows['uncal_tracking'],
                                                   rows['uncal_pipeline']))
        extra['sequences'] = {'scenes': sequences, 'all_visible_share': all_visible / sequences,
                              'tracking_ms_per_frame': 1e3 * spent['uncal_tracking']
                              / (sequences * SEQ_FRAMES)}

    def rms(v):
        v = v[np.isfinite(v)]
        return float(np.sqrt(np.mean(v * v))) if len(v) else None

    return {'layout': layout, 'n': n, 'sigma': sigma, 'scenes': scenes,
            'crb_free_pos_rms_m': rms(b[:, 0]), 'crb_free_rot_rms_rad': rms(b[:, 1]),
            'crb_cal_pos_rms_m': rms(b[:, 2]), 'crb_cal_rot_rms_rad': rms(b[:, 3]),
            'crb_free_infinite_share': float(np.mean(~np.isfinite(b[:, 0]))),
            'peers': summaries, 'first_refusal': reasons, 'seconds': spent, **extra}


def cells(quick: bool) -> list:
    """Return the (layout, n, sigma) settings: the n x sigma grid on the box, n at 1 px."""
    out = [('box', n, s) for s in SIGMAS for n in NS]
    out += [(layout, n, 1.0) for layout in ('thin', 'planar') for n in NS]
    out += [('outliers', n, 1.0) for n in OUTLIER_NS]
    return out


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return float(np.median(times))


def speed(peers, seed: int, scenes: int, repeats: int, ns=NS) -> dict:
    """
    Return the median seconds per solve, cold and warm, of every peer on identical inputs.

    Box layout, sigma = 1 px. Cold: from scratch (RANSAC where the peer has it). Warm: from
    the peer's own cold answer on the same input (solve_pose prior; solvePnP extrinsic
    guess; PoseLib/pycolmap refine_absolute_pose); calibrateCamera has no pose guess.
    """
    out = {}
    for n in ns:
        rng = np.random.default_rng([seed, 7, n])
        data = []
        for i in range(scenes):
            scene = random_scene(rng, n)
            data.append((scene, scene.noisy_pixels(rng, 1.0), i))
        per = {}
        for name in peers:
            solver = SOLVERS[name]
            cold, warm = [], []
            for scene, pixels, i in data:
                ctx = Context(scene.truth.intrinsics, seed + i, False)
                pts = scene.points_world
                try:
                    rotation, translation, extra = solver(pts, pixels, ctx)
                except (ValueError, Refused, cv2.error, np.linalg.LinAlgError, RuntimeError):
                    continue
                cold.append(_median_s(lambda: solver(pts, pixels, ctx), repeats))
                if name == 'calibrate':
                    continue
                if name.startswith('uncal') or name == 'ratio':
                    prior = extra
                else:
                    prior = (rotation, translation, extra)
                try:
                    solver(pts, pixels, ctx, prior)
                except (ValueError, Refused, cv2.error, np.linalg.LinAlgError, RuntimeError):
                    continue
                warm.append(_median_s(lambda: solver(pts, pixels, ctx, prior), repeats))
            per[name] = {'cold_ms': 1e3 * float(np.median(cold)) if cold else None,
                         'warm_ms': 1e3 * float(np.median(warm)) if warm else None,
                         'timed_scenes': len(cold)}
        base = per.get('uncal', {})
        for name, v in per.items():
            for kind in ('cold', 'warm'):
                mine, theirs = base.get(f'{kind}_ms'), v[f'{kind}_ms']
                v[f'{kind}_over_uncal'] = theirs / mine if mine and theirs else None
        out[str(n)] = per
    return out


def first_call(peers, seed: int) -> dict:
    """Return ms of each peer's first call in this process (imports and caches cold)."""
    rng = np.random.default_rng([seed, 11])
    scene = random_scene(rng, 30)
    pixels = scene.noisy_pixels(rng, 1.0)
    ctx = Context(scene.truth.intrinsics, seed, False)
    out = {}
    for name in peers:
        started = time.perf_counter()
        try:
            SOLVERS[name](scene.points_world, pixels, ctx)
        except (ValueError, Refused, cv2.error, np.linalg.LinAlgError, RuntimeError):
            pass
        out[name] = 1e3 * (time.perf_counter() - started)
    return out


def pin_one_core() -> str:
    """Pin this process to one core and OpenCV to one thread; return a description."""
    cv2.setNumThreads(1)
    if hasattr(os, 'sched_setaffinity'):
        core = sorted(os.sched_getaffinity(0))[0]
        os.sched_setaffinity(0, {core})
        return f'pinned to core {core} of {os.cpu_count()}; cv2 1 thread'
    return 'not pinned (no sched_setaffinity)'


def machine_load() -> str:
    """Return the 1-minute load average at the start, so a reader can judge the timings."""
    if not hasattr(os, 'getloadavg'):
        return 'load average unknown'
    load = os.getloadavg()[0]
    return f'load average {load:.2f} on {os.cpu_count()} cores at the start'


def main(argv=None) -> int:
    """Run the benchmark, print its markdown section and write bench_out/peers.json."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='20 scenes a cell, short timing')
    parser.add_argument('--scenes', type=int, default=None, help='scenes per cell (100)')
    parser.add_argument('--seed', type=int, default=2024)
    parser.add_argument('--repeats', type=int, default=None, help='timing repeats (10)')
    parser.add_argument('--tracking-scenes', type=int, default=None,
                        help='scenes per cell that end a tracking sequence (scenes / 10)')
    parser.add_argument('--out', default='bench_out/peers.json')
    args = parser.parse_args(argv)
    scenes = args.scenes or (20 if args.quick else 100)
    repeats = args.repeats or (5 if args.quick else 10)
    sequences = scenes // 10 if args.tracking_scenes is None else args.tracking_scenes
    pinned = pin_one_core()
    status, labels = availability()
    peers = [name for name in PEERS if not status[name]]
    started = time.perf_counter()
    figures = {'scenes_per_cell': scenes, 'seed': args.seed, 'quick': args.quick,
               'machine': f'{pinned}; {machine_load()}',
               'threshold_px': THRESHOLD_PX, 'gross_factor': GROSS,
               'peers': {name: {'label': labels[name], 'unavailable': status[name]}
                         for name in PEERS}}
    if sequences > 0:
        figures['peers'].update({name: {'label': LABELS[name], 'unavailable': ''}
                                 for name in SEQUENCE_ROWS})
        figures['sequences'] = {
            'scenes_per_cell': sequences, 'frames': SEQ_FRAMES, 'rate_hz': SEQ_RATE_HZ,
            'speed_m_s': SEQ_SPEED_M_S, 'zoom_per_s': SEQ_ZOOM_PER_S,
            'pipeline': f'defaults; inlier_threshold_px {THRESHOLD_PX:g}, '
                        'max_rms_px 2.5 x max(1, sigma)'}
    figures['first_call_ms'] = first_call(peers, args.seed)
    figures['cells'] = [run_cell(layout, n, sigma, scenes, args.seed, peers, sequences)
                        for layout, n, sigma in cells(args.quick)]
    figures['accuracy_seconds'] = time.perf_counter() - started
    if sequences > 0:
        figures['sequences']['seconds'] = sum(
            c['seconds'][name] for c in figures['cells'] for name in SEQUENCE_ROWS)
    timing_scenes = 5 if args.quick else 10
    figures['speed'] = speed(peers, args.seed, timing_scenes, repeats)
    figures['speed_config'] = {'scenes': timing_scenes, 'repeats': repeats, 'sigma': 1.0,
                               'layout': 'box'}
    figures['total_seconds'] = time.perf_counter() - started
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(figures, indent=1))
    from bench.report import peers_markdown
    print(peers_markdown(figures))
    print(f'\nwrote {path} ({figures["total_seconds"]:.0f} s)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
