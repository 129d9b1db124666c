"""
The localizer's parameters and how they become a landmark map and a pipeline config.

ROS-free: the node declares these, and replay reads the same names from a params file.
"""

import math
from typing import Any, Callable, Mapping, Optional

import numpy as np

from .anonymous import anonymous_index, StaleIndexError
from .core.association.index import InvariantIndex
from .core.association.storage import default_index_path, load_index
from .core.candidate import Intrinsics
from .core.rotations import transform_from_xyz_quaternion
from .detections.anonymous import decode_mixed_pointcloud
from .detections.apriltag import decode_apriltag
from .detections.pointcloud import decode_pointcloud
from .detections.vision import decode_detection2d
from .maps.landmark_map import LandmarkMap
from .parameters import ParameterError, ParameterSpec, resolve
from .pipeline import PipelineConfig

# Fewest map landmarks that can determine a pose for each internals model.
MIN_LANDMARKS = {'free': 6, 'square': 5, 'focal': 4, 'calibrated': 4}
PLANAR_MIN_LANDMARKS = 4
INPUT_TYPES = ('pointcloud2', 'apriltag', 'detection2d')

LOCALIZER_PARAMETERS = (
    ParameterSpec('map_frame', 'map', 'Frame of the landmark map; frame_id of every output.'),
    ParameterSpec('landmarks.ids', (), 'Landmark ids (integers, unique).', read_only=True,
                  array='integer'),
    ParameterSpec('landmarks.positions', (), 'Landmark positions in map_frame, metres, '
                  'flat x, y, z per id.', read_only=True, array='double'),
    ParameterSpec('landmarks.anonymous_ids', (), 'Landmarks whose detections carry no id '
                  '(issue 19): found by association (prediction while tracking, the '
                  'invariants index at a cold start), never by id.', read_only=True,
                  array='integer'),
    ParameterSpec('landmarks.all_anonymous', False, 'Every landmark of the map is detected '
                  'without an id (instead of listing them in landmarks.anonymous_ids).',
                  read_only=True),
    ParameterSpec('anonymous_index', '', 'Invariants index file of the anonymous landmarks, '
                  'written by the anonymous_index executable (empty: built at start; replay '
                  'reads <map>.index.npz beside its map when present). An index of another '
                  'map (landmarks changed since) is refused at start.', read_only=True),
    ParameterSpec('anonymous_time_budget_s', 2.0, 'Longest cold-start search over the '
                  'invariants index for one frame (no pose yet, too few identified '
                  'landmarks).', low=0.01, high=60.0),
    ParameterSpec('anonymous_max_clutter_share', 0.4, "Largest share of a frame's "
                  'anonymous detections that the pose from the invariants index may leave '
                  'unexplained (clutter, unmapped landmarks): a pose explaining fewer is not '
                  'published.', low=0.0, high=0.95),
    ParameterSpec('tags.ids', (), 'Fiducial tag ids; tag T gives landmarks 10*T (centre) '
                  'and 10*T+1..4 (corners).', read_only=True, array='integer'),
    ParameterSpec('tags.sizes', (), 'Tag edge lengths in metres, one per tag.',
                  read_only=True, array='double'),
    ParameterSpec('tags.poses', (), 'Tag poses in map_frame, flat x, y, z, qx, qy, qz, qw '
                  'per tag.', read_only=True, array='double'),
    ParameterSpec('model', 'free', 'Which camera internals are unknown.',
                  choices=('free', 'square', 'focal', 'calibrated'), read_only=True),
    ParameterSpec('intrinsics', (), 'Known internals [fx, fy, u0, v0] in pixels; required by '
                  'model calibrated and by distortion_coefficients (the calibration they '
                  'belong to), ignored otherwise.', read_only=True, array='double'),
    ParameterSpec('principal_point', (), 'Principal point [u0, v0] in px (datasheet or old '
                  'calibration; default: the image centre): the prior of model focal, and '
                  'in tracking mode of model free too, within principal_point_std_px.',
                  read_only=True, array='double'),
    ParameterSpec('principal_point_std_px', 0.0, 'Standard deviation of that principal '
                  'point, px (0: 5 % of the image diagonal). Tracking mode learns the '
                  'principal point from views of a plane; until it has, this spread is in '
                  'the published covariance (in frame mode, model focal, always).', low=0.0,
                  high=1e5, read_only=True),
    ParameterSpec('aspect', 1.0, 'Prior pixel aspect fx / fy (model focal; model free in '
                  'tracking mode).', low=0.5, high=2.0, read_only=True),
    ParameterSpec('aspect_std', 0.02, 'Standard deviation of that aspect (relative).',
                  low=1e-6, high=0.5, read_only=True),
    ParameterSpec('mode', 'tracking', 'tracking: fuse frames over time (an iterated EKF over '
                  'pose, velocity and internals; beats the single-frame bound); frame: solve '
                  'every frame on its own (warm-started).', choices=('tracking', 'frame'),
                  read_only=True),
    ParameterSpec('motion', 'free', 'free: 6-DOF camera pose; planar: a ground robot '
                  '(x, y, yaw on the map plane z = 0) through camera_to_base, which must be '
                  'set.', choices=('free', 'planar'), read_only=True),
    ParameterSpec('input_type', 'pointcloud2', 'Message type on the detections topic.',
                  choices=INPUT_TYPES, read_only=True),
    ParameterSpec('apriltag_family', '', 'Only use AprilTag detections of this family '
                  '(empty: all).', read_only=True),
    ParameterSpec('detection2d_id_source', 'class_id', 'Where a Detection2D carries its '
                  'landmark id.', choices=('class_id', 'id'), read_only=True),
    ParameterSpec('detection_qos', 'sensor_data', 'QoS of the detections subscription: '
                  'sensor_data (best effort) also accepts reliable publishers.',
                  choices=('sensor_data', 'reliable'), read_only=True),
    ParameterSpec('detection_queue_depth', 5, 'Detections kept while the solver is busy.',
                  low=1, high=1000, read_only=True),
    ParameterSpec('image_width', 0, 'Image width in px (0: unknown); used to rank '
                  'ambiguous solutions and in camera_info.', low=0, high=100000),
    ParameterSpec('image_height', 0, 'Image height in px (0: unknown).', low=0, high=100000),
    ParameterSpec('inlier_threshold_px', 4.0, 'Reprojection error above which a detection '
                  'is an outlier.', low=0.1, high=1000.0),
    ParameterSpec('min_inliers', 6, 'Fewest inlier landmarks for a published pose.',
                  low=4, high=10000),
    ParameterSpec('max_rms_px', 2.5, 'Largest inlier RMS residual for a published pose.',
                  low=0.01, high=1000.0),
    ParameterSpec('max_position_std_m', 1.0, 'Largest position standard deviation (any '
                  'axis) for a published pose.', low=1e-6, high=1e6),
    ParameterSpec('prediction_gate_px', 40.0, 'While tracking, drop detections farther than '
                  'this from where the previous pose predicts them (Sec. 2.4), before '
                  'solving; 0 disables.', low=0.0, high=10000.0),
    ParameterSpec('max_principal_point_offset', 0.2, 'Largest distance of the estimated '
                  'principal point from the image centre, as a fraction of the image size '
                  '(needs image_width/height); real lenses are within a few per cent.',
                  low=0.01, high=10.0),
    ParameterSpec('max_aspect_deviation', 0.1, 'Largest |fx/fy - 1| of a published pose; '
                  'square pixels give 0.', low=0.001, high=1.0),
    ParameterSpec('warm_start_max_age_s', 0.5, 'Warm start from the previous pose if it is '
                  'at most this old; otherwise cold start.', low=0.001, high=3600.0),
    ParameterSpec('lost_after_s', 1.0, 'No accepted pose for this long: state lost.',
                  low=0.01, high=3600.0),
    ParameterSpec('camera_to_base', (), 'Camera optical frame in base_link: x, y, z, qx, '
                  'qy, qz, qw. When set, base_pose is published too.', read_only=True,
                  array='double'),
    ParameterSpec('distortion', 'auto', 'Lens distortion to estimate (frame mode: every '
                  'solve; tracking mode: in the filter state, from the cold start on): none '
                  '(pinhole; fits with a radial pattern are flagged), radial1 (plumb_bob '
                  'k1), radial2 (k1, k2) or auto (only where a test on the residuals says it '
                  'pays; tracking then carries k1 and k2; motion free only), or fisheye1 / '
                  'fisheye2 / fisheye3 (equidistant k1 / k1, k2 / k1, k2, k3, published as '
                  'CameraInfo equidistant; auto may choose it on a wide view plumb_bob cannot '
                  'follow).',
                  choices=('none', 'radial1', 'radial2', 'auto', 'fisheye1', 'fisheye2',
                           'fisheye3'),
                  read_only=True),
    ParameterSpec('fixed_lens', False, 'The lens neither zooms nor refocuses (a fixed-focus '
                  'camera): tracking gives the internals and distortion coefficients a '
                  'tenth of the zoom-lens process noise (FIXED_LENS_NOISE), so the track '
                  'learns them over all its frames; a detected change (a swapped camera) '
                  'still releases them. '
                  'False: they may change at any time.', read_only=True),
    ParameterSpec('distortion_model', 'plumb_bob', 'Model of distortion_coefficients: '
                  'plumb_bob (k1, k2, p1, p2, k3), rational_polynomial (8) or equidistant '
                  '(fisheye k1..k4), as CameraInfo.', read_only=True,
                  choices=('plumb_bob', 'rational_polynomial', 'equidistant')),
    ParameterSpec('distortion_coefficients', (), 'Known lens distortion D of a calibration '
                  '(with its K in intrinsics): detections are undistorted before the solver '
                  'and distortion auto estimates nothing; empty: none known.', read_only=True,
                  array='double'),
    ParameterSpec('seed', 0, 'Seed of the RANSAC random generator (reproducible runs).',
                  low=0, high=2**31 - 1, read_only=True),
)


