"""Random synthetic scenes for tests, benchmarks and the simulator (seeded; no global state)."""

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .candidate import Candidate, Intrinsics

DEFAULT_INTRINSICS = Intrinsics(fx=800.0, fy=780.0, u0=330.0, v0=250.0)


@dataclass(frozen=True)
class SceneConfig:
    """Where landmarks and cameras are drawn: the benchmark setting of issue 3 by default."""

    box_min: tuple = (-2.0, -2.0, 0.0)
    box_max: tuple = (2.0, 2.0, 2.0)
    distance_range: tuple = (3.0, 6.0)
    target_jitter: float = 0.5
    intrinsics: Intrinsics = field(default=DEFAULT_INTRINSICS)
    image_size: tuple = (640, 480)
    min_depth: float = 0.5
    margin_px: float = 5.0


@dataclass(frozen=True)
class Scene:
    """Landmarks, their noise-free pixels and the true camera."""

    points_world: np.ndarray
    pixels: np.ndarray
    truth: Candidate
    image_size: tuple

    def noisy_pixels(self, rng: np.random.Generator, sigma: float) -> np.ndarray:
        """Return the pixels with i.i.d. Gaussian noise of `sigma` px on each coordinate."""
        return self.pixels + sigma * rng.standard_normal(self.pixels.shape)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the cross product of two 3-vectors: ``np.cross``'s values, a tenth of its time."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def look_at(camera_position: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Rotation world->camera (optical frame: z forward, x right, y down) looking at target."""
    forward = np.asarray(target, float) - np.asarray(camera_position, float)
    forward /= np.linalg.norm(forward)
    helper = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    right = _cross(forward, helper)
    right /= np.linalg.norm(right)
    down = _cross(forward, right)
    rotation = np.vstack((right, down, forward))
    c, s = np.cos(roll), np.sin(roll)
    roll_about_z = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return roll_about_z @ rotation


def random_camera(rng: np.random.Generator, config: SceneConfig = SceneConfig()) -> Candidate:
    """Draw a camera at the configured distance from the box centre, looking at the box."""
    box_min, box_max = np.asarray(config.box_min), np.asarray(config.box_max)
    centre = 0.5 * (box_min + box_max)
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    position = centre + rng.uniform(*config.distance_range) * direction
    target = centre + rng.uniform(-config.target_jitter, config.target_jitter, 3)
    rotation = look_at(position, target, roll=rng.uniform(-np.pi, np.pi))
    return Candidate(rotation, -rotation @ position, config.intrinsics)


def visible(candidate: Candidate, points_world: np.ndarray, config: SceneConfig) -> np.ndarray:
    """Mask of points in front of the camera and inside the image (with a margin)."""
    depth = points_world @ candidate.rotation[2] + candidate.translation[2]
    with np.errstate(divide='ignore', invalid='ignore'):
        pixels = candidate.project(points_world)
    width, height = config.image_size
    m = config.margin_px
    return ((depth > config.min_depth)
            & (pixels[:, 0] >= m) & (pixels[:, 0] <= width - m)
            & (pixels[:, 1] >= m) & (pixels[:, 1] <= height - m))


def random_scene(rng: np.random.Generator, n: int,
                 config: SceneConfig = SceneConfig(), max_tries: int = 1000) -> Scene:
    """Draw a camera and n landmarks in the box that it sees inside the image."""
    box_min, box_max = np.asarray(config.box_min), np.asarray(config.box_max)
    for _ in range(max_tries):
        camera = random_camera(rng, config)
        candidates = rng.uniform(box_min, box_max, size=(max(20 * n, 200), 3))
        seen = candidates[visible(camera, candidates, config)]
        if len(seen) >= n:
            points = seen[:n]
            return Scene(points, camera.project(points), camera, tuple(config.image_size))
    raise RuntimeError(f'could not place {n} visible landmarks in {max_tries} tries')


class GroundScene(NamedTuple):
    """A ground robot's pose (x, y, yaw), the wall landmarks it sees and its camera."""

    x: float
    y: float
    yaw: float
    points_world: np.ndarray
    pixels: np.ndarray
    truth: Candidate


def random_ground_scene(rng: np.random.Generator, n: int, camera_in_base: np.ndarray, *,
                        intrinsics: Intrinsics = DEFAULT_INTRINSICS,
                        image_size: tuple = (640, 480), half_range: float = 1.5,
                        draws: int = 600, min_height: float = 0.1) -> GroundScene:
    """Draw a robot pose in a 6x6 m room and n landmarks on its walls that the camera sees."""
    from .planar import planar_candidate  # planar imports more of the core; keep it lazy
    while True:
        x, y = rng.uniform(-half_range, half_range, 2)
        yaw = rng.uniform(-np.pi, np.pi)
        camera = planar_candidate(x, y, yaw, intrinsics, camera_in_base)
        side = rng.integers(0, 4, draws)
        along = rng.uniform(-3.0, 3.0, draws)
        height = rng.uniform(min_height, 2.5, draws)
        wall = np.where(side % 2 == 0, 3.0, -3.0)
        points = np.where((side < 2)[:, None], np.column_stack((wall, along, height)),
                          np.column_stack((along, wall, height)))
        depth = points @ camera.rotation[2] + camera.translation[2]
        with np.errstate(divide='ignore', invalid='ignore'):
            pixels = camera.project(points)
        seen = ((depth > 0.3) & (pixels[:, 0] > 5) & (pixels[:, 0] < image_size[0] - 5)
                & (pixels[:, 1] > 5) & (pixels[:, 1] < image_size[1] - 5))
        if seen.sum() >= n:
            return GroundScene(float(x), float(y), float(yaw), points[seen][:n],
                               pixels[seen][:n], camera)


def random_room_scene(rng: np.random.Generator, n: int, camera_in_base: np.ndarray, *,
                      intrinsics: Intrinsics = DEFAULT_INTRINSICS,
                      image_size: tuple = (640, 480), room: tuple = (10.0, 8.0, 3.0),
                      margin: float = 1.0, draws: int = 2000,
                      min_depth: float = 0.5) -> GroundScene:
    """
    Draw a robot pose in a room and n landmarks anywhere in its volume that the camera sees.

    The room spans (+-room[0]/2, +-room[1]/2, 0..room[2]); the robot stays ``margin`` from
    the walls. Landmarks fill the volume (not only the walls), so some are near the camera
    and far off-centre: the high-leverage layouts of issue 21.
    """
    from .planar import planar_candidate  # planar imports more of the core; keep it lazy
    half_x, half_y, height = 0.5 * room[0], 0.5 * room[1], room[2]
    while True:
        x = rng.uniform(-half_x + margin, half_x - margin)
        y = rng.uniform(-half_y + margin, half_y - margin)
        yaw = rng.uniform(-np.pi, np.pi)
        camera = planar_candidate(x, y, yaw, intrinsics, camera_in_base)
        points = np.column_stack((rng.uniform(-half_x, half_x, draws),
                                  rng.uniform(-half_y, half_y, draws),
                                  rng.uniform(0.0, height, draws)))
        depth = points @ camera.rotation[2] + camera.translation[2]
        with np.errstate(divide='ignore', invalid='ignore'):
            pixels = camera.project(points)
        seen = ((depth > min_depth) & (pixels[:, 0] > 0.0) & (pixels[:, 0] < image_size[0])
                & (pixels[:, 1] > 0.0) & (pixels[:, 1] < image_size[1]))
        if seen.sum() >= n:
            return GroundScene(float(x), float(y), float(yaw), points[seen][:n],
                               pixels[seen][:n], camera)
