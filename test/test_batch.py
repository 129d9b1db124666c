"""
Many bags at once: parallel replay equal to one-bag runs, the summary, --expect, failures.

The committed simulator bags (test/data, each with its map.yaml) are replayed as a folder
with ``--jobs 2`` in worker processes and compared with one-bag runs byte for byte (the
output bags; the association topic of an anonymous bag message for message, without the
time it took) and figure for figure; expectations files are checked for the exit code and
for saying which bag regressed and by how much.
"""

import json
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from uncal_localizer.tools import batch, replay
from uncal_localizer.tools.expectations import (check, ExpectationError, gross_errors,
                                                load_expectations)

DATA = Path(__file__).resolve().parent / 'data'
TRUTH = '/ground_truth/pose'
NAMES = ('anonymous_zoom', 'ceiling', 'distorted_zoom', 'dropouts', 'ground_robot',
         'smooth_zoom')
EXAMPLE = str(DATA.parents[1] / 'config' / 'replay_expectations.yaml')  # the README's


def _messages(bag: Path) -> list:
    """Return (topic, log time, raw bytes) of a bag, the association without its timing."""
    found = []
    with AnyReader([bag]) as reader:
        for connection, stamp, raw in reader.messages():
            if connection.topic == '/association':
                msg = reader.deserialize(raw, connection.msgtype)
                values = [(kv.key, kv.value) for status in msg.status for kv in status.values
                          if kv.key != 'association_ms']
                assert len(values) == sum(len(s.values) for s in msg.status) - 1
                found.append((connection.topic, stamp, values))
            else:
                found.append((connection.topic, stamp, bytes(raw)))
    return found


def _single(name: str, out: Path) -> replay.ReplayReport:
    bag = DATA / name
    return replay.replay(replay.ReplayOptions(bag=str(bag), map_file=str(bag / 'map.yaml'),
                                              out=str(out), ground_truth_topic=TRUTH))


def test_a_folder_with_two_jobs_gives_each_bag_what_a_one_bag_run_gives(tmp_path, capsys):
    assert sorted(p.name for p in DATA.iterdir() if p.is_dir()) == list(NAMES)
    out, summary = tmp_path / 'batch', tmp_path / 'summary.json'
    code = replay.main([str(DATA), '--map', '{bag}/map.yaml', '--ground-truth', TRUTH,
                        '--jobs', '2', '--out', str(out), '--summary-json', str(summary),
                        '--summary-md', str(tmp_path / 'summary.md'), '--expect', EXAMPLE])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert 'replaying 6 bags with 2 jobs' in printed
    assert 'expectations' in printed and '6 of 6 bags pass' in printed
    figures = json.loads(summary.read_text())
    rows = {row['name']: row for row in figures['bags']}
    assert list(rows) == list(NAMES) and figures['exit_code'] == 0
    assert figures['totals']['bags'] == 6 and figures['totals']['failed'] == 0
    table = (tmp_path / 'summary.md').read_text()
    for name in NAMES:
        single = _single(name, tmp_path / 'single' / name)
        if single.anonymous_detections:  # the association carries its wall time
            assert _messages(out / name) == _messages(tmp_path / 'single' / name), name
        else:
            for file in ('metadata.yaml', f'{name}.mcap'):
                assert (out / name / file).read_bytes() == (
                    tmp_path / 'single' / name / file).read_bytes(), (name, file)
        row = rows[name]
        assert row['status'] == 'ok' and row['recovered'] is False
        assert (row['frames'], row['published'], row['matched']) == (
            single.frames, single.published, len(single.errors))
        assert row['availability'] == single.availability
        for key, stats in (('position_error_m', single.position_error_m),
                           ('rotation_error_deg', single.rotation_error_deg)):
            assert row[key] == {'median': stats.median, 'p95': stats.p95, 'rms': stats.rms,
                                'count': stats.count}
        errors = np.array(list(single.errors.values()))
        assert row['gross_errors'] == gross_errors(errors[:, 0], errors[:, 1])
        assert row['frames_per_second'] > 0
        assert f'| {name} | {single.frames} | {single.published} | ' in table
        assert f'{name}: {single.frames} frames' in printed


def test_the_batch_runs_in_worker_processes_and_reports_their_memory(tmp_path):
    options = batch.bag_options(
        replay.ReplayOptions(bag='', map_file='{bag}/map.yaml', ground_truth_topic=TRUTH),
        [str(DATA / name) for name in NAMES], many=True)
    summaries = batch.run_batch(options, jobs=2)
    assert [s.name for s in summaries] == list(NAMES)
    pids = {s.worker_pid for s in summaries}
    assert len(pids) <= 2 and batch.os.getpid() not in pids
    assert all(s.ok and s.worker_max_rss_kib > 10_000 for s in summaries)
    with pytest.raises(ValueError, match='jobs'):
        batch.run_batch(options, jobs=0)


