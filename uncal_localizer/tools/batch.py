"""
Replay many bags in parallel processes, summarise them, and check them against thresholds.

``replay BAG [BAG ...] --map MAP [--jobs N] [--expect FILE] [--summary-md FILE]
[--summary-json FILE] [--out DIR] [--plot DIR]`` (the replay CLI; :func:`run_cli`).

Each bag is replayed by :func:`uncal_localizer.tools.replay.replay`, exactly as a one-bag run
replays it (same options, same output bag, same figures), in a pool of ``--jobs`` worker
processes (started by a fork server that has imported the heavy modules once; ``--jobs 1``
replays in this process). A worker replays its bags one after another and hands back only
a :class:`BagSummary` (figures, not poses), so its memory does not grow with the number of
bags. Workers inherit the environment, BLAS threads included: OpenBLAS's thread count
changes the last bits of the poses, so a batch equals one-bag runs made with the same
setting, and ``OPENBLAS_NUM_THREADS=1`` is the one to use with ``--jobs`` on a busy
machine (its threads spin when they outnumber free cores: a 300-frame replay took 11.8 s
with the default threads and 0.44 s with one, on a loaded two-core machine). A bag that
cannot be replayed (unreadable, no such topic, a bad map) fails alone, with its reason;
the others still run.

A folder argument that is not itself a bag (no metadata.yaml, no .mcap files directly in
it) stands for the bags inside it (sub-folders that are bags, and loose .mcap / .db3
files). ``{bag}`` and ``{name}`` in ``--map`` and ``--params`` are replaced by each bag's
path and name (``--map '{bag}/map.yaml'`` for bags that carry their map). With several bags,
``--out`` and ``--plot`` are folders that receive ``NAME`` and ``NAME.png`` per bag.

Exit codes (:data:`EXIT_OK`, :data:`EXIT_REGRESSION`, :data:`EXIT_BAD_INPUT`): 0 every bag
replayed and met its expectations; 1 every bag replayed, at least one missed a threshold;
2 bad input: bad arguments or expectations file, or at least one bag could not be
replayed (reported beside the others' figures).
"""

import concurrent.futures
from dataclasses import asdict, dataclass, field, replace
import json
import math
import multiprocessing
import os
from pathlib import Path
import resource
import sys
import time
from typing import Callable, List, Optional, Sequence, Tuple, Union

import numpy as np

from .expectations import (check, ExpectationError, Expectations, gross_errors,
                           load_expectations, Regression)
from .replay import (ErrorStats, format_report, NeesStats, replay, ReplayInputError,
                     ReplayOptions, ReplayReport)
from ..bags.reader import BagError, is_bag, METADATA_FILE

EXIT_OK, EXIT_REGRESSION, EXIT_BAD_INPUT = 0, 1, 2


@dataclass
class BagSummary:
    """One bag's figures from a replay (or why it failed), small enough to pass around."""

    bag: str
    name: str
    ok: bool
    error: str = ''
    frames: int = 0
    published: int = 0
    malformed: int = 0
    availability: float = 0.0
    wall_time_s: float = 0.0
    frames_per_second: float = 0.0
    ground_truth: bool = False
    matched: int = 0
    position_error_m: Optional[ErrorStats] = None
    rotation_error_deg: Optional[ErrorStats] = None
    position_errors: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rotation_errors: np.ndarray = field(default_factory=lambda: np.zeros(0))
    recovered: Tuple[str, ...] = ()
    """What was recovered of each file cut short (the lines replay prints); empty: intact."""
    out: Optional[str] = None
    text: str = ''
    """The report a one-bag replay prints."""
    worker_pid: int = 0
    worker_max_rss_kib: int = 0
    worker_cpu_s: float = 0.0
    """CPU time of the worker process so far (user + system), when the bag finished."""
    regressions: List[Regression] = field(default_factory=list)
    association_correct: Optional[float] = None
    """Anonymous detections: share of the associations right (None: no association truth)."""
    association_recall: Optional[float] = None
    """Share of the true anonymous detections associated correctly (None: no truth)."""
    position_nees: Optional[NeesStats] = None
    """Camera-centre NEES against ground truth (None: no ground truth)."""

    @property
    def gross_errors(self) -> int:
        """Return the estimates off by more than 0.5 m or 5 deg (the default thresholds)."""
        return gross_errors(self.position_errors, self.rotation_errors)

    @property
    def status(self) -> str:
        """Return 'ok', 'REGRESSED' or 'FAILED'."""
        if not self.ok:
            return 'FAILED'
        return 'REGRESSED' if self.regressions else 'ok'


