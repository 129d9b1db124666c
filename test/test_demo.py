"""The demo's anonymous mode (make demo-anonymous): its association score and bad input."""

from types import SimpleNamespace

import numpy as np
import pytest

from uncal_localizer.simulation.anonymous import anonymize
from uncal_localizer.simulation.scenarios import build
from uncal_localizer.tools import demo


def test_the_summary_scores_the_association_against_the_simulator_truth():
    scenario = build('zoom_steps', 0.2)
    frames = list(scenario.frames(1))
    rng = np.random.default_rng(1)
    ids = scenario.landmark_map.ids
    anonymous = {f.stamp_ns: anonymize(f, rng, ids, scenario.image_size) for f in frames}
    first, second = frames[0].stamp_ns, frames[1].stamp_ns
    truth = anonymous[first].truth_ids
    guessed = truth.copy()
    real = np.flatnonzero(truth >= 0)
    guessed[real[0]] = truth[real[1]]  # one wrong, one left out
    guessed[real[1]] = -1
    run = SimpleNamespace(poses={}, sent_at={}, anonymous=anonymous,
                          associations={first: guessed,
                                        second: np.full(len(anonymous[second].truth_ids), -1)})
    summary = demo._summary(frames, run)
    true_total = len(real) + int(np.count_nonzero(anonymous[second].truth_ids >= 0))
    assert summary['association_wrong'] == 1
    assert summary['association_right'] == len(real) - 2
    assert summary['association_true'] == true_total
    assert summary['poses'] == 0


def test_a_share_outside_zero_one_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        demo.main(['--anonymous-share', '1.5'])
    assert exit_info.value.code == 2
    assert '--anonymous-share must be in (0, 1]' in capsys.readouterr().err
