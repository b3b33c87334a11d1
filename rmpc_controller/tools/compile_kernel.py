"""rmpc_compile: compile the PDNN's numba kernel once, at install, so that no run waits for it.

The compiled backend of the PDNN (:mod:`rmpc_controller.core.solver.numba_kernel`) is machine code
that numba builds on first use and caches on disk, next to the installed package (or in
numba's user cache directory when that is not writable; ``NUMBA_CACHE_DIR`` overrides
both).  Building it takes minutes on a small computer (on a 2-core VM: about 3 min for the
serial driver, which ``rmpc_node`` uses, and 1 min more for the threaded one, which batches
of 64 QPs and more use).  Without this step ``rmpc_node`` spends that time in its warm-up
before it starts, and every other tool on its first solve.  Run it after every install or
``colcon build``; a second run only loads the cache (seconds).  ``scripts/setup.sh`` runs
it.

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
import sys
from typing import Sequence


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
    seconds = numba_kernel.compile_drivers(parallel=not args.serial_only)
    where = numba_kernel.cache_dir()
    if args.json:
        print(json.dumps({'numba': numba_kernel.VERSION, 'cache_dir': where,
                          'seconds': seconds}))
    else:
        label = {'serial': 'serial driver', 'parallel': 'parallel driver',
                 'eliminate': 'elimination functions'}
        done = ', '.join(f'{label[name]} {s:.1f} s' for name, s in seconds.items())
        print(f'rmpc_compile: PDNN kernel ready ({done}; numba {numba_kernel.VERSION}, '
              f'cache {where})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
