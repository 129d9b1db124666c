"""The path breakdown of bench.distortion: which lens auto chose per view, and the errors there."""

import numpy as np
import pytest

# bench/ lives in the source tree only (not installed): skip where it cannot be imported.
distortion = pytest.importorskip('bench.distortion')


def test_paths_split_the_views_by_the_lens_auto_chose():
    """
    Shares add up to one, and on the pinhole path auto's error is the pinhole fit's.

    Brown k1 = -0.15 at n = 12 keeps the pinhole fit on part of the views and frees k1 on
    the rest (bench.distortion's seed: 41 % pinhole on 100 scenes), so both paths appear.
    """
    rows = ('uncal_none', 'uncal_auto', 'uncal_radial1', 'ml_truth')
    cell = distortion.run_cell('brown-0.15', 12, 1.0, 12, 17, rows)
    paths = cell['uncal_auto']['paths']
    assert sum(f['share'] for f in paths.values()) == pytest.approx(1.0)
    assert 'pinhole' in paths and len(paths) >= 2
    assert all(path in ('pinhole', 'refused') or path.split()[0] in ('division', 'plumb_bob')
               for path in paths)
    pinhole = paths['pinhole']
    # auto returns the pinhole cold start of distortion='none' where k1 does not pay.
    assert pinhole['uncal_auto_median_m'] == pytest.approx(pinhole['uncal_none_median_m'])
    assert np.isfinite(pinhole['uncal_radial1_median_m'])
