"""
Replay at fleet scale: many bags in worker processes, and what recovery costs intact bags.

``python -m bench.batch [--bags 32] [--frames 3000] [--quick]`` writes BAGS PointCloud2
bags of FRAMES frames (30 landmarks a frame, bench.replay's scene; four distinct bags,
copied), replays them all with the replay CLI, ``--jobs 1`` and ``--jobs 2`` (wall time of
the command, output bags written, one BLAS thread a process), and prints the throughput
of each and their ratio (target >= 1.7 on two cores) and the peak memory of the workers
with a quarter of the bags and with all of them (flat: a ratio near 1). Recovery costs an
intact bag one look at the file's last eight bytes: timed alone against the bag's replay,
and as an A/B of reading the bag with the check and with it switched off (interleaved,
medians). A bag cut short is replayed beside the intact one. The machine's load average
is printed with the figures: other processes on the two cores depress the --jobs 2 ratio.
"""

import argparse
import json
import os
from pathlib import Path
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from typing import List, Sequence

from bench.replay import IMAGE, make_frames, write_bag
from uncal_localizer.bags import reader as bag_reader
from uncal_localizer.bags.reader import BagReader
from uncal_localizer.bags.recovery import needs_recovery
from uncal_localizer.maps.landmark_map import write_params_file
from uncal_localizer.tools import batch, replay

DISTINCT = 4
BLAS_THREADS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')
JOBS_TARGET = 1.7
RECOVERY_TARGET = 0.02


def make_bags(folder: Path, count: int, frames: int) -> List[str]:
    """Write ``count`` bags (each with its map.yaml) under ``folder``; return their paths."""
    originals = []
    for seed in range(min(DISTINCT, count)):
        the_map, items = make_frames(frames, seed=seed)
        path = folder / f'bag_{seed:03d}'
        write_bag(str(path), items)
        write_params_file(str(path / 'map.yaml'), the_map,
                          extra={'image_width': IMAGE[0], 'image_height': IMAGE[1]})
        originals.append(path)
    bags = list(originals)
    for number in range(len(originals), count):
        path = folder / f'bag_{number:03d}'
        shutil.copytree(originals[number % len(originals)], path)
        mcap = path / f'{originals[number % len(originals)].name}.mcap'
        mcap.rename(path / f'{path.name}.mcap')
        metadata = (path / 'metadata.yaml').read_text().replace(
            f'{originals[number % len(originals)].name}.mcap', f'{path.name}.mcap')
        (path / 'metadata.yaml').write_text(metadata)
        bags.append(path)
    return [str(path) for path in bags]


