"""rmpc_compile: compile the PDNN's numba kernel once, at install, so that no run waits for it.

It also compiles the shortest-path planner (:mod:`rmpc_controller.core.reeds_shepp` and the
reference's kernel in :mod:`rmpc_controller.core.reference`, and the hold's lateral cost in
:mod:`rmpc_controller.core.prediction`, about 10 s), cached beside their
modules and stamped the same way; and it solves the hold policy of the default
configuration, the robot files' (:mod:`rmpc_controller.core.hold_policy`, 10-20 s the first
time, then cached in its own directory).

The compiled backend of the PDNN (:mod:`rmpc_controller.core.solver.numba_kernel`) is machine code
that numba builds on first use and caches on disk, next to the installed package (or in
numba's user cache directory when that is not writable; ``NUMBA_CACHE_DIR`` overrides
both).  Building it takes minutes on a small computer (on a 2-core VM: about 3 min for the
serial driver, which ``rmpc_node`` uses, and 1 min more for the threaded one, which batches
of 64 QPs and more use).  Without this step ``rmpc_node`` spends that time in its warm-up
before it starts, and every other tool on its first solve.  Run it after every install or
``colcon build``; a second run only loads the cache (seconds).  ``scripts/setup.sh`` runs
it.

numba keys that cache on its own version, the CPU and the source files, not on the numpy (nor
scipy, llvmlite, Python) the code was typed against; so this step writes those versions into
:data:`STAMP` beside the cache, and a cache found without it or with other versions (numpy
upgraded by apt, a changed pin) is removed and compiled anew.

``--serial-only`` compiles only the serial driver (what ``rmpc_node`` needs; ``scripts/setup.sh``
and ``scripts/demo.sh``): the threaded driver and the elimination's functions
(``numba_kernel.ELIMINATE``, for ``eliminate='on'`` or for no polishing) are then compiled on
their first use.  ``--json`` prints ``{"numba": version, "cache_dir": path, "seconds":
{"serial": s, "parallel": s, "eliminate": s}}``.
Exit code 1 when numba cannot be imported (the PDNN then runs on its numpy backend).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import sys
import time
from typing import Sequence

#: file beside numba's cache of the kernel: the versions it was compiled with
STAMP = 'rmpc-kernel-environment.json'


def environment() -> dict[str, str]:
    """Versions the kernel's machine code depends on beyond what numba's cache key holds."""
    import llvmlite
    import numba
    import numpy
    import scipy
    return {'python': sys.version.split()[0], 'numpy': numpy.__version__,
            'scipy': scipy.__version__, 'numba': numba.__version__,
            'llvmlite': llvmlite.__version__}


def stale_cache(where: str | None) -> tuple[list[Path], dict | None]:
    """Return the cache files in ``where`` if they were not compiled in :func:`environment`.

    ([], stamp) when the cache is current or empty; (files, stamp) otherwise, the stamp None
    when it is missing or unreadable.
    """
    if not where:
        return [], None
    folder = Path(where)
    files = sorted([*folder.glob('*.nbi'), *folder.glob('*.nbc')])
    try:
        stamp = json.loads((folder / STAMP).read_text())
    except (OSError, ValueError):
        stamp = None
    if not files or stamp == environment():
        return [], stamp
    return files, stamp


def _hold_policy() -> None:
    """Solve (or load) the hold policy of the default configuration, the robot files'."""
    from rmpc_controller.core.config import ControllerConfig
    from rmpc_controller.core.hold_policy import hold_policy_for
    hold_policy_for(ControllerConfig())


def main(argv: Sequence[str] | None = None) -> int:
    """Compile or load the kernel's drivers; print what was done and how long it took."""
    parser = argparse.ArgumentParser(prog='rmpc_compile', description=__doc__.split('\n')[0])
    parser.add_argument('--serial-only', action='store_true',
                        help='only the serial driver (the one rmpc_node uses), not the '
                        'threaded one nor the elimination')
    parser.add_argument('--json', action='store_true', help='print the result as JSON')
    args = parser.parse_args(argv)
    try:
        from rmpc_controller.core.solver import numba_kernel
    except ImportError as exc:
        print(f'rmpc_compile: numba is not importable ({exc}); the PDNN runs on its numpy '
              'backend, nothing to compile', file=sys.stderr)
        return 1
    from rmpc_controller.core import prediction, reeds_shepp, reference
    where = numba_kernel.cache_dir()
    planner_where = reeds_shepp.cache_dir()
    stale_where = where
    stale, stamp = stale_cache(where)
    if not stale:
        stale_where = planner_where
        stale, stamp = stale_cache(planner_where)
    if stale:
        # import loaded some of it already (the functions with explicit signatures): remove
        # it and start again in a fresh interpreter, which compiles everything
        print(f'rmpc_compile: the cached kernel in {stale_where} was compiled with '
              f'{stamp or "unrecorded versions"}, this is {environment()}: removing its '
              f'{len(stale)} files and compiling anew', file=sys.stderr)
        for f in stale:
            f.unlink(missing_ok=True)
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, [sys.executable, '-m', 'rmpc_controller.tools.compile_kernel',
                                  *(sys.argv[1:] if argv is None else argv)])
    seconds = numba_kernel.compile_drivers(parallel=not args.serial_only)
    t0 = time.perf_counter()
    reeds_shepp.compile_planner()
    reference.compile_tracker()
    prediction.compile_lateral()
    seconds['planner'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    _hold_policy()
    seconds['hold_policy'] = time.perf_counter() - t0
    for folder in {where, planner_where} - {None}:
        try:
            (Path(folder) / STAMP).write_text(json.dumps(environment()) + '\n')
        except OSError as exc:   # a read-only cache (numba then caches nothing either)
            print(f'rmpc_compile: cannot write {Path(folder) / STAMP}: {exc}', file=sys.stderr)
    if args.json:
        print(json.dumps({'numba': numba_kernel.VERSION, 'cache_dir': where,
                          'seconds': seconds}))
    else:
        label = {'serial': 'serial driver', 'parallel': 'parallel driver',
                 'eliminate': 'elimination functions', 'planner': 'path planner',
                 'hold_policy': 'hold policy'}
        done = ', '.join(f'{label[name]} {s:.1f} s' for name, s in seconds.items())
        print(f'rmpc_compile: PDNN kernel ready ({done}; numba {numba_kernel.VERSION}, '
              f'cache {where})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
