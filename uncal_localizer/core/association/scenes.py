"""Seeded synthetic rooms of anonymous landmarks on walls and ceiling (tests, bench)."""

from dataclasses import dataclass

import numpy as np

from ..candidate import Candidate, Intrinsics
from ..planar import mount_transform, planar_candidate
from ..synthetic import look_at

# The bench's ground robot: camera 1.2 m up, pitched 0.25 rad up (towards walls and
# ceiling, where the landmarks are).
PLANAR_MOUNT = mount_transform(1.2, tilt=-0.25)

ROOM = (6.0, 4.0, 2.5)  # x, y, z extent in metres, floor at z = 0
WIDE_INTRINSICS = Intrinsics(fx=460.0, fy=450.0, u0=330.0, v0=245.0)
IMAGE_SIZE = (640, 480)


@dataclass(frozen=True)
class AnonymousFrame:
    """Anonymous pixels (shuffled; clutter included) and what they truly are."""

    pixels: np.ndarray
    truth_index: np.ndarray  # (n,) map index per pixel, -1 for clutter
    camera: Candidate
    image_size: tuple


def room_map(rng: np.random.Generator, m: int, room=ROOM) -> np.ndarray:
    """Return (m, 3) landmarks at random on the 4 walls and the ceiling of a room."""
    lx, ly, lz = room
    areas = np.array([lx * lz, lx * lz, ly * lz, ly * lz, lx * ly])
    face = rng.choice(5, size=m, p=areas / areas.sum())
    a, b = rng.uniform(0.05, 0.95, m), rng.uniform(0.1, 0.9, m)
    points = np.zeros((m, 3))
    for i, f in enumerate(face):
        if f == 0:
            points[i] = (a[i] * lx, 0.0, b[i] * lz)
        elif f == 1:
            points[i] = (a[i] * lx, ly, b[i] * lz)
        elif f == 2:
            points[i] = (0.0, a[i] * ly, b[i] * lz)
        elif f == 3:
            points[i] = (lx, a[i] * ly, b[i] * lz)
        else:
            points[i] = (a[i] * lx, b[i] * ly, lz)
    return points


def room_faces(points: np.ndarray, room=ROOM) -> np.ndarray:
    """Return the face (0..4 as in room_map, 5 for none) each room landmark lies on."""
    lx, ly, lz = room
    p = np.asarray(points, dtype=float)
    on = np.column_stack((np.isclose(p[:, 1], 0.0), np.isclose(p[:, 1], ly),
                          np.isclose(p[:, 0], 0.0), np.isclose(p[:, 0], lx),
                          np.isclose(p[:, 2], lz), np.ones(len(p), bool)))
    return np.argmax(on, axis=1)


def anonymous_frame(rng: np.random.Generator, positions: np.ndarray, n: int = 12,
                    clutter: float = 0.3, sigma_px: float = 1.0,
                    intrinsics: Intrinsics = WIDE_INTRINSICS, image_size=IMAGE_SIZE,
                    room=ROOM, max_missed: int = 2, min_off_plane: int = 3,
                    max_tries: int = 100_000, camera_in_base=None) -> AnonymousFrame:
    """
    Draw a camera seeing n..n + max_missed landmarks and keep ``n`` of them.

    At least ``min_off_plane`` kept landmarks lie off the face holding most (fewer leave
    free internals unobservable: solve_pose refuses all-but-one coplanar landmarks).

    Adds round(clutter x n) false detections uniform in the image, pixel noise
    ``sigma_px``, and shuffles, so the order says nothing.

    ``camera_in_base`` (4x4 T_base_camera, ``core.planar.mount_transform``): a ground
    robot instead, base at (x, y, 0) with a random yaw, the camera on that mount.
    """
    width, height = image_size
    lx, ly, lz = room
    for _ in range(max_tries):
        if camera_in_base is not None:
            camera = planar_candidate(rng.uniform(0.5, lx - 0.5), rng.uniform(0.5, ly - 0.5),
                                      rng.uniform(-np.pi, np.pi), intrinsics, camera_in_base)
            rotation = camera.rotation
        else:
            position = np.array([rng.uniform(0.5, lx - 0.5), rng.uniform(0.5, ly - 0.5),
                                 rng.uniform(1.0, 1.8)])
            target = np.array([rng.uniform(0, lx), rng.uniform(0, ly),
                               rng.uniform(0.8, 2.5)])
            if np.linalg.norm(target - position) < 1.5:
                continue
            rotation = look_at(position, target, roll=rng.uniform(-0.3, 0.3))
            camera = Candidate(rotation, -rotation @ position, intrinsics)
        depth = positions @ rotation[2] + camera.translation[2]
        with np.errstate(divide='ignore', invalid='ignore'):
            proj = camera.project(positions)
        seen = np.flatnonzero((depth > 0.3) & (proj[:, 0] > 5) & (proj[:, 0] < width - 5)
                              & (proj[:, 1] > 5) & (proj[:, 1] < height - 5))
        if not n <= len(seen) <= n + max_missed:
            continue
        keep = rng.choice(seen, size=n, replace=False)
        faces = room_faces(positions[keep], room)
        if n - np.bincount(faces).max() < min_off_plane:
            continue  # (nearly) one plane: free internals are (nearly) unobservable
        pixels = proj[keep] + sigma_px * rng.standard_normal((n, 2))
        false = int(round(clutter * n))
        fake = rng.uniform((0.0, 0.0), (width, height), size=(false, 2))
        all_pixels = np.vstack((pixels, fake))
        truth = np.concatenate((keep, np.full(false, -1)))
        order = rng.permutation(len(all_pixels))
        return AnonymousFrame(all_pixels[order], truth[order].astype(np.int64), camera,
                              tuple(image_size))
    raise RuntimeError(f'no camera saw {n} landmarks off one plane in {max_tries} tries')