def localizer_parameters(given: Mapping) -> dict:
    """Return every localizer parameter from `given` (e.g. a params file) or its default."""
    return resolve(LOCALIZER_PARAMETERS, given)


def image_size(params: Mapping) -> Optional[tuple]:
    """Return (width, height) when both are set, else None."""
    width, height = params['image_width'], params['image_height']
    return (width, height) if width > 0 and height > 0 else None


def landmark_map(params: Mapping) -> LandmarkMap:
    """Build and validate the landmark map; MapError names the offending entry."""
    minimum = (PLANAR_MIN_LANDMARKS if params['motion'] == 'planar'
               else MIN_LANDMARKS[params['model']])
    return LandmarkMap.from_parameters(
        params['landmarks.ids'], params['landmarks.positions'], tag_ids=params['tags.ids'],
        tag_sizes=params['tags.sizes'], tag_poses=params['tags.poses'],
        frame_id=params['map_frame'], min_landmarks=minimum,
        anonymous_ids=params['landmarks.anonymous_ids'],
        all_anonymous=params['landmarks.all_anonymous'])


def camera_in_base(params: Mapping) -> Optional[np.ndarray]:
    """Return the 4x4 camera mount from camera_to_base, or None when it is not set."""
    values = params['camera_to_base']
    if not values:
        return None
    try:
        return transform_from_xyz_quaternion(values)
    except ValueError as error:
        raise ParameterError(f'parameter camera_to_base: {error}') from None


