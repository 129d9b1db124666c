"""
Structure through a real fisheye: `python -m bench.structure_lens`.

``darien_stairs`` (../shared/data/sequences, see its PROVENANCE.md): a T265 fisheye
(equidistant, f 287 px, detections up to 73 degrees off axis) going up a staircase of 23
tags. The tag corners (landmarks 10 T + 1..4; the centres 10 T are intersections of the
distorted corners' diagonals, not images of a point, and are left out) are triangulated
from the reference trajectory's poses (``/ground_truth/pose``, TagSLAM's) with unknown
internals, and compared with the map (``map.yaml``, TagSLAM's tag corners): the median and
p95 corner error in metres, per lens (``distortion`` none, radial2, fisheye1 to fisheye3),
and the calibration's lens undone with its K given (model calibrated) as the reference.
Also on the corners every lens determined (``common``), so fewer points do not flatter one,
and through the structure node's path (``MapBuilder``: keyframes, 60 views a solve, the
export gates).
Not part of the tests (``test_real_structure_fisheye.py`` checks its figures).
"""

import argparse
from dataclasses import dataclass
from pathlib import Path
import sys
import time
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial.transform import Rotation
from uncal_localizer.bags.reader import BagReader
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.structure import triangulate, View
from uncal_localizer.detections.pointcloud import decode_pointcloud
from uncal_localizer.lens import LensCorrection
from uncal_localizer.mapping import MapBuilder, MapBuilderConfig
import yaml

SEQUENCE = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'sequences' / 'darien_stairs'
# The source calibration (cameras.yaml of tagslam_test test_21, PROVENANCE.md).
CALIBRATION = Intrinsics(286.712, 286.784, 420.914, 396.892)
EQUIDISTANT = (-0.006671324837952852, 0.03932977095246315, -0.03556782007217407,
               0.005536118987947702)
LENSES = ('none', 'radial2', 'fisheye1', 'fisheye2', 'fisheye3')


@dataclass(frozen=True)
class LensFigures:
    """Corner errors (m) of one solve against the map."""

    distortion: str
    model: str
    errors: Dict[int, float]
    rms_px: float
    seconds: float
    error: str = ''

    def median(self, ids: Optional[Sequence[int]] = None) -> float:
        """Return the median error over ``ids`` (default all determined corners)."""
        return float(np.median(self._values(ids)))

    def p95(self, ids: Optional[Sequence[int]] = None) -> float:
        """Return the 95th percentile of the error over ``ids`` (default all)."""
        return float(np.percentile(self._values(ids), 95))

    def _values(self, ids) -> np.ndarray:
        chosen = self.errors if ids is None else ids
        return np.array([self.errors[i] for i in chosen])


def read_sequence(folder: Path = SEQUENCE) -> Tuple[List[View], Dict[int, np.ndarray]]:
    """
    Return (views of the corners from the reference poses, map positions by id).

    Only frames with a reference pose and at least 3 corners. The reference pose is the
    camera's in the map (X_map = R X_cam + p), so the view's world->camera pose is
    (R^T, -R^T p).
    """
    truth, detections = {}, {}
    with BagReader(str(folder / 'bag')) as reader:
        for message in reader.messages(['/ground_truth/pose', '/detections']):
            msg = message.msg
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if message.topic == '/detections':
                frame = decode_pointcloud(msg)
                detections[stamp] = (frame.ids, frame.pixels)
            else:
                p, q = msg.pose.position, msg.pose.orientation
                truth[stamp] = (np.array([p.x, p.y, p.z]),
                                Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix())
    landmarks = yaml.safe_load((folder / 'map.yaml').read_text())
    landmarks = landmarks['/**']['ros__parameters']['landmarks']
    positions = dict(zip(landmarks['ids'], np.array(landmarks['positions']).reshape(-1, 3)))
    views = []
    for stamp in sorted(truth):
        if stamp not in detections:
            continue
        ids, pixels = detections[stamp]
        corners = ids % 10 != 0
        if np.count_nonzero(corners) < 3:
            continue
        centre, rotation = truth[stamp]
        views.append(View(rotation.T, -rotation.T @ centre, ids[corners], pixels[corners]))
    return views, positions


