"""
Real tag detections with their ids hidden (../shared/data/sequences; skipped when absent).

The undistorted darien sequences (real detections through real lenses, undistorted with
the source calibration; TagSLAM's trajectory as the reference) are read from their MCAP
bags as the localizer reads them; a seeded half of the map's landmarks, or all of them,
are made anonymous, and their detections are given to the pipeline without ids. The
thresholds are the figures measured on them (README, "Anonymous landmarks") with margin.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from uncal_localizer.bags.reader import BagReader
from uncal_localizer.detections.anonymous import MixedDetections
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.localizer_config import landmark_map, pipeline_config
from uncal_localizer.nav.outputs import published_pose
from uncal_localizer.pipeline import LocalizerPipeline
from uncal_localizer.tools import replay

SEQUENCES = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'sequences'
SIZES = {'darien_wall': (1280, 1024), 'darien_stairs': (848, 800)}

pytestmark = pytest.mark.skipif(not SEQUENCES.is_dir(), reason=f'{SEQUENCES} is absent')


def _run(case: str, share: float, every: int = 1, window: slice = slice(None),
         bag: str = 'bag_undistorted', **values) -> dict:
    """Replay ``bag`` (undistorted unless told) with ``share`` of the landmarks anonymous."""
    folder = SEQUENCES / case
    params, given = replay.load_parameters(str(folder / 'map.yaml'), None, 'localizer')
    # The cold start's search budget (2 s by default) is a time, and a loaded machine
    # (the test suites of both environments at once) cut searches a quiet one completes:
    # 330-344 frames published instead of 365. The figures checked here are the search's,
    # not the machine's: it gets a budget no search reaches (the same 365 at 30 s).
    params = {**params, 'image_width': SIZES[case][0], 'image_height': SIZES[case][1],
              'anonymous_time_budget_s': 30.0, **values}
    full = landmark_map(params)
    count = int(round(share * len(full.ids)))
    hidden = np.sort(np.random.default_rng(7).choice(full.ids, count, replace=False))
    pipeline = LocalizerPipeline(replace(full, anonymous_ids=hidden), pipeline_config(params))
    made = right = anonymous = 0
    errors, nees, published = [], [], 0
    with BagReader(str(folder / bag)) as reader:
        topic = reader.topics['/detections']
        read = replay.frame_reader(reader, replay.make_decoder(topic.msgtype, params, given))
        truth = replay._read_truth(reader, '/ground_truth/pose')
        frames = list(reader.raw_messages([topic.name]))[window][::every]
        for raw in frames:
            frame = read(raw)
            secret = np.isin(frame.ids, hidden)
            shown = DetectionFrame(frame.stamp_ns, frame.frame_id, frame.ids[~secret],
                                   frame.pixels[~secret])
            result = pipeline.process_mixed(MixedDetections(shown, frame.pixels[secret], None))
            ids = result.association.landmark_ids
            anonymous += len(ids)
            made += int(np.count_nonzero(ids >= 0))
            right += int(np.count_nonzero((ids >= 0) & (ids == frame.ids[secret])))
            if result.accepted:
                published += 1
                if frame.stamp_ns in truth:
                    true_position = truth[frame.stamp_ns][0]
                    errors.append(float(np.linalg.norm(
                        result.estimate.camera_position - true_position)))
                    nees.append(replay._position_nees(published_pose(result), true_position))
    errors = np.array(errors) if errors else np.zeros(0)
    return {'frames': len(frames), 'published': published, 'made': made, 'right': right,
            'anonymous': anonymous, 'errors': errors,
            'nees': np.array([np.inf if v is None else v for v in nees])}


@pytest.mark.parametrize('case,availability,median,p95', [
    # Measured (tracking, the defaults): stairs 82.8 % of the frames, 0.0044 / 0.0166 m
    # (every landmark identified: 89.3 %, 0.0044 / 0.0177 m); wall 89.1 %, 0.095 / 0.29 m
    # (identified: 98.5 %, 0.103 / 0.27 m). 2,950 of 3,486 and 3,256 of 3,664 anonymous
    # detections associated, one wrong.
    ('darien_stairs', 0.75, 0.01, 0.03),
    ('darien_wall', 0.8, 0.15, 0.45),
])
def test_half_the_real_tags_anonymous_are_tracked(case, availability, median, p95):
    figures = _run(case, 0.5)
    print(case, {k: v for k, v in figures.items() if k not in ('errors', 'nees')},
          np.percentile(figures['errors'], [50, 95]))
    assert figures['published'] >= availability * figures['frames']
    assert np.median(figures['errors']) < median
    assert np.percentile(figures['errors'], 95) < p95
    assert figures['right'] >= 0.995 * figures['made']
    # Before the identified detections conditioned the prediction: 3 % and 10 % associated.
    assert figures['made'] >= 0.75 * figures['anonymous']


def test_all_the_real_tags_anonymous_are_tracked():
    # The invariants index holds 37 coplanar groups of the stairs' 115 landmarks; a frame
    # sees 3-5 tags, mostly on different planes, and a tag's own five points key nothing:
    # the square markers' search (core.association.squares) starts the track, and while
    # the prediction spreads wider than a tag's corners a whole image square matched to a
    # predicted one anchors it (AnonymousAssociator._anchored). Measured: 365 of 431
    # frames published (84.7 %; with ids 89.3 %), error median 3.8 mm, p95 13 mm (17.7
    # with ids), 5,830 of 6,370 detections associated, 0 wrong. Before the anchor 106
    # frames; before the square search none, and before MAX_CLUTTER_SHARE 7 poses
    # 0.3-3.7 m off.
    figures = _run('darien_stairs', 1.0)
    print({k: v for k, v in figures.items() if k not in ('errors', 'nees')},
          np.percentile(figures['errors'], [50, 95, 100]), np.median(figures['nees']),
          np.mean(figures['nees'] > 16.27))
    assert figures['published'] >= 0.8 * figures['frames']
    assert figures['right'] >= 0.995 * figures['made']
    assert figures['made'] >= 0.85 * figures['anonymous']
    assert np.median(figures['errors']) < 0.01
    assert np.percentile(figures['errors'], 95) < 0.03
    assert np.median(figures['nees']) < 2.0


def test_in_frame_mode_each_frame_stands_alone():
    # Frame mode with every id hidden once associated each frame by the last pose: 122 of
    # 4,800 associations wrong over the sequence (a tag's corners swapped, absorbed by the
    # free internals), poses up to 0.35 m off with NEES up to 49 that proposed the same
    # association to the next frame. Each frame now asks the index (measured over the
    # 431 frames: 306 published, 5,330 associations, 0 wrong, NEES mean 1.5, median 0.76).
    # Frames 355-374 held 7 such poses in a row (0.04-0.27 m off, 14 wrong associations).
    figures = _run('darien_stairs', 1.0, window=slice(355, 375), mode='frame')
    print({k: v for k, v in figures.items() if k not in ('errors', 'nees')},
          figures['errors'].round(3), figures['nees'].round(1))
    assert figures['published'] >= 10
    assert figures['right'] == figures['made']
    assert figures['errors'].max() < 0.05
    assert np.median(figures['nees']) < 6.0  # measured 4.2, 0 above 16.27
    assert np.mean(figures['nees'] > 16.27) <= 0.1


def test_at_a_low_frame_rate_new_tracks_anchor_nothing_wrong_nor_understate():
    # Every 4th frame (7.5 Hz): a new track's predicted pixels spread 600-900 px, the true
    # tag fell out of the predicted view and a tag one step away anchored a pose 0.25 m
    # off (7 associations, all wrong; 14 of 1,133 wrong over the sequence before the
    # spacing test of AnonymousAssociator._spaced, 0 after).
    figures = _run('darien_stairs', 1.0, every=4, window=slice(40, 120))
    print({k: v for k, v in figures.items() if k not in ('errors', 'nees')},
          figures['errors'].round(3), figures['nees'].round(1))
    assert figures['made'] >= 100
    assert figures['right'] == figures['made']
    # Each published pose here starts a track: frame mode's pooled variance and
    # correlation factors keep them from understating (NEES mean 4.1; without 7.0), and a
    # start whose frame misfits more than the noise pooled over earlier tracks weighs its
    # own (mean 3.1, max 8.7; with the pooled noise a pose 13 mm off had NEES 18.9).
    assert np.mean(figures['nees']) < 4.5
    assert np.max(figures['nees']) < 16.27


def test_through_the_raw_fisheye_every_tag_anonymous_nothing_wrong():
    # The raw stairs bag (848 x 800, points up to 73 degrees off axis), the lens unknown
    # (distortion auto fits the equidistant lens). Before the cold starts searched through
    # a fisheye lens (core.association.lens_memory, AnonymousAssociator._confirmed): 296
    # of 431 frames, 36 of 4,394 associations wrong (whole tags taken for the one a step
    # away, poses 0.26-1.7 m off, NEES up to 235), 4.7 % of the poses above NEES 16.3.
    # Measured since: 351 published, 5,725 associations, 0 wrong, error median 8.1 mm,
    # p95 43 mm, max 89 mm, NEES mean 0.39, none above 16.3 (every 4th frame: 54 of 108,
    # 980 associations, 0 wrong; before 29, 22 of 465 wrong).
    figures = _run('darien_stairs', 1.0, bag='bag', distortion='auto')
    print({k: v for k, v in figures.items() if k not in ('errors', 'nees')},
          np.percentile(figures['errors'], [50, 95, 100]), np.mean(figures['nees']))
    assert figures['made'] - figures['right'] <= 0.001 * figures['made']
    assert figures['published'] >= 0.75 * figures['frames']
    assert figures['made'] >= 0.8 * figures['anonymous']
    assert np.median(figures['errors']) < 0.012
    assert np.percentile(figures['errors'], 95) < 0.07
    assert figures['errors'].max() < 0.2
    assert np.mean(figures['nees'] > 16.27) <= 0.01


@pytest.mark.parametrize('window,every,values', [
    # Frame mode, each frame a cold start through the lens a frame before fitted: frame
    # 280 published a tag's corners swapped (the free pinhole internals of the undistorted
    # search fitted fx 475 where the lens has 287; 0.95 m off, NEES 40), 283 and 285 a
    # tag's centre taken for its corner. Measured here before: 10 published, 4 of 121
    # wrong, max error 0.95 m; after (the lens held must explain the answer,
    # AnonymousAssociator._lens_explains; no square's centre for a corner, _roles_kept):
    # 8 published, 107 associations, 0 wrong, max 0.037 m. Over the 431 frames: 19 of
    # 5,157 wrong (292 published, NEES mean 23, max error 1.87 m) -> 0 of 5,126 (289,
    # NEES mean 2.2, max 0.10 m).
    (slice(268, 286), 1, {'mode': 'frame'}),
    # Every 2nd frame, tracking: frame 368's pinhole cold start (no lens yet) swapped
    # tag 2's centre and corners (2 wrong, 0.26 m off, NEES 42); before: 9 published,
    # 2 of 132 wrong, max 0.26 m; after: 10, 154, 0 wrong, max 0.019 m. Over the
    # sequence (every 2nd frame): 2 of 2,028 wrong (frame 384: a plumb_bob track auto
    # chose for a start through the fisheye lens swapped a corner and centre; the track
    # now starts in the lens's model) -> 0 of 2,043, 129 published both.
    (slice(360, 392), 2, {}),
])
def test_through_the_raw_fisheye_cold_starts_swap_no_tags(window, every, values):
    figures = _run('darien_stairs', 1.0, every=every, window=window, bag='bag',
                   distortion='auto', **values)
    print({k: v for k, v in figures.items() if k not in ('errors', 'nees')},
          figures['errors'].round(3), figures['nees'].round(1))
    assert figures['made'] >= 100
    assert figures['right'] == figures['made']
    assert figures['published'] >= 0.4 * figures['frames']
    assert figures['errors'].max() < 0.1
