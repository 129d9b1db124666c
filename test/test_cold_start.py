"""
Tracker cold starts that one or two landmarks off a plane could make confidently wrong.

One view of a plane leaves two internals of a free camera undetermined; a landmark off the
plane fixes them exactly whatever its pixel, so a mis-identified one there is fitted, not
caught. The simulator's 25 %-wrong-ids room scenario (seed 1) has such a frame: a wall of
15 landmarks, one good landmark 0.9 m off it and two mis-identified ones far off; the free
solve fitted one of them and started 4.7 m away with a 0.24 m sigma (NEES 1.4e5).
"""

import numpy as np
from scipy.stats import chi2

from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.core.validation import thinness_without
from uncal_localizer.simulation.scenarios import build

NEES_LIMIT = float(chi2.ppf(0.999, 3))


def test_thinness_does_not_count_on_one_or_two_landmarks_off_a_plane():
    rng = np.random.default_rng(0)
    wall = np.column_stack((np.zeros(15), rng.uniform(-2, 2, 15), rng.uniform(0, 2, 15)))
    for extra in (1, 2):
        off = np.column_stack((rng.uniform(1, 5, extra), rng.uniform(-2, 2, extra),
                               rng.uniform(0, 2, extra)))
        assert thinness_without(np.vstack((wall, off))) < 1e-12
    off = np.column_stack((rng.uniform(1, 5, 3), rng.uniform(-2, 2, 3), rng.uniform(0, 2, 3)))
    assert thinness_without(np.vstack((wall, off))) > 0.0
    box = rng.uniform(-2, 2, (20, 3))
    assert thinness_without(box) > 0.1


def test_a_wrong_id_off_a_wall_does_not_start_a_confidently_wrong_track():
    scenario = build('outliers', 0.5)
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size, seed=1))
    landmarks = scenario.landmark_map
    nees, starts = [], 0
    for frame in scenario.frames(1):
        index, found = landmarks.lookup(frame.ids)
        points = landmarks.positions[index[found]]
        result = tracker.update(frame.stamp_ns, points, frame.pixels[found])
        if result is None or not result.accepted:
            continue
        starts += result.cold_start
        d = result.camera_position - frame.truth.camera_position
        nees.append(float(d @ np.linalg.solve(result.covariance[:3, :3], d)))
    assert starts >= 1 and len(nees) >= 10
    assert max(nees) < NEES_LIMIT, nees
