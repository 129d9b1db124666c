"""
Console-script entry points of the nodes and of replay: one BLAS thread by default.

The nodes solve small matrices (a few dozen rows) per frame. OpenBLAS starts one thread per
core when it loads, and on a machine whose cores are busy with other processes those
threads spin and wait on each other (bench.node_latency, tracking mode at 30 Hz on a loaded
2-core machine: p50 201 ms with them, 4.7 ms with one thread; README, "BLAS threads"). So the
executables run with ``OPENBLAS_NUM_THREADS=1`` and ``OMP_NUM_THREADS=1`` unless the user
set a thread count of their own: any of the variables OpenBLAS reads
(``OPENBLAS_NUM_THREADS``, ``GOTO_NUM_THREADS``, ``OMP_NUM_THREADS``) present in the
environment, even empty, leaves the whole environment as it is
(``OPENBLAS_NUM_THREADS=0`` is OpenBLAS's own default, a thread per core).

OpenBLAS reads the variables once, when numpy loads it. The console scripts import this
module through the package, whose API loads lazily (uncal_localizer/__init__.py), so numpy
is not loaded yet and setting the variables is enough. Started as ``python -m
uncal_localizer.nodes.localizer`` the node module has loaded numpy before its ``__main__``
block calls limit_blas_threads, and the process replaces itself (exec, same pid, arguments
and standard streams) with the same command, in the environment it started with plus the
variables. Replay solves the same small matrices frame after frame (the real darien_stairs
bag, tracking mode, load average ~4: 48 frames/s with OpenBLAS's default threads, 459 with
one), so its executable and ``python -m uncal_localizer.tools.replay`` do the same. Library
users (``import uncal_localizer``, ``nodes.localizer.main()`` or ``tools.replay.replay()``
called from Python) never reach this code and keep their environment.
"""

import os
from pathlib import Path
import sys
from typing import Mapping, Optional

# Every variable OpenBLAS takes a thread count from (in its order of precedence).
USER_THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'GOTO_NUM_THREADS', 'OMP_NUM_THREADS')
# What the executables set when the user set none of them.
ONE_BLAS_THREAD = {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1'}


def one_thread_environment(environ: Mapping[str, str]) -> Optional[dict]:
    """
    Return ``environ`` with one BLAS thread, or None when the user chose a thread count.

    None when any of USER_THREAD_VARIABLES is present, whatever its value: that value is the
    user's and OpenBLAS honours it as it would without this package.
    """
    if any(name in environ for name in USER_THREAD_VARIABLES):
        return None
    return {**environ, **ONE_BLAS_THREAD}


def _startup_environment() -> Mapping[str, str]:
    """Return the environment this process was executed with (os.environ without /proc)."""
    try:
        raw = Path('/proc/self/environ').read_bytes()
    except OSError:
        return os.environ
    pairs = (item.split(b'=', 1) for item in raw.split(b'\0') if b'=' in item)
    return {os.fsdecode(name): os.fsdecode(value) for name, value in pairs}


def limit_blas_threads() -> None:
    """
    Give this process one BLAS thread unless the user chose a count (see the module doc).

    Before numpy is imported setting the variables is enough; after, the process execs
    itself with them (sys.orig_argv: the same interpreter options and arguments, so a
    console script and ``python -m`` restart the same way).
    If the exec fails the node runs on with OpenBLAS's default and says so.
    """
    if one_thread_environment(os.environ) is None:
        return
    if 'numpy' not in sys.modules:
        os.environ.update(ONE_BLAS_THREAD)
        return
    # The environment the process started with: imports edit os.environ (cv2 prepends its
    # libraries to LD_LIBRARY_PATH), and the restarted process should see only the user's.
    environment = one_thread_environment(_startup_environment())
    if environment is None:
        return
    if not sys.executable or not getattr(sys, 'orig_argv', None):
        print('warning: cannot restart with OPENBLAS_NUM_THREADS=1 (no interpreter path); '
              "running with OpenBLAS's default threads", file=sys.stderr)
        return
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], environment)
    except OSError as error:
        print(f'warning: cannot restart with OPENBLAS_NUM_THREADS=1 ({error}); running with '
              "OpenBLAS's default threads", file=sys.stderr)


def localizer() -> int:
    """Run the localizer executable (one BLAS thread unless the user set a count)."""
    limit_blas_threads()
    from .localizer import main
    return main()


def structure() -> int:
    """Run the structure executable (one BLAS thread unless the user set a count)."""
    limit_blas_threads()
    from .structure import main
    return main()


def replay() -> int:
    """Run the replay executable (one BLAS thread unless the user set a count)."""
    limit_blas_threads()
    from ..tools.replay import main
    return main()
