"""
Pass/fail thresholds for replayed bags: ``replay --expect FILE``, ROS-free.

The file (YAML) holds thresholds for every bag (``defaults``) and per bag, by name or by
glob (``fnmatch``, matched against the bag's name and against its path as given)::

    defaults:
      min_availability: 0.90
    bags:
      smooth_zoom:
        max_position_p95_m: 0.15
      'ground_*':
        max_position_median_m: 0.04
        max_gross_errors: 0

Every entry that matches a bag is checked (``defaults`` first, then the patterns in file
order), so a bag meets the strictest of them. Thresholds (all optional):

==========================  ==================================================================
``min_frames``              frames replayed (a bag that got shorter)
``min_availability``        published poses / frames, 0..1
``max_position_median_m``   median position error against ground truth [m]
``max_position_p95_m``      95th percentile position error [m]
``max_rotation_median_deg`` median rotation error [deg]
``max_rotation_p95_deg``    95th percentile rotation error [deg]
``max_gross_errors``        estimates off by more than ``gross_position_m`` (default 0.5 m)
                            or ``gross_rotation_deg`` (default 5°)
``allow_recovered``         false: a bag cut short (recovered) fails
``min_association_correct`` anonymous detections: share of the associations made that name
                            the true landmark, 0..1 (against ``/ground_truth/association``)
``min_association_recall``  share of the true anonymous detections associated correctly, 0..1
``max_position_nees_mean``  mean camera-centre NEES (3 dof; an honest covariance gives 3)
``max_position_nees_above`` share of the estimates whose NEES is above the chi2_3 99.9 %
                            point (16.27; honest: 0.1 %), 0..1
==========================  ==================================================================

A threshold on errors, on NEES (or on associations) fails a bag replayed without ground
truth (or without the association truth of the simulator): it cannot be checked;
nothing passes unseen). A pattern that matches none of the bags, an unknown key or a value
of the wrong type is bad input (:class:`ExpectationError`), found before any bag is
replayed. :func:`check` returns one :class:`Regression` per threshold missed, saying by
how much.
"""

from dataclasses import dataclass, fields
from fnmatch import fnmatchcase
import math
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from ..files.yaml_text import safe_load

DEFAULTS_KEY = 'defaults'
GROSS_POSITION_M = 0.5
GROSS_ROTATION_DEG = 5.0


class ExpectationError(ValueError):
    """The expectations file is missing, unreadable or holds an unknown or bad entry."""


@dataclass(frozen=True)
class Thresholds:
    """One entry's thresholds; None: not checked."""

    min_frames: Optional[int] = None
    min_availability: Optional[float] = None
    max_position_median_m: Optional[float] = None
    max_position_p95_m: Optional[float] = None
    max_rotation_median_deg: Optional[float] = None
    max_rotation_p95_deg: Optional[float] = None
    max_gross_errors: Optional[int] = None
    gross_position_m: float = GROSS_POSITION_M
    gross_rotation_deg: float = GROSS_ROTATION_DEG
    allow_recovered: bool = True
    min_association_correct: Optional[float] = None
    min_association_recall: Optional[float] = None
    max_position_nees_mean: Optional[float] = None
    max_position_nees_above: Optional[float] = None


_INTEGER = ('min_frames', 'max_gross_errors')
_BOOLEAN = ('allow_recovered',)
_SHARES = ('min_availability', 'min_association_correct', 'min_association_recall',
           'max_position_nees_above')


@dataclass(frozen=True)
class Expectation:
    """The thresholds of one entry: ``defaults`` or a bag name / glob."""

    pattern: str
    thresholds: Thresholds

    def matches(self, name: str, path: str) -> bool:
        """Return True when this entry applies to the bag ``name`` at ``path``."""
        if self.pattern == DEFAULTS_KEY:
            return True
        return fnmatchcase(name, self.pattern) or fnmatchcase(path, self.pattern)


@dataclass(frozen=True)
class Regression:
    """One threshold a bag missed."""

    bag: str
    pattern: str
    threshold: str
    value: Optional[float]
    limit: float
    text: str

    def describe(self) -> str:
        """Return 'bag: what, by how much [entry]'."""
        return f"{self.bag}: {self.text} [{self.threshold} of '{self.pattern}']"


