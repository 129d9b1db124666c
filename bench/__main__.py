"""Run every benchmark: `python -m bench [--only NAME ...] [--scenes N]`."""

import argparse
import importlib
import sys

# Each module has main(argv) -> int and prints a markdown section of the report.
BENCHMARKS = ('pose_core', 'planar', 'replay', 'node_latency')


def main(argv=None) -> int:
    """Run the selected benchmarks in order; return non-zero if any failed."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--only', nargs='*', choices=BENCHMARKS, default=list(BENCHMARKS))
    args, rest = parser.parse_known_args(argv)
    status = 0
    for name in args.only:
        module = importlib.import_module(f'bench.{name}')
        forwarded = rest if name == 'pose_core' else []
        status |= module.main(forwarded) or 0
    return status


if __name__ == '__main__':
    sys.exit(main())
