"""
Real lenses (../shared/data/sequences, skipped when absent): a held-out station's pose.

``bench.interp_lens``: each held-out station's pose from its raw pixels with the
structure and the internals unknown (``interpolate_pose``, model shared), 10 known
stations around it with their reference poses. Measured (camera-centre error against the
reference, median / p95 in m): darien_stairs (35 stations) none 0.092 / 0.314 (6
refused), radial2 0.013 / 0.080 (1 refused), fisheye2 0.0029 / 0.0094, fisheye3
0.0022 / 0.0089, the calibration's lens undone 0.0029 / 0.0122; darien_wall (13 stations)
none 0.076 / 0.214, radial1 0.0028 / 0.0092, radial2 0.0007 / 0.0016, the calibration
0.0001 / 0.0008. Before ``distortion`` existed in interpolate_pose every lens was refused
(TypeError), and on the stairs the pinhole solves raised IndexError where a corner was
undetermined.
"""

import numpy as np
import pytest

interp_lens = pytest.importorskip('bench.interp_lens')


def _figures(name: str):
    case = interp_lens.CASES[name]
    if not (case.folder / 'bag').is_dir():
        pytest.skip(f'{case.folder} is absent')
    views, _ = interp_lens.read_sequence(case.folder)
    plan = interp_lens.stations(views, case.window, case.step, case.every)
    rows = interp_lens.run(views, plan, 'shared', case)
    print(interp_lens.format_rows(rows))
    return len(plan), {row.distortion: row for row in rows}


def test_the_fisheye_station_is_found_to_the_calibration():
    stations, rows = _figures('stairs')
    fisheye, third, radial, none, known = (rows[d] for d in (
        'fisheye2', 'fisheye3', 'radial2', 'none', 'known'))
    assert stations == 35
    assert len(fisheye.errors) == len(third.errors) == len(known.errors) == stations
    assert fisheye.median() < 0.004 and fisheye.p95() < 0.013
    assert third.median() < 0.003 and third.p95() < 0.012
    assert fisheye.median() < 1.25 * known.median()
    common = sorted(set(fisheye.errors) & set(radial.errors) & set(none.errors))
    assert len(common) >= 25
    assert radial.median(common) > 3.0 * fisheye.median(common)
    assert none.median(common) > 15.0 * fisheye.median(common)
    # The pose covariance: 3-dof NEES against the reference (median of chi2(3) is 2.37).
    assert np.median(list(fisheye.nees.values())) < 4.0


def test_the_barrel_pinhole_station_is_found_with_radial2():
    stations, rows = _figures('wall')
    radial, first, none = rows['radial2'], rows['radial1'], rows['none']
    assert stations == 13
    assert len(radial.errors) == len(first.errors) == stations
    assert radial.median() < 0.0015 and radial.p95() < 0.004
    assert first.median() < 0.005
    assert first.median() > 2.0 * radial.median()
    assert none.median() > 30.0 * radial.median()
    assert np.median(list(radial.nees.values())) < 3.0


def _free(name: str, distortion: str):
    case = interp_lens.CASES[name]
    if not (case.folder / 'bag').is_dir():
        pytest.skip(f'{case.folder} is absent')
    views, _ = interp_lens.read_sequence(case.folder)
    plan = interp_lens.stations(views, case.window, case.step, case.every)
    return len(plan), interp_lens.held_out(views, plan, distortion, 'free', case)


def test_free_internals_before_the_wall_are_refused_and_honest_on_the_stairs():
    """
    A station with its own free internals: refused before a wall, honest off one.

    darien_wall's three tags lie on one plane (thickness 0.0014-0.0025 of their extent):
    before MIN_FREE_THICKNESS, ``radial2`` gave 6 of 13 stations at 0.54 / 5.2 m (median
    / p95) with a camera-centre NEES median of 5.3 (up to 25). Now each of them is
    refused as a plane, or by triangulate on its known stations, as before. The stairs'
    3-D layouts keep most of their stations (``fisheye2``: 17 of 35 at 4.0 / 19.5 mm,
    NEES median 2.24; the thin ones, which gave up to 41 mm, are refused).
    """
    stations, wall = _free('wall', 'radial2')
    assert stations == 13 and not wall.errors
    planes = [why for why in wall.refused.values() if 'nearly on one plane' in why]
    assert len(planes) >= 6, wall.refused
    stations, stairs = _free('stairs', 'fisheye2')
    assert len(stairs.errors) >= 15
    assert stairs.median() < 0.006 and stairs.p95() < 0.025
    assert np.median(list(stairs.nees.values())) < 4.0