@dataclass(frozen=True)
class Expectations:
    """The entries of an expectations file."""

    source: str
    entries: Tuple[Expectation, ...]

    def for_bag(self, name: str, path: str) -> List[Expectation]:
        """Return the entries that apply to a bag."""
        return [entry for entry in self.entries if entry.matches(name, path)]

    def unmatched(self, bags: Sequence[Tuple[str, str]]) -> List[str]:
        """Return the patterns that match none of ``bags`` ((name, path) pairs)."""
        return [entry.pattern for entry in self.entries if entry.pattern != DEFAULTS_KEY
                and not any(entry.matches(name, path) for name, path in bags)]


def _thresholds(where: str, value: Any) -> Thresholds:
    if not isinstance(value, dict):
        raise ExpectationError(f'{where}: expected a mapping of thresholds, got '
                               f'{type(value).__name__}')
    known = {item.name for item in fields(Thresholds)}
    unknown = sorted(set(map(str, value)) - known)
    if unknown:
        raise ExpectationError(f'{where}: unknown threshold(s) {", ".join(unknown)}; known: '
                               + ', '.join(sorted(known)))
    checked: Dict[str, Any] = {}
    for key, item in value.items():
        if key in _BOOLEAN:
            if not isinstance(item, bool):
                raise ExpectationError(f'{where}: {key} must be true or false, got {item!r}')
            checked[key] = item
            continue
        if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(
                item) or item < 0:
            raise ExpectationError(f'{where}: {key} must be a number >= 0, got {item!r}')
        if key in _INTEGER and item != int(item):
            raise ExpectationError(f'{where}: {key} must be a whole number, got {item!r}')
        if key in _SHARES and item > 1:
            raise ExpectationError(f'{where}: {key} is a share from 0 to 1 '
                                   f'(0.95 for 95 %), got {item!r}')
        checked[key] = int(item) if key in _INTEGER else float(item)
    return Thresholds(**checked)


def load_expectations(path: str) -> Expectations:
    """Read an expectations file; raise ExpectationError saying what is wrong."""
    file = Path(path)
    if not file.is_file():
        raise ExpectationError(f'expectations file {path} does not exist')
    try:
        document = safe_load(file.read_text(encoding='utf-8'))
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise ExpectationError(f'{path}: not YAML: {error}') from None
    if not isinstance(document, dict):
        raise ExpectationError(f"{path}: expected a mapping with '{DEFAULTS_KEY}' and/or "
                               "'bags'")
    unknown = sorted(set(map(str, document)) - {DEFAULTS_KEY, 'bags'})
    if unknown:
        raise ExpectationError(f"{path}: unknown key(s) {', '.join(unknown)} (expected "
                               f"'{DEFAULTS_KEY}' and 'bags')")
    entries = []
    if document.get(DEFAULTS_KEY) is not None:
        entries.append(Expectation(DEFAULTS_KEY, _thresholds(
            f'{path}: {DEFAULTS_KEY}', document[DEFAULTS_KEY])))
    bags = document.get('bags') or {}
    if not isinstance(bags, dict):
        raise ExpectationError(f"{path}: 'bags' must map bag names or globs to thresholds")
    for pattern, value in bags.items():
        entries.append(Expectation(str(pattern), _thresholds(f'{path}: bags: {pattern}',
                                                             value)))
    if not entries:
        raise ExpectationError(f'{path}: no thresholds (it would pass every bag)')
    return Expectations(str(path), tuple(entries))


def gross_errors(position_errors: np.ndarray, rotation_errors: np.ndarray,
                 position_m: float = GROSS_POSITION_M,
                 rotation_deg: float = GROSS_ROTATION_DEG) -> int:
    """Return the estimates off by more than ``position_m`` or ``rotation_deg``."""
    position = np.asarray(position_errors, float)
    rotation = np.asarray(rotation_errors, float)
    return int(np.count_nonzero((position > position_m) | (rotation > rotation_deg)))


def _over(value: float, limit: float, unit: str, label: str) -> str:
    relative = f', +{100.0 * (value - limit) / limit:.0f} %' if limit > 0 else ''
    return (f'{label} {value:.4g} {unit} > {limit:.4g} {unit} (over by '
            f'{value - limit:.4g} {unit}{relative})')


