"""
Reader for the Oxford VGG multi-view data (Model House, Corridor); ROS-free.

Formats (see PROVENANCE.md next to the data): ``<name>.p3d`` one "x y z" a line;
``<name>.NNN.corners`` one "x y" pixel a line for view NNN; ``<name>.nview-corners`` one
row per 3D point, one column per view, the 0-based corner index or ``*``; ``<name>.NNN.P``
the 3x4 camera matrix. The world frames are mirrored: ``load_vgg`` flips world z (negates
the third column of P and the z of every point), which leaves the projections unchanged
and puts the points in front of the cameras. Poses come from an RQ decomposition of each P
(the given P have skew; it is returned in ``skew`` and left out of ``intrinsics``).
"""

from dataclasses import dataclass
import os
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
from scipy.linalg import rq

from ..core.candidate import Intrinsics

ENV_VAR = 'UNCAL_VGG_DIR'


@dataclass(frozen=True)
class VggView:
    """One view: reference pose (world->camera), internals from RQ, and its observations."""

    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics
    skew: float
    projection: np.ndarray
    ids: np.ndarray
    pixels: np.ndarray


@dataclass(frozen=True)
class VggScene:
    """A scene: reference 3D points (z flipped) and its views."""

    name: str
    points: np.ndarray
    views: Tuple[VggView, ...]

    @property
    def size(self) -> float:
        """Return the largest extent of the reference points (scene size)."""
        return float(np.max(np.ptp(self.points, axis=0)))


def default_root() -> Optional[Path]:
    """Return the data folder: $UNCAL_VGG_DIR, else ../shared/data/vgg beside the repo."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'vgg'


def decompose_projection(projection: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (K with K[2, 2] = 1 and positive diagonal, R proper, t) with P ~ K [R | t]."""
    p = np.asarray(projection, dtype=float)
    if np.linalg.det(p[:, :3]) < 0:
        p = -p
    k, r = rq(p[:, :3])
    signs = np.diag(np.sign(np.diag(k)))
    k, r = k @ signs, signs @ r
    t = np.linalg.solve(k, p[:, 3])
    scale = k[2, 2]
    return k / scale, r, t


def _read_rows(path: Path) -> List[List[str]]:
    return [line.split() for line in path.read_text().splitlines() if line.strip()]


def load_vgg(folder: Path, name: str) -> VggScene:
    """Load ``folder/name.*`` (e.g. folder house, name 'house'; corridor uses 'bt')."""
    folder = Path(folder)
    points = np.array(_read_rows(folder / f'{name}.p3d'), dtype=float)
    points[:, 2] = -points[:, 2]
    table = _read_rows(folder / f'{name}.nview-corners')
    n_views = len(table[0])
    flip = np.diag([1.0, 1.0, -1.0, 1.0])
    views = []
    for k in range(n_views):
        projection = np.array(_read_rows(folder / f'{name}.{k:03d}.P'), dtype=float) @ flip
        kmat, rot, tra = decompose_projection(projection)
        corners = np.array(_read_rows(folder / f'{name}.{k:03d}.corners'), dtype=float)
        ids, pixels = [], []
        for j, row in enumerate(table):
            if row[k] != '*':
                ids.append(j)
                pixels.append(corners[int(row[k])])
        views.append(VggView(rot, tra, Intrinsics(kmat[0, 0], kmat[1, 1], kmat[0, 2],
                                                  kmat[1, 2]),
                             float(kmat[0, 1]), projection, np.array(ids, dtype=int),
                             np.array(pixels, dtype=float).reshape(-1, 2)))
    return VggScene(name, points, tuple(views))
