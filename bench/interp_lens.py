"""
A held-out station's pose through a real lens: `python -m bench.interp_lens [--case wall]`.

``darien_stairs`` (a raw fisheye) or ``darien_wall`` (a barrel radtan pinhole), from
../shared/data/sequences (PROVENANCE.md; read as ``bench.structure_lens`` does: tag
corners, reference poses): for held-out stations h (every ``--every``-th view from the
``--window``-th), the views h - window, h - window + step, ..., h + window but h itself
are the known stations with their reference poses, and ``interpolate_pose`` finds h's
pose from its raw pixels with the internals unknown (``model`` shared: one camera), per
lens (stairs: ``distortion`` none, radial2, fisheye2, fisheye3; wall: none, radial1,
radial2), and with the calibration's lens undone and its K given (model calibrated) as
the reference. Figures: the held-out camera centre's distance to the reference (median,
p95 in metres), its NEES (3 dof) against the pose covariance, and the refusals.
Not part of the tests (``test_real_interpolation_lens.py`` checks its figures).
"""

import argparse
from dataclasses import dataclass, field
from pathlib import Path
import sys
import time
from typing import Dict, List, Sequence, Tuple

from bench.structure_lens import (CALIBRATION, EQUIDISTANT, LensFigures, read_sequence,
                                  SEQUENCE)
import numpy as np
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.structure import interpolate_pose, Observations, View
from uncal_localizer.lens import LensCorrection


@dataclass(frozen=True)
class Case:
    """A sequence, its source calibration, the lenses to fit and the default plan."""

    folder: Path
    calibration: LensCorrection
    lenses: Tuple[str, ...]
    window: int
    step: int
    every: int


CASES = {
    'stairs': Case(SEQUENCE, LensCorrection(CALIBRATION, 'equidistant', EQUIDISTANT),
                   ('none', 'radial2', 'fisheye2', 'fisheye3'), 20, 4, 10),
    # cameras.yaml of tagslam_test test_17 (PROVENANCE.md): radtan k1, k2, p1, p2, k3.
    'wall': Case(SEQUENCE.parent / 'darien_wall',
                 LensCorrection(Intrinsics(1506.9, 1506.28, 641.176, 524.495), 'plumb_bob',
                                (-0.233024, 0.217972, 0.000104351, -9.65731e-05, -0.0913426)),
                 ('none', 'radial1', 'radial2'), 100, 20, 20),
}


@dataclass
class HeldOut:
    """Camera-centre errors (m) and NEES of one lens over the held-out stations."""

    distortion: str
    model: str
    errors: Dict[int, float] = field(default_factory=dict)
    nees: Dict[int, float] = field(default_factory=dict)
    refused: Dict[int, str] = field(default_factory=dict)
    seconds: float = 0.0

    # The same statistics of ``errors`` as bench.structure_lens's corner figures.
    median = LensFigures.median
    p95 = LensFigures.p95
    _values = LensFigures._values


def stations(views: Sequence[View], window: int, step: int, every: int
             ) -> List[Tuple[int, List[int]]]:
    """Return (held-out index, known indices) for every ``every``-th view."""
    out = []
    for h in range(window, len(views) - window, every):
        known = [k for k in range(h - window, h + window + 1, step) if k != h]
        out.append((h, known))
    return out


