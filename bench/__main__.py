"""Run every benchmark: `python -m bench [--scenes N]`."""

import sys

from bench.pose_core import main

if __name__ == '__main__':
    sys.exit(main())