def test_an_unreadable_bag_fails_alone_with_its_reason(tmp_path, capsys):
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(b'this is not a bag' * 20)
    missing = tmp_path / 'missing'
    the_map = DATA / 'smooth_zoom' / 'map.yaml'  # ground_robot's is the same file
    code = replay.main([str(DATA / 'smooth_zoom'), str(garbage), str(missing),
                        str(DATA / 'ground_robot'), '--map', str(the_map), '--jobs', '2',
                        '--summary-json', str(tmp_path / 's.json')])
    captured = capsys.readouterr()
    assert code == batch.EXIT_BAD_INPUT
    rows = {row['name']: row for row in json.loads((tmp_path / 's.json').read_text())['bags']}
    assert list(rows) == ['smooth_zoom', 'garbage', 'missing', 'ground_robot']
    assert rows['smooth_zoom']['status'] == rows['ground_robot']['status'] == 'ok'
    assert rows['smooth_zoom']['frames'] == rows['ground_robot']['frames'] == 80
    assert rows['garbage']['status'] == rows['missing']['status'] == 'FAILED'
    assert 'not a readable MCAP file' in rows['garbage']['error']
    assert 'does not exist' in rows['missing']['error']
    assert f'replay: garbage failed: {garbage}: not a readable MCAP file' in captured.err
    assert '| garbage | - |' in captured.out and 'FAILED: ' in captured.out
    assert the_map.read_bytes() == (DATA / 'ground_robot' / 'map.yaml').read_bytes()


def _expect(tmp_path: Path, text: str) -> str:
    path = tmp_path / 'expect.yaml'
    path.write_text(text)
    return str(path)


def _run(tmp_path: Path, expect: str, *bags: str) -> int:
    return replay.main([*(str(DATA / b) for b in bags), '--map', '{bag}/map.yaml',
                        '--ground-truth', TRUTH, '--expect', expect, '--summary-json',
                        str(tmp_path / 's.json')])


def test_expectations_pass_then_name_the_bag_that_regressed_and_by_how_much(
        tmp_path, capsys):
    single = _single('ground_robot', tmp_path / 'single')
    passing = _expect(tmp_path, 'defaults:\n  min_availability: 0.7\n  max_gross_errors: 0\n'
                      "bags:\n  'g*':\n    max_position_median_m: 0.04\n"
                      '  ceiling:\n    max_rotation_p95_deg: 0.6\n    min_frames: 80\n')
    assert _run(tmp_path, passing, 'ground_robot', 'ceiling') == batch.EXIT_OK
    assert 'expectations' in capsys.readouterr().out

    median = single.position_error_m.median
    failing = _expect(tmp_path, "bags:\n  'ground_*':\n    max_position_median_m: "
                      f'{median / 2}\n    min_frames: 100\n')
    assert _run(tmp_path, failing, 'ground_robot', 'ceiling') == batch.EXIT_REGRESSION
    out = capsys.readouterr().out
    line = next(text for text in out.splitlines()
                if text.startswith('REGRESSION ground_robot: position error median'))
    assert f'{median:.4g} m > {median / 2:.4g} m (over by {median / 2:.4g} m, +100 %)' in line
    assert "[max_position_median_m of 'ground_*']" in line
    assert f'REGRESSION ground_robot: {single.frames} frames < 100 (short by 20)' in out
    assert 'REGRESSION ceiling' not in out
    rows = {r['name']: r for r in json.loads((tmp_path / 's.json').read_text())['bags']}
    assert rows['ground_robot']['status'] == 'REGRESSED' and rows['ceiling']['status'] == 'ok'
    assert {r['threshold'] for r in rows['ground_robot']['regressions']} == {
        'max_position_median_m', 'min_frames'}

    # one bag alone: the usual report, then the verdict
    assert _run(tmp_path, failing, 'ground_robot') == batch.EXIT_REGRESSION
    out = capsys.readouterr().out
    assert out.startswith('frames: ') and 'REGRESSION ground_robot' in out


