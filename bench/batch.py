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
import statistics
import subprocess
import sys
import tempfile
import time
from typing import List, Sequence

from bench.replay import IMAGE, make_frames, write_bag
from uncal_localizer import batch, replay
from uncal_localizer.bags import reader as bag_reader
from uncal_localizer.bags.reader import BagReader
from uncal_localizer.bags.recovery import needs_recovery
from uncal_localizer.landmark_map import write_params_file

DISTINCT = 4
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

    Both runs get one BLAS thread (the workers of ``--jobs 2`` get it anyway; ``--jobs 1``
    replays in the CLI's own process, which would otherwise start an OpenBLAS thread per
    core and, on a loaded machine, lose far more to them than it gains).
    """
    shutil.rmtree(out, ignore_errors=True)
    summary = out.parent / f'{out.name}.json'
    env = {**os.environ, **dict.fromkeys(batch._BLAS_THREADS, '1')}
    command = [sys.executable, '-m', 'uncal_localizer.replay', *bags, '--map',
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


def recovery_cost(bag: str, replay_seconds: float, rounds: int = 15) -> dict:
    """Return what the recovery check costs an intact bag: alone, and as a read A/B."""
    mcap = next(Path(bag).glob('*.mcap'))
    calls = 200
    started = time.perf_counter()
    for _ in range(calls):
        with open(mcap, 'rb') as stream:
            needs_recovery(stream)
    check_s = (time.perf_counter() - started) / calls
    with_check, without = [], []
    original = bag_reader.needs_recovery
    _read_all(bag)  # warm the page cache
    for _ in range(rounds):
        with_check.append(_read_all(bag))
        bag_reader.needs_recovery = lambda stream: False  # the reader as before recovery
        try:
            without.append(_read_all(bag))
        finally:
            bag_reader.needs_recovery = original
    a, b = statistics.median(with_check), statistics.median(without)
    return {'check_s': check_s, 'check_share_of_replay': check_s / replay_seconds,
            'read_with_check_s': a, 'read_without_check_s': b,
            'read_ratio': a / b, 'rounds': rounds}


def cut_bag_cost(bag: str, folder: Path) -> dict:
    """Return the replay time of a bag cut 64 kB before its end against the intact one."""
    cut = folder / 'cut'
    shutil.copytree(bag, cut)
    mcap = next(cut.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) - 65_536])
    figures = {}
    for name, path in (('intact', bag), ('cut', str(cut))):
        report = replay.replay(replay.ReplayOptions(bag=path, map_file=f'{bag}/map.yaml'))
        figures[name] = {'frames': report.frames, 'wall_time_s': report.wall_time_s,
                         'recovered': report.is_recovered}
    figures['frames_per_second_ratio'] = (
        (figures['cut']['frames'] / figures['cut']['wall_time_s'])
        / (figures['intact']['frames'] / figures['intact']['wall_time_s']))
    return figures


def main(argv=None) -> int:
    """Print the fleet-scale section; write bench_out/batch.json."""
    parser = argparse.ArgumentParser(prog='bench.batch', description=__doc__.split('\n')[1])
    parser.add_argument('--bags', type=int, default=32)
    parser.add_argument('--frames', type=int, default=3000)
    parser.add_argument('--quick', action='store_true', help='8 bags x 1,000 frames')
    parser.add_argument('--out', type=Path, default=Path('bench_out'))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.quick:
        args.bags, args.frames = 8, 1000
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix='uncal_batch_bench_') as name:
        folder = Path(name)
        bags = make_bags(folder / 'bags', args.bags, args.frames)
        one = run(bags, 1, folder / 'out1')
        two = run(bags, 2, folder / 'out2')
        quarter = run(bags[:max(2, args.bags // 4)], 2, folder / 'out3')
        per_bag_s = one['wall_time_s'] / one['bags']
        recovery = recovery_cost(bags[0], per_bag_s)
        cut = cut_bag_cost(bags[0], folder)
    load_after = os.getloadavg()
    speedup = two['frames_per_second'] / one['frames_per_second']
    projected = one['idle_wall_estimate_s'] / two['idle_wall_estimate_s']
    memory = two['worker_max_rss_mib'] / quarter['worker_max_rss_mib']
    figures = {'bags': args.bags, 'frames_per_bag': args.frames, 'cpus': os.cpu_count(),
               'load_average_before': list(load_before), 'load_average_after': list(load_after),
               'jobs_1': one, 'jobs_2': two, 'jobs_2_quarter': quarter,
               'jobs_2_over_jobs_1': speedup, 'jobs_target': JOBS_TARGET,
               'jobs_2_over_jobs_1_idle_estimate': projected,
               'worker_rss_all_over_quarter': memory, 'recovery': recovery, 'cut_bag': cut}
    print(f'\n## Replay at fleet scale ({args.bags} bags x {args.frames:,} frames, 30 landmarks '
          f'a frame, output bags written; {os.cpu_count()} CPUs)\n')
    print(f'load average before {load_before[0]:.2f} / after {load_after[0]:.2f} (1 min): '
          'other processes share these cores, which depresses the --jobs 2 figure\n')
    print('| run | bags | workers | wall s | frames/s | CPU s of the CLI process | CPU s per '
          'worker | worker peak RSS MiB |')
    print('|---|---:|---:|---:|---:|---:|---|---:|')
    for label, item in (('--jobs 1', one), ('--jobs 2', two), ('--jobs 2, a quarter', quarter)):
        workers = ', '.join(f'{value:.1f}' for value in item['worker_cpu_s'])
        print(f"| {label} | {item['bags']} | {item['workers']} | {item['wall_time_s']:.1f} | "
              f"{item['frames_per_second']:,.0f} | {item['cli_process_cpu_s']:.1f} | {workers} | "
              f"{item['worker_max_rss_mib']:.0f} |")
    print(f'\n--jobs 2 / --jobs 1 throughput: {speedup:.2f} x (target >= {JOBS_TARGET}: '
          f"{'met' if speedup >= JOBS_TARGET else 'NOT met'} at this load)")
    print(f'the same from CPU times, for an idle machine (--jobs 1: its CPU time; --jobs 2: '
          f'the CLI process + the fork server start-up + the busiest worker): {projected:.2f} x')
    print(f"worker peak memory, {two['bags']} bags / {quarter['bags']} bags: {memory:.2f} "
          f"(flat: {'yes' if memory <= 1.1 else 'NO'})")
    print(f"recovery check on an intact bag: {1e6 * recovery['check_s']:.0f} us = "
          f"{100 * recovery['check_share_of_replay']:.4f} % of its replay; reading the bag "
          f"with / without the check: {recovery['read_ratio']:.3f} (median of "
          f"{recovery['rounds']}; target <= {1 + RECOVERY_TARGET:.2f}: "
          f"{'met' if recovery['read_ratio'] <= 1 + RECOVERY_TARGET else 'NOT met'})")
    print(f"a bag cut 64 kB short, recovered: {cut['cut']['frames']:,} of "
          f"{cut['intact']['frames']:,} frames at {cut['frames_per_second_ratio']:.2f} x the "
          "intact bag's frames/s")
    args.out.mkdir(exist_ok=True)
    (args.out / 'batch.json').write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