def _known_internals(params: Mapping) -> tuple:
    """Return (Intrinsics or None, principal point or None) from their parameters."""
    values, centre = params['intrinsics'], params['principal_point']
    if values and (len(values) != 4 or not all(math.isfinite(v) for v in values)
                   or values[0] <= 0 or values[1] <= 0):
        raise ParameterError(f'parameter intrinsics must be 4 finite values [fx, fy, u0, v0] '
                             f'with fx, fy > 0; got {values}')
    if centre and (len(centre) != 2 or not all(math.isfinite(v) for v in centre)):
        raise ParameterError(f'parameter principal_point must be 2 finite values [u0, v0]; '
                             f'got {centre}')
    return (Intrinsics(*values) if values else None), (tuple(centre) if centre else None)


def _internals_prior(params: Mapping, principal_point: Optional[tuple]) -> dict:
    """Return the internals prior settings, refusing a spread with nothing to centre it."""
    spread = params['principal_point_std_px']
    if not math.isfinite(spread) or spread < 0.0:
        raise ParameterError(f'parameter principal_point_std_px must be >= 0 px (0: 5 % of '
                             f'the image diagonal); got {spread}')
    if spread > 0.0 and principal_point is None and image_size(params) is None:
        raise ParameterError('parameter principal_point_std_px needs principal_point or '
                             'image_width/image_height (its default centre)')
    return {'principal_point_std_px': spread if spread > 0.0 else None,
            'aspect': params['aspect'], 'aspect_std': params['aspect_std']}