def solve(views: Sequence[View], positions: Dict[int, np.ndarray], distortion: str,
          model: str = 'shared') -> LensFigures:
    """Triangulate with unknown internals and ``distortion``; 'known' undoes the calibration."""
    started = time.perf_counter()
    try:
        if distortion == 'known':
            lens = LensCorrection(CALIBRATION, 'equidistant', EQUIDISTANT)
            undistorted = [View(v.rotation, v.translation, v.ids, lens.undistort(v.pixels))
                           for v in views]
            result = triangulate(undistorted, model='calibrated', intrinsics=CALIBRATION)
        else:
            result = triangulate(list(views), model=model, distortion=distortion)
    except Exception as error:  # a refusal is a figure too: report it, do not stop
        return LensFigures(distortion, model, {}, float('nan'),
                           time.perf_counter() - started, f'{type(error).__name__}: {error}')
    errors = {int(i): float(np.linalg.norm(p - positions[i]))
              for i, p in result.positions.items()}
    return LensFigures(distortion, model, errors, result.rms_px, time.perf_counter() - started)


def run(views: Sequence[View], positions: Dict[int, np.ndarray], model: str,
        lenses: Sequence[str] = LENSES) -> List[LensFigures]:
    """Return the figures of every lens in ``lenses`` and of the known calibration."""
    return [solve(views, positions, d, model) for d in lenses] + [
        solve(views, positions, 'known')]


def mapped(views: Sequence[View], positions: Dict[int, np.ndarray], distortion: str,
           model: str = 'shared') -> LensFigures:
    """
    Return the figures of the structure node's path: ``MapBuilder`` fed every view.

    Its defaults otherwise: keyframes, at most 60 views a solve, a landmark exported once
    its baseline and 1-sigma pass (``determined``); two rounds of ``triangulate_ready``.
    """
    started = time.perf_counter()
    builder = MapBuilder(MapBuilderConfig(model=model, distortion=distortion))
    for k, view in enumerate(views):
        builder.add_view(k * 200_000_000, view.rotation, view.translation, view.ids,
                         view.pixels, None)
    errors = []
    for _ in range(2):
        report = builder.triangulate_ready()
        errors.append(report.error)
    found = builder.determined()
    return LensFigures(distortion, f'{model} map',
                       {int(i): float(np.linalg.norm(e.position - positions[i]))
                        for i, e in found.items()}, float('nan'),
                       time.perf_counter() - started,
                       '' if found else '; '.join(e for e in errors if e) or 'no landmark')


def format_rows(rows: Sequence[LensFigures]) -> str:
    """Return the table of ``rows``: all determined corners, then the common ones."""
    solved = [r for r in rows if not r.error]
    common = sorted(set.intersection(*(set(r.errors) for r in solved))) if solved else []
    lines = [f'{"distortion":>10} {"model":>12} {"corners":>7} {"median m":>9} {"p95 m":>8} '
             f'{"common":>6} {"median m":>9} {"p95 m":>8} {"rms px":>7} {"s":>6}']
    for r in rows:
        model = 'calibrated' if r.distortion == 'known' else r.model
        if r.error:
            lines.append(f'{r.distortion:>10} {model:>12} refused: {r.error[:70]}')
            continue
        lines.append(f'{r.distortion:>10} {model:>12} {len(r.errors):>7} {r.median():>9.4f} '
                     f'{r.p95():>8.4f} {len(common):>6} {r.median(common):>9.4f} '
                     f'{r.p95(common):>8.4f} {r.rms_px:>7.2f} {r.seconds:>6.1f}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Print the corner errors per lens (model shared on every view; free on a subset)."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--folder', type=Path, default=SEQUENCE)
    parser.add_argument('--step', type=int, default=1,
                        help='use every step-th view for model shared (default 1: all)')
    parser.add_argument('--free-step', type=int, default=0,
                        help='also model free on every n-th view (slow: about a minute '
                        'per lens at 10); 0 skips it')
    args = parser.parse_args(argv)
    if not (args.folder / 'bag').is_dir():
        print(f'{args.folder} is absent: nothing to measure', file=sys.stderr)
        return 1
    views, positions = read_sequence(args.folder)
    print(f'darien_stairs: {len(views)} views with a reference pose, '
          f'{sum(len(v.ids) for v in views)} corner observations')
    shared = views[::args.step]
    print(f'\nmodel shared, {len(shared)} views:')
    print(format_rows(run(shared, positions, 'shared')))
    print("\nthe structure node's path (MapBuilder, model shared), every view:")
    print(format_rows([mapped(views, positions, d) for d in LENSES]))
    if args.free_step:
        free = views[::args.free_step]
        print(f'\nmodel free, {len(free)} views:')
        print(format_rows(run(free, positions, 'free')))
    return 0


if __name__ == '__main__':
    sys.exit(main())
