"""
Benchmark report: ``python -m bench.report [--out bench_out]`` gathers bench_out/*.json.

Writes REPORT.md (markdown tables of every figure: the peers benchmark in full, with
tracking mode against frame mode on the same frames, and the scale benchmark; the other
benchmarks' JSON flattened, and each benchmark's printed section when
``python -m bench`` captured it into bench_out/sections/), results.json (everything in one
file) and PNG plots: error against n with the bounds, error against noise, time against n,
and the scale curves.
"""

import argparse
import json
import math
from pathlib import Path
import sys

OWN = ('peers', 'scale')
HEADLINE_SIGMA = 1.0
NOISE_N = 12
TRACKING, TRACKING_FRAME = 'uncal_tracking', 'uncal_pipeline'
# Not drawn: the frame-mode pipeline row is the 'uncal' estimator behind the gates.
NOT_PLOTTED = (TRACKING_FRAME,)


def _f(value, scale=1.0, digits=2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    return f'{value * scale:.{digits}f}'


def _pct(value) -> str:
    return '-' if value is None else f'{100.0 * value:.0f}%'


def _cells(figures: dict, layout: str, sigma: float) -> list:
    return [c for c in figures['cells'] if c['layout'] == layout and c['sigma'] == sigma]


def _peers(figures: dict) -> list:
    return [name for name, v in figures['peers'].items() if not v['unavailable']]


def _matrix(figures: dict, layout: str, sigma: float, key: str, title: str) -> list:
    """Rows n, columns peers: ``key`` and the failure rate in brackets."""
    peers = _peers(figures)
    lines = [f'\n**{title}**\n', '| n | ' + ' | '.join(peers) + ' |',
             '|---|' + '---|' * len(peers)]
    for cell in _cells(figures, layout, sigma):
        row = [f"{_f(cell['peers'][p][key])} ({_pct(cell['peers'][p]['failure_rate'])})"
               for p in peers]
        lines.append(f"| {cell['n']} | " + ' | '.join(row) + ' |')
    return lines


def _full(figures: dict, layout: str, sigma: float) -> list:
    lines = [f'\n**{layout}, sigma = {sigma:g} px** (mm, mrad; RMS over non-failed scenes)\n',
             '| n | peer | CRB free mm | CRB cal mm | pos RMS | pos median | RMS/CRB free | '
             'RMS/CRB cal | median/CRB cal | rot RMS mrad | rot median | rot RMS/CRB | '
             'refused | failed |', '|---|---|' + '---|' * 12]
    for cell in _cells(figures, layout, sigma):
        for p in _peers(figures):
            v = cell['peers'][p]
            lines.append(
                f"| {cell['n']} | {p} | {_f(cell['crb_free_pos_rms_m'], 1e3, 1)} | "
                f"{_f(cell['crb_cal_pos_rms_m'], 1e3, 1)} | {_f(v['pos_rms_m'], 1e3, 1)} | "
                f"{_f(v['pos_median_m'], 1e3, 1)} | {_f(v['pos_rms_over_crb_free'])} | "
                f"{_f(v['pos_rms_over_crb_cal'])} | {_f(v['pos_median_over_crb_cal'])} | "
                f"{_f(v['rot_rms_rad'], 1e3)} | {_f(v['rot_median_rad'], 1e3)} | "
                f"{_f(v['rot_rms_over_crb_ref'])} | {_pct(v['refusal_rate'])} | "
                f"{_pct(v['failure_rate'])} |")
    return lines


def _sequences(figures: dict) -> list:
    """Tracking mode against frame mode on the same last frames, every cell."""
    seq = figures.get('sequences')
    if not seq:
        return []
    lines = [f'\n**Tracking mode against frame mode on the same frames** ({TRACKING} vs '
             f"{TRACKING_FRAME}; {seq['scenes_per_cell']} sequences per cell of "
             f"{seq['frames']} frames at {seq['rate_hz']:g} Hz ending at the cell's first "
             f"scenes: {seq['speed_m_s']:g} m/s, zoom {100 * seq['zoom_per_s']:+g} %/s; "
             f"pipeline {seq['pipeline']}). RMS / single-frame CRB of the last frame; "
             'trk/frame: RMS ratio over the scenes neither failed; a failure includes not '
             'published.\n',
             '| layout | n | sigma | trk pos/CRB free | trk pos/CRB cal | frame pos/CRB free | '
             'frame pos/CRB cal | trk rot/CRB | frame rot/CRB | trk/frame pos | '
             'trk/frame rot | failed trk | failed frame | ms/frame trk |',
             '|---|---|---|' + '---|' * 11]
    for cell in figures['cells']:
        t, f = cell['peers'].get(TRACKING), cell['peers'].get(TRACKING_FRAME)
        if t is None or f is None:
            continue
        lines.append(
            f"| {cell['layout']} | {cell['n']} | {cell['sigma']:g} | "
            f"{_f(t['pos_rms_over_crb_free'])} | {_f(t['pos_rms_over_crb_cal'])} | "
            f"{_f(f['pos_rms_over_crb_free'])} | {_f(f['pos_rms_over_crb_cal'])} | "
            f"{_f(t['rot_rms_over_crb_ref'])} | {_f(f['rot_rms_over_crb_ref'])} | "
            f"{_f(t.get('pos_rms_over_frame'))} | {_f(t.get('rot_rms_over_frame'))} | "
            f"{_pct(t['failure_rate'])} | {_pct(f['failure_rate'])} | "
            f"{_f(cell.get('sequences', {}).get('tracking_ms_per_frame'), 1, 1)} |")
    return lines


def _speed(figures: dict) -> list:
    timed = figures.get('speed', {}).values()
    peers = [p for p in _peers(figures) if any(p in per for per in timed)]
    cfg = figures.get('speed_config', {})
    lines = [f"\n**Time per solve, ms (median of {cfg.get('repeats')} repeats, median over "
             f"{cfg.get('scenes')} scenes; box, sigma 1 px; one core). "
             'cold / warm, and x this package (same kind)**\n',
             '| n | ' + ' | '.join(peers) + ' |', '|---|' + '---|' * len(peers)]
    for n, per in figures.get('speed', {}).items():
        row = []
        for p in peers:
            v = per.get(p, {})
            row.append(f"{_f(v.get('cold_ms'), 1, 3)} / {_f(v.get('warm_ms'), 1, 3)} "
                       f"(x{_f(v.get('cold_over_uncal'))} / x{_f(v.get('warm_over_uncal'))})")
        lines.append(f'| {n} | ' + ' | '.join(row) + ' |')
    first = figures.get('first_call_ms', {})
    if first:
        lines.append('\nFirst call in the process (imports, caches cold), ms: ' + ', '.join(
            f'{p} {_f(first.get(p), 1, 1)}' for p in peers))
    return lines


def peers_markdown(figures: dict, full: bool = False) -> str:
    """Return the peers section: headline matrices (and with ``full`` every figure)."""
    lines = ['\n## Peers: accuracy against the Cramér-Rao bounds, failures, speed\n',
             f"{figures['scenes_per_cell']} seeded scenes per cell (seed {figures['seed']}); "
             f"{figures['machine']}. A failure is a refusal or an error > "
             f"{figures['gross_factor']:g}x the free-model CRB (calibrated CRB where the free "
             'one is infinite: planar). RMS over the non-failed scenes.'
             + (f' {TRACKING} and {TRACKING_FRAME}: the first '
                f"{figures['sequences']['scenes_per_cell']} scenes of each cell only (see "
                'the tracking table).' if figures.get('sequences') else '') + '\n',
             '| peer | what |', '|---|---|']
    for name, v in figures['peers'].items():
        what = v['label'] + (f" — **NOT RUN: {v['unavailable']}**" if v['unavailable'] else '')
        lines.append(f'| {name} | {what} |')
    s = HEADLINE_SIGMA
    lines += _matrix(figures, 'box', s, 'pos_rms_over_crb_free',
                     f'Box, sigma {s:g} px: position RMS / free-model CRB (failures)')
    lines += _matrix(figures, 'box', s, 'pos_rms_over_crb_cal',
                     f'Box, sigma {s:g} px: position RMS / calibrated CRB (failures)')
    lines += _matrix(figures, 'box', s, 'rot_rms_over_crb_ref',
                     f'Box, sigma {s:g} px: rotation RMS / free-model CRB (failures)')
    for sigma in sorted({c['sigma'] for c in figures['cells']} - {s}):
        lines += _matrix(figures, 'box', sigma, 'pos_rms_over_crb_free',
                         f'Box, sigma {sigma:g} px: position RMS / free CRB (failures)')
    lines += _matrix(figures, 'thin', s, 'pos_rms_over_crb_cal',
                     'Near-planar (2 cm thick), 1 px: position RMS / calibrated CRB (failures)')
    lines += _matrix(figures, 'planar', s, 'pos_rms_over_crb_cal',
                     'Planar, 1 px: position RMS / calibrated CRB (failures)')
    lines += _matrix(figures, 'outliers', s, 'pos_rms_over_crb_free',
                     '30 % wrong ids, 1 px: position RMS / free CRB of the good ids (failures)')
    lines += _sequences(figures)
    lines += _speed(figures)
    if full:
        lines.append('\n### Every figure\n')
        groups = sorted({(c['layout'], c['sigma']) for c in figures['cells']})
        for layout, sigma in groups:
            lines += _full(figures, layout, sigma)
        reasons = {}
        for cell in figures['cells']:
            for peer, why in cell.get('first_refusal', {}).items():
                reasons.setdefault(peer, why)
        if reasons:
            lines.append('\nFirst refusal seen per peer:\n')
            lines += [f'* {peer}: {why}' for peer, why in reasons.items()]
    return '\n'.join(lines)


def scale_markdown(figures: dict) -> str:
    """Return the scale section (per-frame cost, map size, map load, triangulation)."""
    lines = ['\n## Scale\n', f"{figures['machine']}\n",
             '**Per frame against visible landmarks** (LocalizerPipeline.process, ms; frame '
             'mode cold / warm, tracking mode warm)\n',
             '| visible | frame cold ms | frame warm ms | tracking ms | solve_pose warm ms | '
             'accepted (cold) |', '|---|---|---|---|---|---|']
    for r in figures['visible']:
        lines.append(f"| {r['visible']} | {_f(r['cold_ms'], 1, 3)} | {_f(r['warm_ms'], 1, 3)} |"
                     f" {_f(r.get('tracking_ms'), 1, 3)} | {_f(r['solve_warm_ms'], 1, 3)} | "
                     f"{_pct(r['accepted'])} |")
    lines += ['\n**Per frame against map size** (30 visible ids; ms)\n',
              '| map landmarks | lookup ms | frame warm ms | frame cold ms | tracking ms |',
              '|---|---|---|---|---|']
    for r in figures['map_size']:
        lines.append(f"| {r['landmarks']:,} | {_f(r['lookup_ms'], 1, 4)} | "
                     f"{_f(r['warm_ms'], 1, 3)} | {_f(r['cold_ms'], 1, 3)} | "
                     f"{_f(r.get('tracking_ms'), 1, 3)} |")
    lines += ['\n**Map load time** (s)\n',
              '| map landmarks | from_parameters s | write_params_file s | file bytes | '
              'from_params_file s |', '|---|---|---|---|---|']
    for r in figures['map_load']:
        lines.append(f"| {r['landmarks']:,} | {_f(r['from_parameters_s'], 1, 4)} | "
                     f"{_f(r['write_s'], 1, 3)} | {r['file_bytes']:,} | "
                     f"{_f(r['from_params_file_s'], 1, 3)} |")
    tri = figures.get('triangulation')
    lines.append('\n**Structure triangulation** (core.structure.triangulate, free internals)\n')
    if isinstance(tri, list):
        lines += ['| views | points | observations | time s | iterations | rms px | '
                  'median point error m |', '|---|---|---|---|---|---|---|']
        for r in tri:
            lines.append(f"| {r['views']} | {r['points']} | {r['observations']} | "
                         f"{_f(r['seconds'], 1, 2)} | {r['iterations']} | "
                         f"{_f(r['rms_px'], 1, 3)} | {_f(r['median_error_m'], 1, 4)} |")
    else:
        lines.append(f'{tri}')
    return '\n'.join(lines)


def _style(name: str) -> dict:
    """Draw this package's lines thick and on top (calibrateCamera, also ML, overlaps it)."""
    if name == TRACKING:
        return {'lw': 3.0, 'zorder': 6, 'color': 'tab:cyan'}
    return {'lw': 3.0, 'zorder': 5} if name == 'uncal' else {'lw': 1.2}


def _label(name: str, figures: dict) -> str:
    """Return the legend entry; the tracking line says on how many sequences it stands."""
    if name == TRACKING and figures.get('sequences'):
        return f"{name} ({figures['sequences']['scenes_per_cell']} sequences / cell)"
    return name


def _flatten(value, prefix='') -> list:
    if isinstance(value, dict):
        out = []
        for key, item in value.items():
            out += _flatten(item, f'{prefix}.{key}' if prefix else str(key))
        return out
    if isinstance(value, list) and value and isinstance(value[0], (dict, list)):
        out = []
        for index, item in enumerate(value):
            out += _flatten(item, f'{prefix}[{index}]')
        return out
    return [(prefix, value)]


def _generic(name: str, figures) -> str:
    lines = [f'\n## {name} (bench_out/{name}.json)\n', '| figure | value |', '|---|---|']
    for key, value in _flatten(figures):
        shown = f'{value:.4g}' if isinstance(value, float) else f'{value}'
        lines.append(f'| {key} | {shown} |')
    return '\n'.join(lines)


def _plots(results: dict, out: Path) -> list:
    """Write the PNG plots; return their file names."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    written = []
    peers = results.get('peers')
    if peers:
        names = [name for name in _peers(peers) if name not in NOT_PLOTTED]
        box = _cells(peers, 'box', HEADLINE_SIGMA)
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
        for ax, key, unit, scale in (
                (axes[0], 'pos_rms_m', 'position RMS (mm)', 1e3),
                (axes[1], 'rot_rms_rad', 'rotation RMS (mrad)', 1e3)):
            ns = [c['n'] for c in box]
            for name in names:
                ys = [c['peers'][name][key] for c in box]
                ax.plot(ns, [scale * y if y is not None else float('nan') for y in ys],
                        'o-', label=_label(name, peers), **_style(name))
            kind = 'pos' if key.startswith('pos') else 'rot'
            for model, style in (('free', 'k--'), ('cal', 'k:')):
                ys = [c[f'crb_{model}_{kind}_rms_{"m" if kind == "pos" else "rad"}']
                      for c in box]
                ax.plot(ns, [scale * y if y is not None else float('nan') for y in ys],
                        style, lw=2, label=f'CRB {model}')
            ax.set_xscale('log')
            ax.set_yscale('log')
            ax.set_xlabel('landmarks n')
            ax.set_ylabel(unit)
            ax.set_xticks(ns)
            ax.set_xticklabels([str(n) for n in ns])
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which='both', alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f'Error against n (box layout, sigma {HEADLINE_SIGMA:g} px; RMS over '
                     'non-failed scenes)')
        fig.tight_layout()
        fig.savefig(out / 'peers_error_vs_n.png', dpi=90)
        plt.close(fig)
        written.append('peers_error_vs_n.png')

        fig, ax = plt.subplots(figsize=(7, 4.8))
        noise = [c for c in peers['cells'] if c['layout'] == 'box' and c['n'] == NOISE_N]
        noise.sort(key=lambda c: c['sigma'])
        sig = [c['sigma'] for c in noise]
        for name in names:
            ys = [c['peers'][name]['pos_rms_m'] for c in noise]
            ax.plot(sig, [1e3 * y if y is not None else float('nan') for y in ys], 'o-',
                    label=_label(name, peers), **_style(name))
        for model, style in (('free', 'k--'), ('cal', 'k:')):
            ax.plot(sig, [1e3 * c[f'crb_{model}_pos_rms_m'] for c in noise], style, lw=2,
                    label=f'CRB {model}')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xticks(sig)
        ax.set_xticklabels([f'{s:g}' for s in sig])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel('pixel noise sigma (px)')
        ax.set_ylabel('position RMS (mm)')
        ax.set_title(f'Error against noise (box, n = {NOISE_N})')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / 'peers_error_vs_noise.png', dpi=90)
        plt.close(fig)
        written.append('peers_error_vs_noise.png')

        speed = peers.get('speed', {})
        if speed:
            fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
            ns = [int(n) for n in speed]
            timed = [name for name in names if any(name in per for per in speed.values())]
            for ax, kind in ((axes[0], 'cold'), (axes[1], 'warm')):
                for name in timed:
                    ys = [speed[str(n)].get(name, {}).get(f'{kind}_ms') for n in ns]
                    ax.plot(ns, [y if y is not None else float('nan') for y in ys], 'o-',
                            label=name, **_style(name))
                ax.set_xscale('log')
                ax.set_yscale('log')
                ax.set_xticks(ns)
                ax.set_xticklabels([str(n) for n in ns])
                ax.xaxis.set_minor_formatter(NullFormatter())
                ax.set_xlabel('landmarks n')
                ax.set_title(f'{kind} solve')
                ax.grid(True, which='both', alpha=0.3)
            axes[0].set_ylabel('ms per solve (median, one core)')
            axes[0].legend(fontsize=8)
            fig.tight_layout()
            fig.savefig(out / 'peers_time_vs_n.png', dpi=90)
            plt.close(fig)
            written.append('peers_time_vs_n.png')

    scale = results.get('scale')
    if scale:
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
        vis = scale['visible']
        xs = [r['visible'] for r in vis]
        for key, label in (('cold_ms', 'frame mode cold'), ('warm_ms', 'frame mode warm'),
                           ('tracking_ms', 'tracking mode')):
            axes[0].plot(xs, [r.get(key) for r in vis], 'o-', label=label)
        axes[0].set_xlabel('visible landmarks')
        axes[0].set_ylabel('ms per frame')
        axes[0].set_title('Per-frame cost against visible landmarks')
        ms = scale['map_size']
        xs = [r['landmarks'] for r in ms]
        for key, label in (('warm_ms', 'frame mode warm'), ('cold_ms', 'frame mode cold'),
                           ('tracking_ms', 'tracking mode'), ('lookup_ms', 'id lookup')):
            axes[1].plot(xs, [r.get(key) for r in ms], 'o-', label=label)
        axes[1].set_xlabel('map landmarks (30 visible)')
        axes[1].set_title('Per-frame cost against map size')
        ml = scale['map_load']
        xs = [r['landmarks'] for r in ml]
        for key, label in (('from_parameters_s', 'from_parameters'),
                           ('from_params_file_s', 'from_params_file (YAML)'),
                           ('write_s', 'write_params_file')):
            axes[2].plot(xs, [r[key] for r in ml], 'o-', label=label)
        axes[2].set_xlabel('map landmarks')
        axes[2].set_ylabel('seconds')
        axes[2].set_title('Map load time')
        for ax in axes:
            ax.set_xscale('log')
            ax.set_yscale('log')
            ax.grid(True, which='both', alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / 'scale.png', dpi=90)
        plt.close(fig)
        written.append('scale.png')
    return written


def write_report(out: Path) -> Path:
    """Write REPORT.md, results.json and the plots into ``out``; return the REPORT path."""
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for path in sorted(out.glob('*.json')):
        if path.name == 'results.json':
            continue
        try:
            results[path.stem] = json.loads(path.read_text())
        except ValueError as error:
            results[path.stem] = {'unreadable': str(error)}
    plots = _plots(results, out)
    parts = ['# uncal_localizer benchmark report\n',
             'Generated by `python -m bench.report` from bench_out/*.json (run everything with '
             '`make bench`, or `.venv/bin/python -m bench --quick`).\n']
    parts += [f'![{name}]({name})\n' for name in plots]
    if 'peers' in results:
        parts.append(peers_markdown(results['peers'], full=True))
    if 'scale' in results:
        parts.append(scale_markdown(results['scale']))
    for name, figures in results.items():
        if name not in OWN:
            parts.append(_generic(name, figures))
    sections = out / 'sections'
    if sections.is_dir():
        for path in sorted(sections.glob('*.md')):
            if path.stem in OWN:
                continue
            parts.append(f'\n## Printed output of bench.{path.stem}\n\n```\n'
                         f'{path.read_text().strip()}\n```')
    report = out / 'REPORT.md'
    report.write_text('\n'.join(parts) + '\n')
    (out / 'results.json').write_text(json.dumps(results, indent=1))
    return report


def main(argv=None) -> int:
    """Write the report and print where it is."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    parser.add_argument('--out', default='bench_out')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    report = write_report(Path(args.out))
    print(f'\n## Report\n\nwrote {report}, {report.parent / "results.json"} and the plots')
    return 0


if __name__ == '__main__':
    sys.exit(main())