def summarize(options: ReplayOptions, report: ReplayReport) -> BagSummary:
    """Return the summary of a finished replay."""
    stamps = sorted(report.errors)
    check = report.association_truth
    return BagSummary(
        bag=options.bag, name=bag_name(options.bag), ok=True, frames=report.frames,
        published=report.published, malformed=report.malformed,
        availability=report.availability, wall_time_s=report.wall_time_s,
        frames_per_second=report.frames_per_second,
        ground_truth=report.position_error_m is not None, matched=len(report.errors),
        position_error_m=report.position_error_m, rotation_error_deg=report.rotation_error_deg,
        position_errors=np.array([report.errors[s][0] for s in stamps]),
        rotation_errors=np.array([report.errors[s][1] for s in stamps]),
        recovered=tuple(item.describe() for item in report.recovered), out=options.out,
        text=format_report(report),
        association_correct=None if check is None else check.correct,
        association_recall=None if check is None else check.recall,
        position_nees=report.position_nees)


def _worker_figures(summary: BagSummary) -> BagSummary:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    summary.worker_pid = os.getpid()
    summary.worker_max_rss_kib = usage.ru_maxrss
    summary.worker_cpu_s = usage.ru_utime + usage.ru_stime
    return summary


def replay_one(options: ReplayOptions) -> BagSummary:
    """Replay one bag (in a worker); a bag that cannot be replayed gives a failed summary."""
    try:
        report = replay(options)
    except (ReplayInputError, BagError) as error:
        failed = BagSummary(bag=options.bag, name=bag_name(options.bag), ok=False,
                            error=str(error))
        return _worker_figures(failed)
    except Exception as error:  # noqa: B902 - one bag's failure must not stop the batch
        failed = BagSummary(bag=options.bag, name=bag_name(options.bag), ok=False,
                            error=f'internal error: {type(error).__name__}: {error}')
        return _worker_figures(failed)
    return _worker_figures(summarize(options, report))


def bag_name(bag: str) -> str:
    """Return the bag's name: the folder's or the file's without .mcap / .db3."""
    path = Path(bag.rstrip('/') or bag)
    return path.stem if path.suffix in ('.mcap', '.db3') else path.name


def find_bags(arguments: Sequence[str]) -> Tuple[List[str], bool]:
    """
    Return (the bags the arguments name, whether any was a folder of bags).

    An argument that is a bag (a file, a folder with metadata.yaml or with .mcap files)
    is itself; a folder that is not a bag stands for the bags inside it; anything else is
    kept so that replaying it fails with its reason.
    """
    bags, expanded = [], False
    for argument in arguments:
        path = Path(argument)
        if path.is_dir() and not (path / METADATA_FILE).is_file() and not any(
                path.glob('*.mcap')):
            inside = sorted(str(child) for child in path.iterdir()
                            if (child.is_dir() and is_bag(str(child)))
                            or child.suffix in ('.mcap', '.db3'))
            if inside:
                bags.extend(inside)
                expanded = True
                continue
        bags.append(argument)
    return bags, expanded


def _per_bag(template: Optional[str], bag: str) -> Optional[str]:
    if template is None:
        return None
    return template.replace('{bag}', bag.rstrip('/') or bag).replace('{name}', bag_name(bag))


def bag_options(template: ReplayOptions, bags: Sequence[str], many: bool) -> List[ReplayOptions]:
    """Return each bag's ReplayOptions from the command line's (out / plot per bag)."""
    result = []
    for bag in bags:
        name = bag_name(bag)
        out, plot = template.out, template.plot
        if many:
            out = None if out is None else str(Path(out) / name)
            plot = None if plot is None else str(Path(plot) / f'{name}.png')
        result.append(replace(template, bag=bag, out=out, plot=plot,
                              map_file=_per_bag(template.map_file, bag),
                              params_file=_per_bag(template.params_file, bag)))
    return result


# Imported once by the fork server, so that each worker starts warm. Not replay itself:
# `python -m uncal_localizer.tools.replay` is re-run in each worker as its main module, and runpy
# warns when that module was imported before.
_PRELOAD = ['numpy', 'scipy.spatial.transform', 'rosbags.typesys', 'uncal_localizer.pipeline',
            'uncal_localizer.bags.reader', 'uncal_localizer.bags.writer']


def _pool_context():
    """Return the fork-server context (workers forked from a clean process), else spawn."""
    if 'forkserver' in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context('forkserver')
        context.set_forkserver_preload(_PRELOAD)
        return context
    return multiprocessing.get_context('spawn')