def pipeline_config(params: Mapping) -> PipelineConfig:
    """Build the pipeline's solver and gate settings."""
    intrinsics, principal_point = _known_internals(params)
    return PipelineConfig(
        intrinsics=intrinsics, principal_point=principal_point,
        **_internals_prior(params, principal_point),
        model=params['model'], mode=params['mode'], motion=params['motion'],
        camera_in_base=camera_in_base(params),
        inlier_threshold_px=params['inlier_threshold_px'],
        min_inliers=params['min_inliers'], max_rms_px=params['max_rms_px'],
        max_position_std_m=params['max_position_std_m'],
        prediction_gate_px=params['prediction_gate_px'],
        max_principal_point_offset=params['max_principal_point_offset'],
        max_aspect_deviation=params['max_aspect_deviation'],
        warm_start_max_age_s=params['warm_start_max_age_s'],
        lost_after_s=params['lost_after_s'], image_size=image_size(params),
        seed=params['seed'], distortion=params['distortion'],
        distortion_model=params['distortion_model'],
        distortion_coefficients=tuple(params['distortion_coefficients']),
        anonymous_time_budget_s=params['anonymous_time_budget_s'],
        anonymous_max_clutter_share=params['anonymous_max_clutter_share'],
        fixed_lens=params['fixed_lens'])


def has_anonymous(params: Mapping) -> bool:
    """Return True when the map says some landmarks are detected without ids."""
    return bool(params['landmarks.anonymous_ids']) or params['landmarks.all_anonymous']


def load_anonymous_index(params: Mapping, the_map: LandmarkMap,
                         map_file: Optional[str] = None) -> Optional[InvariantIndex]:
    """
    Return the checked invariants index the pipeline should use, or None to build one.

    From ``anonymous_index`` when set, else (replay) ``<map>.index.npz`` beside
    ``map_file`` when that exists. Raise StaleIndexError (a ValueError) naming the file
    when it was built from another map, ValueError when it cannot be read.
    """
    if not the_map.has_anonymous:
        return None
    path = params['anonymous_index']
    if not path and map_file is not None and default_index_path(map_file).is_file():
        path = str(default_index_path(map_file))
    if not path:
        return None
    try:
        return anonymous_index(the_map, load_index(path))
    except StaleIndexError as error:
        raise StaleIndexError(f'{path}: {error}') from None


def detection_decoder(params: Mapping) -> Callable[[Any], Any]:
    """
    Return the message decoder selected by input_type and its options.

    It returns a DetectionFrame, or MixedDetections (identified and anonymous points) when
    the map has anonymous landmarks (PointCloud2 only: its id may be absent or -1).
    """
    kind = params['input_type']
    if has_anonymous(params):
        if kind != 'pointcloud2':
            raise ParameterError(f'anonymous landmarks need input_type pointcloud2 (points '
                                 f'without an id field, or id -1); got {kind}')
        return decode_mixed_pointcloud
    if kind == 'apriltag':
        family = params['apriltag_family'] or None
        return lambda msg: decode_apriltag(msg, family=family)
    if kind == 'detection2d':
        source = params['detection2d_id_source']
        return lambda msg: decode_detection2d(msg, id_source=source)
    return decode_pointcloud