def run(bags: Sequence[str], jobs: int, out: Path) -> dict:
    """
    Replay ``bags`` with the real CLI, ``--jobs`` ``jobs`` (outputs into ``out``).

    Both runs get one BLAS thread per process, as the README advises for ``--jobs``: with
    an OpenBLAS thread per core in each process the workers' threads outnumber the cores,
    and on a loaded machine they spin.
    """
    shutil.rmtree(out, ignore_errors=True)
    summary = out.parent / f'{out.name}.json'
    env = {**os.environ, **dict.fromkeys(BLAS_THREADS, '1')}
    command = [sys.executable, '-m', 'uncal_localizer.tools.replay', *bags, '--map',
               '{bag}/map.yaml', '--out', str(out), '--jobs', str(jobs), '--summary-json',
               str(summary)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if result.returncode != 0:
        raise RuntimeError(f'replay --jobs {jobs} exited {result.returncode}: '
                           f'{result.stderr.strip()[-500:]}')
    rows = json.loads(summary.read_text())['bags']
    frames = sum(row['frames'] for row in rows)
    rss, cpu = {}, {}
    for row in rows:
        pid = row['worker']['pid']
        rss[pid] = max(rss.get(pid, 0), row['worker']['max_rss_kib'])
        cpu[pid] = max(cpu.get(pid, 0.0), row['worker']['cpu_s'])
    # the CLI's own process (the fork server and its workers are not waited for by it)
    total_cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    if jobs == 1:
        idle = total_cpu
    else:  # serial: the CLI's process, the fork server's imports; then the busiest worker
        idle = total_cpu + fork_server_cpu_s(env) + max(cpu.values())
    return {'bags': len(bags), 'jobs': jobs, 'frames': frames, 'wall_time_s': wall,
            'frames_per_second': frames / wall, 'workers': len(rss),
            'worker_max_rss_mib': max(rss.values()) / 1024.0,
            'cli_process_cpu_s': total_cpu, 'worker_cpu_s': sorted(cpu.values()),
            'idle_wall_estimate_s': idle,
            'published': sum(row['published'] for row in rows)}


def fork_server_cpu_s(env: dict) -> float:
    """Return the CPU time of a process importing what the batch's fork server imports."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    imports = '; '.join(f'import {name}' for name in batch._PRELOAD)
    subprocess.run([sys.executable, '-c', imports], env=env, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def _read_all(bag: str) -> float:
    started = time.perf_counter()
    with BagReader(bag) as reader:
        for _ in reader.raw_messages():
            pass
    return time.perf_counter() - started


def _fastest_pair(first: str, second: str, rounds: int) -> tuple:
    """Return the fastest of ``rounds`` reads of each bag, read in ABBA order."""
    times = {first: [], second: []}
    _read_all(first)
    _read_all(second)  # warm the page cache
    for number in range(rounds):
        order = (first, second) if number % 2 == 0 else (second, first)
        for bag in order:
            times[bag].append(_read_all(bag))
    return min(times[first]), min(times[second])


def recovery_cost(bag: str, replay_seconds: float, rounds: int = 41) -> dict:
    """
    Return what the recovery check costs an intact bag: alone, and as a read A/B.

    The A/B reads the bag with the check and with it switched off (the reader as before
    recovery existed), ABBA, and keeps the fastest read of each: the least disturbed by
    the other processes on the machine.
    """
    mcap = next(Path(bag).glob('*.mcap'))
    calls = 200
    started = time.perf_counter()
    for _ in range(calls):
        with open(mcap, 'rb') as stream:
            needs_recovery(stream)
    check_s = (time.perf_counter() - started) / calls
    original = bag_reader.needs_recovery
    times = {True: [], False: []}
    _read_all(bag)  # warm the page cache
    for number in range(rounds):
        for checked in ((True, False) if number % 2 == 0 else (False, True)):
            if not checked:
                bag_reader.needs_recovery = lambda stream: False
            try:
                times[checked].append(_read_all(bag))
            finally:
                bag_reader.needs_recovery = original
    a, b = min(times[True]), min(times[False])
    return {'check_s': check_s, 'check_share_of_replay': check_s / replay_seconds,
            'check_share_of_read': check_s / b,
            'read_with_check_s': a, 'read_without_check_s': b,
            'read_ratio': a / b, 'rounds': rounds}


def cut_bag_cost(bag: str, folder: Path, rounds: int = 7) -> dict:
    """Return a replay of the bag cut 64 kB before its end, and its read time per message."""
    cut = folder / 'cut'
    shutil.copytree(bag, cut)
    mcap = next(cut.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) - 65_536])
    figures = {}
    for name, path in (('intact', bag), ('cut', str(cut))):
        report = replay.replay(replay.ReplayOptions(bag=path, map_file=f'{bag}/map.yaml'))
        with BagReader(path) as reader:
            messages = sum(1 for _ in reader.raw_messages())
        figures[name] = {'frames': report.frames, 'published': report.published,
                         'recovered': report.is_recovered, 'messages': messages}
    intact_s, cut_s = _fastest_pair(bag, str(cut), rounds)
    figures['read_s'] = {'intact': intact_s, 'cut': cut_s}
    figures['read_per_message_ratio'] = ((cut_s / figures['cut']['messages'])
                                         / (intact_s / figures['intact']['messages']))
    return figures


def main(argv=None) -> int:
    """Print the fleet-scale section; write bench_out/batch.json."""
    parser = argparse.ArgumentParser(prog='bench.batch', description=__doc__.split('\n')[1])
    parser.add_argument('--bags', type=int, default=32)
    parser.add_argument('--frames', type=int, default=3000)
    parser.add_argument('--quick', action='store_true', help='8 bags x 1,000 frames')
    parser.add_argument('--out', type=Path, default=Path('bench_out'))
    parser.add_argument('--recovery-only', action='store_true',
                        help='only the recovery figures (one bag of FRAMES frames)')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.quick:
        args.bags, args.frames = 8, 1000
    load_before = os.getloadavg()
    figures = {'bags': args.bags, 'frames_per_bag': args.frames, 'cpus': os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix='uncal_batch_bench_') as name:
        folder = Path(name)
        bags = make_bags(folder / 'bags', 1 if args.recovery_only else args.bags, args.frames)
        if args.recovery_only:
            started = time.perf_counter()
            replay.replay(replay.ReplayOptions(bag=bags[0], map_file=f'{bags[0]}/map.yaml',
                                               out=str(folder / 'out0')))
            per_bag_s = time.perf_counter() - started
        else:
            figures.update(batch_figures(bags, folder))
            per_bag_s = figures['jobs_1']['wall_time_s'] / len(bags)
        figures['recovery'] = recovery_cost(bags[0], per_bag_s)
        figures['cut_bag'] = cut_bag_cost(bags[0], folder)
    figures['load_average_before'] = list(load_before)
    figures['load_average_after'] = list(os.getloadavg())
    print_figures(figures, args.recovery_only)
    args.out.mkdir(exist_ok=True)
    name = 'batch_recovery.json' if args.recovery_only else 'batch.json'
    (args.out / name).write_text(json.dumps(figures, indent=2))
    return 0


def batch_figures(bags: Sequence[str], folder: Path) -> dict:
    """Return the --jobs 1 / --jobs 2 runs of ``bags`` and their ratios."""
    one = run(bags, 1, folder / 'out1')
    two = run(bags, 2, folder / 'out2')
    quarter = run(bags[:max(2, len(bags) // 4)], 2, folder / 'out3')
    return {'jobs_1': one, 'jobs_2': two, 'jobs_2_quarter': quarter,
            'jobs_2_over_jobs_1': two['frames_per_second'] / one['frames_per_second'],
            'jobs_target': JOBS_TARGET,
            'jobs_2_over_jobs_1_idle_estimate': (one['idle_wall_estimate_s']
                                                 / two['idle_wall_estimate_s']),
            'worker_rss_all_over_quarter': (two['worker_max_rss_mib']
                                            / quarter['worker_max_rss_mib'])}


def print_figures(figures: dict, recovery_only: bool) -> None:
    """Print the benchmark's Markdown section."""
    before, after = figures['load_average_before'][0], figures['load_average_after'][0]
    if recovery_only:
        print(f"\n## Recovery on intact and cut bags ({figures['frames_per_bag']:,} frames)\n")
    else:
        print(f"\n## Replay at fleet scale ({figures['bags']} bags x "
              f"{figures['frames_per_bag']:,} frames, 30 landmarks a frame, output bags "
              f"written; {figures['cpus']} CPUs)\n")
    print(f'load average before {before:.2f} / after {after:.2f} (1 min): other processes '
          'share these cores, which depresses the --jobs 2 figure\n')
    if not recovery_only:
        one, two = figures['jobs_1'], figures['jobs_2']
        quarter = figures['jobs_2_quarter']
        print('| run | bags | workers | wall s | frames/s | CPU s of the CLI process | '
              'CPU s per worker | worker peak RSS MiB |')
        print('|---|---:|---:|---:|---:|---:|---|---:|')
        for label, item in (('--jobs 1', one), ('--jobs 2', two),
                            ('--jobs 2, a quarter', quarter)):
            workers = ', '.join(f'{value:.1f}' for value in item['worker_cpu_s'])
            print(f"| {label} | {item['bags']} | {item['workers']} | "
                  f"{item['wall_time_s']:.1f} | {item['frames_per_second']:,.0f} | "
                  f"{item['cli_process_cpu_s']:.1f} | {workers} | "
                  f"{item['worker_max_rss_mib']:.0f} |")
        speedup = figures['jobs_2_over_jobs_1']
        print(f'\n--jobs 2 / --jobs 1 throughput: {speedup:.2f} x (target >= {JOBS_TARGET}: '
              f"{'met' if speedup >= JOBS_TARGET else 'NOT met'} at this load)")
        print('the same from CPU times, for an idle machine (--jobs 1: its CPU time; --jobs 2: '
              'the CLI process + the fork server start-up + the busiest worker): '
              f"{figures['jobs_2_over_jobs_1_idle_estimate']:.2f} x")
        memory = figures['worker_rss_all_over_quarter']
        print(f"worker peak memory, {two['bags']} bags / {quarter['bags']} bags: {memory:.2f} "
              f"(flat: {'yes' if memory <= 1.1 else 'NO'})")
    recovery, cut = figures['recovery'], figures['cut_bag']
    share = recovery['check_share_of_replay']
    print(f"what recovery costs an intact bag: its check, {1e6 * recovery['check_s']:.0f} us "
          f"= {100 * share:.4f} % of the bag's replay (target <= {100 * RECOVERY_TARGET:.0f} "
          f"%: {'met' if share <= RECOVERY_TARGET else 'NOT met'}), "
          f"{100 * recovery['check_share_of_read']:.2f} % of reading it alone; reading the "
          f"bag with / without the check: {recovery['read_ratio']:.3f} (fastest of "
          f"{recovery['rounds']} reads of {1e3 * recovery['read_without_check_s']:.0f} ms "
          'each, ABBA)')
    print(f"a bag cut 64 kB short: {cut['cut']['frames']:,} of {cut['intact']['frames']:,} "
          f"frames recovered and replayed ({cut['cut']['published']:,} poses); reading it "
          f"costs {cut['read_per_message_ratio']:.2f} x the intact bag's time per message")


if __name__ == '__main__':
    sys.exit(main())