def run_batch(options: Sequence[ReplayOptions], jobs: int = 1,
              done: Optional[Callable[[BagSummary], None]] = None) -> List[BagSummary]:
    """
    Replay every bag, ``jobs`` at a time in worker processes; return summaries in order.

    ``done`` is called with each summary as its bag finishes (in finishing order). A
    worker that dies (killed, out of memory) fails the bags it had not returned.
    """
    if jobs < 1:
        raise ValueError(f'jobs must be >= 1, got {jobs}')
    results: List[Optional[BagSummary]] = [None] * len(options)
    if jobs == 1 or len(options) <= 1:
        for index, item in enumerate(options):
            results[index] = replay_one(item)
            if done is not None:
                done(results[index])
        return results
    workers = min(jobs, len(options))
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers,
                                                mp_context=_pool_context()) as pool:
        futures = {pool.submit(replay_one, item): index for index, item in enumerate(options)}
        for future in concurrent.futures.as_completed(futures):
            index = futures[future]
            try:
                results[index] = future.result()
            except Exception as error:  # noqa: B902 - BrokenProcessPool and the like
                item = options[index]
                results[index] = BagSummary(bag=item.bag, name=bag_name(item.bag), ok=False,
                                            error=f'worker process failed: '
                                            f'{type(error).__name__}: {error}')
            if done is not None:
                done(results[index])
    return results


def _number(value: Optional[float], digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return '-'
    return f'{value:.{digits}f}'


def _stat(stats: Optional[ErrorStats], figure: str, digits: int = 4) -> str:
    return '-' if stats is None or stats.count == 0 else _number(getattr(stats, figure), digits)


def _reason(summary: BagSummary) -> str:
    if not summary.ok:
        return 'FAILED: ' + summary.error.splitlines()[0].replace('|', '/')
    if summary.regressions:
        return 'REGRESSED: ' + '; '.join(r.text for r in summary.regressions)
    return 'ok'


def summary_markdown(summaries: Sequence[BagSummary]) -> str:
    """Return the per-bag Markdown table (errors only where ground truth was given)."""
    lines = ['| bag | frames | published | availability | pos median m | pos p95 m | '
             'rot median deg | rot p95 deg | gross errors | frames/s | recovered | status |',
             '|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|']
    for item in summaries:
        if not item.ok:
            lines.append(f'| {item.name} | - | - | - | - | - | - | - | - | - | - | '
                         f'{_reason(item)} |')
            continue
        gross = str(item.gross_errors) if item.ground_truth else '-'
        lines.append(
            f'| {item.name} | {item.frames} | {item.published} | '
            f'{100 * item.availability:.1f} % | {_stat(item.position_error_m, "median")} | '
            f'{_stat(item.position_error_m, "p95")} | '
            f'{_stat(item.rotation_error_deg, "median", 3)} | '
            f'{_stat(item.rotation_error_deg, "p95", 3)} | {gross} | '
            f'{item.frames_per_second:.0f} | {"yes" if item.recovered else "no"} | '
            f'{_reason(item)} |')
    return '\n'.join(lines)


def _stats_json(stats: Optional[Union[ErrorStats, NeesStats]]) -> Optional[dict]:
    if stats is None:
        return None
    return {key: (value if not isinstance(value, float) or math.isfinite(value) else None)
            for key, value in asdict(stats).items()}


def summary_json(summaries: Sequence[BagSummary], wall_time_s: float, jobs: int,
                 exit_code: int) -> dict:
    """Return the summary as a JSON-ready dict: one entry per bag and the totals."""
    bags = []
    for item in summaries:
        bags.append({
            'bag': item.bag, 'name': item.name, 'status': item.status, 'error': item.error,
            'frames': item.frames, 'published': item.published, 'malformed': item.malformed,
            'availability': item.availability, 'ground_truth': item.ground_truth,
            'matched': item.matched, 'position_error_m': _stats_json(item.position_error_m),
            'rotation_error_deg': _stats_json(item.rotation_error_deg),
            'gross_errors': item.gross_errors if item.ground_truth else None,
            'wall_time_s': item.wall_time_s, 'frames_per_second': item.frames_per_second,
            'recovered': bool(item.recovered), 'recovery': list(item.recovered),
            'out': item.out, 'regressions': [asdict(r) for r in item.regressions],
            'association_correct': item.association_correct,
            'association_recall': item.association_recall,
            'position_nees': _stats_json(item.position_nees),
            'worker': {'pid': item.worker_pid, 'max_rss_kib': item.worker_max_rss_kib,
                       'cpu_s': item.worker_cpu_s}})
    frames = sum(item.frames for item in summaries)
    return {'bags': bags, 'totals': {
        'bags': len(summaries), 'failed': sum(not item.ok for item in summaries),
        'regressed': sum(bool(item.regressions) for item in summaries),
        'recovered': sum(bool(item.recovered) for item in summaries),
        'frames': frames, 'jobs': jobs, 'wall_time_s': wall_time_s,
        'frames_per_second': frames / wall_time_s if wall_time_s > 0 else 0.0},
        'exit_code': exit_code}


def exit_code(summaries: Sequence[BagSummary]) -> int:
    """Return 2 if a bag failed, else 1 if one regressed, else 0."""
    if any(not item.ok for item in summaries):
        return EXIT_BAD_INPUT
    return EXIT_REGRESSION if any(item.regressions for item in summaries) else EXIT_OK


def _write(path: str, text: str) -> None:
    target = Path(path)
    if target.parent != Path(''):
        target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text, encoding='utf-8')