def test_gross_errors_count_what_the_thresholds_say(tmp_path, capsys):
    single = _single('ground_robot', tmp_path / 'single')
    position = np.array([e[0] for e in single.errors.values()])
    limit = float(np.percentile(position, 90))
    expected = int(np.count_nonzero(position > limit))
    assert expected > 0
    text = (f'bags:\n  ground_robot:\n    max_gross_errors: {expected - 1}\n'
            f'    gross_position_m: {limit}\n    gross_rotation_deg: 180\n')
    assert _run(tmp_path, _expect(tmp_path, text), 'ground_robot') == batch.EXIT_REGRESSION
    assert f'{expected} gross errors (> {limit:g} m or > 180 deg) > {expected - 1} (over by 1)' \
        in capsys.readouterr().out
    text = text.replace(f'max_gross_errors: {expected - 1}', f'max_gross_errors: {expected}')
    assert _run(tmp_path, _expect(tmp_path, text), 'ground_robot') == batch.EXIT_OK


def test_error_thresholds_without_ground_truth_fail_rather_than_pass(tmp_path, capsys):
    expect = _expect(tmp_path, 'defaults:\n  max_position_p95_m: 1.0\n')
    code = replay.main([str(DATA / 'ceiling'), '--map', '{bag}/map.yaml', '--expect', expect])
    assert code == batch.EXIT_REGRESSION
    assert 'no ground truth: position error p95 cannot be checked' in capsys.readouterr().out


def test_association_thresholds_check_the_simulated_truth(tmp_path, capsys):
    single = _single('anonymous_zoom', tmp_path / 'single')
    check = single.association_truth
    assert check.frames == single.frames and check.right == single.associated > 0
    assert check.wrong == 0 and 0.8 < check.recall < 1.0
    assert check.true_detections < single.anonymous_detections  # clutter in the bag
    higher = min(1.0, check.recall + 0.05)
    failing = _expect(tmp_path, 'bags:\n  anonymous_zoom:\n    min_association_correct: '
                      f'0.995\n    min_association_recall: {higher}\n')
    assert _run(tmp_path, failing, 'anonymous_zoom') == batch.EXIT_REGRESSION
    out = capsys.readouterr().out
    assert ('REGRESSION anonymous_zoom: true anonymous detections associated '
            f'{100 * check.recall:.2f} % < {100 * higher:.2f} %') in out
    assert 'associations correct' not in out  # 100 % >= 99.5 %
    rows = json.loads((tmp_path / 's.json').read_text())['bags']
    assert rows[0]['association_correct'] == 1.0
    assert rows[0]['association_recall'] == check.recall
    # Without ground truth, or on a bag without anonymous landmarks: cannot be checked.
    expect = _expect(tmp_path, 'defaults:\n  min_association_correct: 0.5\n')
    code = replay.main([str(DATA / 'anonymous_zoom'), str(DATA / 'ceiling'), '--map',
                        '{bag}/map.yaml', '--expect', expect])
    assert code == batch.EXIT_REGRESSION
    out = capsys.readouterr().out
    for name in ('anonymous_zoom', 'ceiling'):
        assert (f'REGRESSION {name}: no association truth: associations correct cannot be '
                'checked') in out


def test_associations_are_scored_against_the_truth_frame_by_frame():
    made = {1: np.array([4, -1, 7, 9]), 2: np.array([3]), 3: np.array([5, 6])}
    truth = {1: np.array([4, 8, 2, -1]), 2: np.array([3]), 3: np.array([5])}
    check = replay._check_associations(made, truth)  # frame 3: detections differ, skipped
    assert (check.frames, check.right, check.wrong, check.true_detections) == (2, 2, 2, 4)
    assert check.correct == 0.5 and check.recall == 0.5
    empty = replay._check_associations({}, truth)
    assert empty.correct == 1.0 and empty.recall == 1.0 and empty.frames == 0


def test_nees_thresholds_catch_a_covariance_that_understates_the_error(tmp_path, capsys):
    nees = _single('ground_robot', tmp_path / 'single').position_nees
    assert nees.count > 0 and 1.0 < nees.mean < 6.0  # honest: 3
    honest = _expect(tmp_path, f'bags:\n  ground_robot:\n    max_position_nees_mean: '
                     f'{2 * nees.mean}\n    max_position_nees_above: 0.02\n')
    assert _run(tmp_path, honest, 'ground_robot') == batch.EXIT_OK
    capsys.readouterr()
    strict = _expect(tmp_path, f'bags:\n  ground_robot:\n    max_position_nees_mean: '
                     f'{nees.mean / 2}\n')
    assert _run(tmp_path, strict, 'ground_robot') == batch.EXIT_REGRESSION
    assert (f'REGRESSION ground_robot: camera-centre NEES mean {nees.mean:.3g} > '
            f'{nees.mean / 2:.3g}') in capsys.readouterr().out
    row = json.loads((tmp_path / 's.json').read_text())['bags'][0]
    assert row['position_nees']['mean'] == pytest.approx(nees.mean)
    assert [r['threshold'] for r in row['regressions']] == ['max_position_nees_mean']
    # Without ground truth the NEES cannot be checked: a regression, not a pass.
    unseen = _expect(tmp_path, 'defaults:\n  max_position_nees_mean: 6\n')
    code = replay.main([str(DATA / 'ceiling'), '--map', '{bag}/map.yaml', '--expect', unseen])
    assert code == batch.EXIT_REGRESSION
    assert 'the NEES cannot be checked' in capsys.readouterr().out