def _check_nees(summary: Any, limits: Thresholds, missed: Callable) -> None:
    """Check the camera-centre NEES: a covariance that understates the error regresses."""
    nees = getattr(summary, 'position_nees', None)
    for threshold, figure, text in (
            ('max_position_nees_mean', 'mean', 'camera-centre NEES mean {value:.3g} > {limit:.3g}'
             ' (honest: 3; the covariance understates the error)'),
            ('max_position_nees_above', 'share_above_limit', 'NEES above the chi2_3 99.9 % '
             'point on {value:.2%} of the estimates > {limit:.2%} (honest: 0.1 %)')):
        limit = getattr(limits, threshold)
        if limit is None:
            continue
        if not summary.ground_truth or nees is None or not nees.count:
            missed(threshold, None, limit, 'no ground truth (or no covariance to compare): '
                   'the NEES cannot be checked (give --ground-truth)')
        elif getattr(nees, figure) > limit:
            value = getattr(nees, figure)
            missed(threshold, value, limit, text.format(value=value, limit=limit))


def check(summary: Any, expectations: Expectations) -> List[Regression]:
    """
    Return the thresholds the bag ``summary`` misses (empty: it passes).

    ``summary`` has the fields of :class:`uncal_localizer.tools.batch.BagSummary`: name, bag,
    frames, availability, ground_truth, position_error_m and rotation_error_deg
    (:class:`ErrorStats` or None), position_errors, rotation_errors, recovered and
    position_nees (replay's NeesStats or None).
    """
    found: List[Regression] = []
    for entry in expectations.for_bag(summary.name, summary.bag):
        limits = entry.thresholds

        def missed(threshold: str, value: Optional[float], limit: float, text: str) -> None:
            found.append(Regression(summary.name, entry.pattern, threshold, value, limit,
                                    text))

        if limits.min_frames is not None and summary.frames < limits.min_frames:
            missed('min_frames', summary.frames, limits.min_frames,
                   f'{summary.frames} frames < {limits.min_frames} (short by '
                   f'{limits.min_frames - summary.frames})')
        if (limits.min_availability is not None
                and summary.availability < limits.min_availability):
            missed('min_availability', summary.availability, limits.min_availability,
                   f'availability {100 * summary.availability:.1f} % < '
                   f'{100 * limits.min_availability:.1f} % (short by '
                   f'{100 * (limits.min_availability - summary.availability):.1f} points)')
        if not limits.allow_recovered and summary.recovered:
            missed('allow_recovered', None, 0, 'the bag was cut short and recovered')
        for threshold, stats, figure, unit in (
                ('max_position_median_m', summary.position_error_m, 'median', 'm'),
                ('max_position_p95_m', summary.position_error_m, 'p95', 'm'),
                ('max_rotation_median_deg', summary.rotation_error_deg, 'median', 'deg'),
                ('max_rotation_p95_deg', summary.rotation_error_deg, 'p95', 'deg')):
            limit = getattr(limits, threshold)
            if limit is None:
                continue
            what = 'position' if unit == 'm' else 'rotation'
            if not summary.ground_truth or stats is None:
                missed(threshold, None, limit, f'no ground truth: {what} error {figure} '
                       'cannot be checked (give --ground-truth)')
            elif stats.count == 0:
                missed(threshold, None, limit, f'no estimate to compare with ground truth: '
                       f'{what} error {figure} is undefined')
            elif getattr(stats, figure) > limit:
                missed(threshold, getattr(stats, figure), limit,
                       _over(getattr(stats, figure), limit, unit, f'{what} error {figure}'))
        if limits.max_gross_errors is not None:
            if not summary.ground_truth:
                missed('max_gross_errors', None, limits.max_gross_errors,
                       'no ground truth: gross errors cannot be counted (give '
                       '--ground-truth)')
                continue
            count = gross_errors(summary.position_errors, summary.rotation_errors,
                                 limits.gross_position_m, limits.gross_rotation_deg)
            if count > limits.max_gross_errors:
                missed('max_gross_errors', count, limits.max_gross_errors,
                       f'{count} gross errors (> {limits.gross_position_m:g} m or > '
                       f'{limits.gross_rotation_deg:g} deg) > {limits.max_gross_errors} '
                       f'(over by {count - limits.max_gross_errors})')
        _check_nees(summary, limits, missed)
        for threshold, value, what in (
                ('min_association_correct', getattr(summary, 'association_correct', None),
                 'associations correct'),
                ('min_association_recall', getattr(summary, 'association_recall', None),
                 'true anonymous detections associated')):
            limit = getattr(limits, threshold)
            if limit is None:
                continue
            if value is None:
                missed(threshold, None, limit, f'no association truth: {what} cannot be '
                       'checked (a simulated bag with anonymous landmarks, --ground-truth)')
            elif value < limit:
                missed(threshold, value, limit, f'{what} {100 * value:.2f} % < '
                       f'{100 * limit:.2f} % (short by {100 * (limit - value):.2f} points)')
    return found
