"""Run every benchmark: `python -m bench [--only NAME ...] [--quick] [--scenes N]`."""

import argparse
import contextlib
import importlib
import io
from pathlib import Path
import sys

# Each module has main(argv) -> int and prints a markdown section of the report; 'report'
# runs last and gathers bench_out/*.json (and the captured sections) into REPORT.md.
BENCHMARKS = ('pose_core', 'planar', 'tracking', 'walls', 'anonymous', 'replay', 'batch',
              'node_latency', 'load', 'peers', 'distortion', 'scale', 'report')
QUICK_AWARE = ('peers', 'distortion', 'scale', 'batch')


class _Tee(io.TextIOBase):
    """Write to the real stdout and keep a copy."""

    def __init__(self, stream):
        self.stream = stream
        self.copy = io.StringIO()

    def write(self, text):
        self.stream.write(text)
        self.copy.write(text)
        return len(text)

    def flush(self):
        self.stream.flush()


def main(argv=None) -> int:
    """Run the selected benchmarks in order; return non-zero if any failed."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--only', nargs='*', choices=BENCHMARKS, default=list(BENCHMARKS))
    parser.add_argument('--quick', action='store_true',
                        help='short runs of the peers, scale and batch benchmarks')
    parser.add_argument('--sections', default='bench_out/sections',
                        help="where each benchmark's printed section is kept for the report")
    args, rest = parser.parse_known_args(argv)
    sections = Path(args.sections)
    sections.mkdir(parents=True, exist_ok=True)
    status = 0
    for name in args.only:
        module = importlib.import_module(f'bench.{name}')
        forwarded = rest if name == 'pose_core' else []
        if args.quick and name in QUICK_AWARE:
            forwarded = ['--quick']
        tee = _Tee(sys.stdout)
        with contextlib.redirect_stdout(tee):
            try:
                code = module.main(forwarded) or 0
            except Exception as error:  # noqa: B902 - one failing benchmark must not stop the rest
                print(f'\n**bench.{name} failed: {type(error).__name__}: {error}**')
                code = 1
        status |= code
        if name != 'report':
            (sections / f'{name}.md').write_text(tee.copy.getvalue())
    return status


if __name__ == '__main__':
    sys.exit(main())