def held_out(views: Sequence[View], plan, distortion: str, model: str = 'shared',
             case: Case = CASES['stairs'], eliminate: bool = False) -> HeldOut:
    """
    Return the figures of one lens ('known': the calibration undone, model calibrated).

    ``eliminate``: interpolate_pose's variable-projection path (eliminate_structure).
    """
    figures = HeldOut(distortion, 'calibrated' if distortion == 'known' else model)
    lens = case.calibration
    if distortion == 'known':
        views = [View(v.rotation, v.translation, v.ids, lens.undistort(v.pixels)) for v in views]
    started = time.perf_counter()
    for h, known in plan:
        target = views[h]
        centre = -target.rotation.T @ target.translation
        try:
            if distortion == 'known':
                found = interpolate_pose([views[k] for k in known],
                                         Observations(target.ids, target.pixels),
                                         model='calibrated', intrinsics=lens.intrinsics,
                                         eliminate_structure=eliminate)
            else:
                found = interpolate_pose([views[k] for k in known],
                                         Observations(target.ids, target.pixels),
                                         model=model, distortion=distortion,
                                         eliminate_structure=eliminate)
        except Exception as error:  # a refusal is a figure too: count it, do not stop
            figures.refused[h] = f'{type(error).__name__}: {error}'
            continue
        error = found.camera_position - centre
        figures.errors[h] = float(np.linalg.norm(error))
        try:
            figures.nees[h] = float(error @ np.linalg.solve(found.covariance[:3, :3], error))
        except np.linalg.LinAlgError:
            figures.nees[h] = float('inf')
    figures.seconds = time.perf_counter() - started
    return figures


def run(views, plan, model: str = 'shared', case: Case = CASES['stairs'],
        eliminate: bool = False) -> List[HeldOut]:
    """Return the figures of every lens of ``case`` and of its known calibration."""
    return [held_out(views, plan, d, model, case, eliminate)
            for d in case.lenses + ('known',)]


def format_rows(rows: Sequence[HeldOut]) -> str:
    """Return the table of ``rows``: all solved stations, then those every lens solved."""
    common = sorted(set.intersection(*(set(r.errors) for r in rows if r.errors)))
    lines = [f'{"distortion":>10} {"model":>10} {"solved":>6} {"refused":>7} {"median m":>9} '
             f'{"p95 m":>8} {"common":>6} {"median m":>9} {"p95 m":>8} {"NEES med":>8} '
             f'{"s":>6}']
    for r in rows:
        if not r.errors:
            lines.append(f'{r.distortion:>10} {r.model:>10} every station refused: '
                         f'{next(iter(r.refused.values()))[:60]}')
            continue
        lines.append(f'{r.distortion:>10} {r.model:>10} {len(r.errors):>6} {len(r.refused):>7} '
                     f'{r.median():>9.4f} {r.p95():>8.4f} {len(common):>6} '
                     f'{r.median(common):>9.4f} {r.p95(common):>8.4f} '
                     f'{np.median(list(r.nees.values())):>8.2f} {r.seconds:>6.1f}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Print the held-out camera-centre errors per lens."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--case', default='stairs', choices=sorted(CASES))
    parser.add_argument('--window', type=int, default=None,
                        help='known stations from h - window to h + window (stairs 20, '
                        'wall 100)')
    parser.add_argument('--step', type=int, default=None,
                        help='their spacing (stairs 4, wall 20)')
    parser.add_argument('--every', type=int, default=None,
                        help='every n-th view is held out (stairs 10, wall 20)')
    parser.add_argument('--model', default='shared', choices=('shared', 'free'))
    parser.add_argument('--eliminate', action='store_true',
                        help='the variable-projection path (eliminate_structure=True; slow)')
    args = parser.parse_args(argv)
    case = CASES[args.case]
    if not (case.folder / 'bag').is_dir():
        print(f'{case.folder} is absent: nothing to measure', file=sys.stderr)
        return 1
    window = case.window if args.window is None else args.window
    step = case.step if args.step is None else args.step
    views, _ = read_sequence(case.folder)
    plan = stations(views, window, step, case.every if args.every is None else args.every)
    print(f'{case.folder.name}: {len(plan)} held-out stations, {len(plan[0][1])} known each '
          f'(window {window}, step {step}), model {args.model}'
          + (', eliminate_structure' if args.eliminate else ''))
    rows = run(views, plan, args.model, case, args.eliminate)
    print(format_rows(rows))
    for r in rows:
        for h, why in list(r.refused.items())[:3]:
            print(f'  {r.distortion} station {h}: {why[:150]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
