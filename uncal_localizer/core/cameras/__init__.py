"""
Camera models: the pinhole projection with its intrinsics models, and the lens models on it.

* ``pinhole``: the intrinsics models ('free', 'square', 'focal', 'calibrated'; which
  internals are estimated), the pose parameterisation and the projection with its analytic
  Jacobians, which every solver and the tracker use.
* ``radial``: the ROS plumb_bob lens (k1, k2 free: 'radial1', 'radial2') on the pinhole
  models, its projector and undistortion, and the one-parameter division model the solver
  may fit instead and converts to plumb_bob (it is never published).
* ``fisheye``: the equidistant (Kannala-Brandt) lens (k1..k3 free: 'fisheye1' .. 'fisheye3')
  and its lens function ``equidistant_lens``, on the radial projector.

The package exports the pinhole names (``from .cameras import make_camera_model``); the lens
models are imported from their modules (``from .cameras.radial import RadialIntrinsics``).
"""

from .pinhole import (camera_to_world_covariance, camera_to_world_jacobian, CameraModel,
                      make_camera_model, MODEL_NAMES, pinhole_values, project_points,
                      project_with_jacobian, Projector, retract)

__all__ = ['camera_to_world_covariance', 'camera_to_world_jacobian', 'CameraModel',
           'make_camera_model', 'MODEL_NAMES', 'pinhole_values', 'project_points',
           'project_with_jacobian', 'Projector', 'retract']