def run_cli(args, template: ReplayOptions) -> int:
    """Run the replay CLI over ``args.bags`` (parsed by replay's parser); return the exit code."""
    if args.jobs < 1:
        print(f'replay: --jobs must be >= 1, got {args.jobs}', file=sys.stderr)
        return EXIT_BAD_INPUT
    bags, expanded = find_bags(args.bags)
    many = expanded or len(bags) > 1
    names = {}
    for bag in bags:
        names.setdefault(bag_name(bag), []).append(bag)
    clashes = {name: paths for name, paths in names.items() if len(paths) > 1}
    if clashes:
        name, paths = next(iter(clashes.items()))
        print(f"replay: two bags are named '{name}' ({', '.join(paths)}); their outputs and "
              'summary rows would collide: rename one or replay them apart', file=sys.stderr)
        return EXIT_BAD_INPUT
    expectations: Optional[Expectations] = None
    if args.expect is not None:
        try:
            expectations = load_expectations(args.expect)
        except ExpectationError as error:
            print(f'replay: {error}', file=sys.stderr)
            return EXIT_BAD_INPUT
        unmatched = expectations.unmatched([(bag_name(bag), bag) for bag in bags])
        if unmatched:
            print(f'replay: {args.expect}: no bag matches {", ".join(map(repr, unmatched))} '
                  f'(bags: {", ".join(sorted(names))})', file=sys.stderr)
            return EXIT_BAD_INPUT
    options = bag_options(template, bags, many)
    started = time.perf_counter()
    if many:
        print(f'replaying {len(options)} bags with {min(args.jobs, len(options))} '
              f'job{"s" if args.jobs > 1 else ""}')
        finished = []

        def done(summary: BagSummary) -> None:
            finished.append(summary)
            line = (f'{summary.frames} frames, availability {100 * summary.availability:.1f} '
                    f'%, {summary.frames_per_second:.0f} frames/s' if summary.ok
                    else f'FAILED: {summary.error}')
            print(f'[{len(finished)}/{len(options)}] {summary.name}: {line}', flush=True)
            for text in summary.recovered:
                print(f'  RECOVERED {text}', flush=True)

        summaries = run_batch(options, args.jobs, done)
    else:
        summaries = run_batch(options, 1)
    wall = time.perf_counter() - started
    for item in summaries:
        if item.ok and expectations is not None:
            item.regressions = check(item, expectations)
    code = exit_code(summaries)
    if many:
        print('\n' + summary_markdown(summaries))
        total = sum(item.frames for item in summaries)
        print(f'\n{len(summaries)} bags, {total} frames in {wall:.2f} s '
              f'({total / wall if wall > 0 else 0:.0f} frames/s overall, jobs {args.jobs})')
    else:
        item = summaries[0]
        if item.ok:
            print(item.text)
            if item.out:
                print(f'wrote {item.out}')
    for item in summaries:
        if not item.ok:
            print(f'replay: {item.error}' if not many else
                  f'replay: {item.name} failed: {item.error}', file=sys.stderr)
        for regression in item.regressions:
            print(f'REGRESSION {regression.describe()}')
    if expectations is not None:
        passed = sum(item.ok and not item.regressions for item in summaries)
        print(f'expectations {args.expect}: {passed} of {len(summaries)} bags pass'
              + ('' if code == EXIT_OK else f' (exit {code})'))
    if args.summary_md:
        _write(args.summary_md, summary_markdown(summaries) + '\n')
    if args.summary_json:
        _write(args.summary_json, json.dumps(summary_json(summaries, wall, args.jobs, code),
                                             indent=1) + '\n')
    return code