@pytest.mark.parametrize('text, message', [
    ('bags:\n  ceiling:\n    max_median: 1\n', 'unknown threshold(s) max_median'),
    ('bags:\n  ceiling:\n    min_availability: 95\n', 'share from 0 to 1'),
    ('bags:\n  ceiling:\n    min_association_recall: 2\n', 'share from 0 to 1'),
    ('bags:\n  ceiling:\n    max_position_nees_above: 5\n', 'share from 0 to 1'),
    ('bags:\n  ceiling:\n    max_gross_errors: 1.5\n', 'whole number'),
    ('bags:\n  ceiling:\n    max_position_p95_m: fast\n', 'a number >= 0'),
    ('bags:\n  ceiling:\n    allow_recovered: 1\n', 'true or false'),
    ('thresholds: {}\n', 'unknown key(s) thresholds'),
    ('{}\n', 'no thresholds'),
    ('bags:\n  [unclosed\n', 'not YAML'),
    ('bags:\n  nosuchbag:\n    min_frames: 1\n', "no bag matches 'nosuchbag'"),
])
def test_a_bad_expectations_file_is_bad_input_before_any_replay(tmp_path, capsys, text,
                                                                message):
    assert _run(tmp_path, _expect(tmp_path, text), 'ceiling') == batch.EXIT_BAD_INPUT
    captured = capsys.readouterr()
    assert message in captured.err and captured.err.startswith('replay: '), captured.err
    assert not (tmp_path / 's.json').exists()
    with pytest.raises(ExpectationError, match='does not exist'):
        load_expectations(str(tmp_path / 'none.yaml'))


def test_recovered_bags_fail_when_the_expectations_say_so(tmp_path):
    expectations = load_expectations(_expect(tmp_path, 'defaults:\n  allow_recovered: false\n'))
    intact = batch.BagSummary(bag='x', name='x', ok=True, frames=10, availability=1.0)
    cut = batch.BagSummary(bag='x', name='x', ok=True, frames=10, availability=1.0,
                           recovered=('x.mcap: recovered 10 messages; ...',))
    assert check(intact, expectations) == []
    (regression,) = check(cut, expectations)
    assert regression.threshold == 'allow_recovered'


def test_names_that_collide_and_bad_jobs_are_refused(tmp_path, capsys):
    for parent in ('a', 'b'):
        shutil.copytree(DATA / 'ceiling', tmp_path / parent / 'ceiling')
    code = replay.main([str(tmp_path / 'a' / 'ceiling'), str(tmp_path / 'b' / 'ceiling'),
                        '--map', '{bag}/map.yaml'])
    assert code == batch.EXIT_BAD_INPUT
    assert "two bags are named 'ceiling'" in capsys.readouterr().err
    assert replay.main([str(DATA / 'ceiling'), '--map', 'x', '--jobs', '0']) == 2
    assert '--jobs must be >= 1' in capsys.readouterr().err


def test_the_ci_step_as_a_command(tmp_path):
    """The README's CI recipe: the real CLI in a fresh process, exit code and output."""
    expect = _expect(tmp_path, "bags:\n  '*':\n    min_availability: 0.9\n")
    result = subprocess.run(
        [sys.executable, '-m', 'uncal_localizer.tools.replay', str(DATA / 'ceiling'),
         str(DATA / 'dropouts'), '--map', '{bag}/map.yaml', '--ground-truth', TRUTH,
         '--jobs', '2', '--expect', expect, '--summary-md', str(tmp_path / 'summary.md')],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stdout + result.stderr
    assert 'REGRESSION dropouts: availability 81.0 % < 90.0 % (short by 9.0 points)' \
        in result.stdout
    assert 'REGRESSION ceiling' not in result.stdout and 'Warning' not in result.stderr
    assert 'expectations' in result.stdout and '1 of 2 bags pass (exit 1)' in result.stdout
    assert '| dropouts |' in (tmp_path / 'summary.md').read_text()
