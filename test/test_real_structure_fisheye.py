"""
A real fisheye (../shared/data/sequences/darien_stairs, skipped when absent): structure.

The tag corners triangulated from the reference trajectory with unknown internals
(``bench.structure_lens``, model shared on all 390 views) against the map. Measured
(median / p95 corner error, m): distortion none 0.110 / 0.397, radial2 0.0054 / 0.0196,
fisheye1 0.0015 / 0.0054, fisheye2 0.0012 / 0.0026, fisheye3 0.0009 / 0.0023; the
calibration's lens undone with its K given 0.0009 / 0.0024. The thresholds are those
figures with margin; before fisheye1 / fisheye2 existed in triangulate the fisheye solve
was refused (unknown distortion).
"""

import pytest

structure_lens = pytest.importorskip('bench.structure_lens')

pytestmark = pytest.mark.skipif(not (structure_lens.SEQUENCE / 'bag').is_dir(),
                                reason=f'{structure_lens.SEQUENCE} is absent')


@pytest.fixture(scope='module')
def figures():
    """Return the figures of every lens (one solve each, about 10 s in all)."""
    views, positions = structure_lens.read_sequence()
    rows = structure_lens.run(views, positions, 'shared', ('radial2', 'fisheye2', 'fisheye3'))
    print(structure_lens.format_rows(rows))
    return {row.distortion: row for row in rows}


def test_the_fisheye_lens_recovers_the_corners_to_the_calibration(figures):
    fisheye, radial, known = figures['fisheye2'], figures['radial2'], figures['known']
    assert not (fisheye.error or radial.error or known.error)
    # Every corner of the map is seen in 2 views or more: all of them are determined.
    assert len(fisheye.errors) >= 90
    common = sorted(set(fisheye.errors) & set(radial.errors))
    assert len(common) >= 88
    # fisheye2 1.2 / 2.6 mm against radial2 5.4 / 19.6 mm (4.5x and 7.5x) on the same
    # corners; the known calibration 0.9 / 2.4 mm.
    assert fisheye.median(common) < 0.0018
    assert fisheye.p95(common) < 0.004
    assert radial.median(common) > 3.0 * fisheye.median(common)
    assert radial.p95(common) > 4.0 * fisheye.p95(common)
    assert fisheye.median() < 1.6 * known.median()
    # Its residuals are the detector's, not the lens's misfit (radial2 1.28 px).
    assert fisheye.rms_px < 0.4 < 1.0 < radial.rms_px


def test_k3_reaches_the_calibration(figures):
    """fisheye3: 0.9 / 2.3 mm, the calibration's 0.9 / 2.4; fisheye2's 1.2 mm is its k1, k2."""
    third, second, known = figures['fisheye3'], figures['fisheye2'], figures['known']
    assert not third.error and len(third.errors) >= 90
    assert third.median() < 1.15 * known.median()
    assert third.median() < 0.85 * second.median()
    assert third.p95() < 0.003


def test_the_structure_node_maps_the_fisheye_with_its_lens():
    """
    The node's path (MapBuilder: keyframes, 60 views a solve, the export gates), shared.

    Measured: fisheye2 exports 76 corners at 1.3 / 3.6 mm, radial2 71 at 6.6 / 38.6 mm
    (fisheye2 1.3 / 3.8 mm on those 71), none 65 at 86 / 306 mm.
    """
    views, positions = structure_lens.read_sequence()
    fisheye = structure_lens.mapped(views, positions, 'fisheye2')
    radial = structure_lens.mapped(views, positions, 'radial2')
    print(structure_lens.format_rows([radial, fisheye]))
    assert not (fisheye.error or radial.error)
    assert len(fisheye.errors) >= 70
    common = sorted(set(fisheye.errors) & set(radial.errors))
    assert fisheye.median() < 0.002 and fisheye.p95() < 0.006
    assert radial.median(common) > 3.0 * fisheye.median(common)
    assert radial.p95(common) > 5.0 * fisheye.p95(common)
