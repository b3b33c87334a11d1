#!/usr/bin/env bash
# Run the test suite: install everything into .venv first (the kernel compiled whole), then
# pytest.
#   scripts/test.sh           the whole suite (the README's and CI's test command)
#   scripts/test.sh --quick   only the tests marked neither slow, processes nor build
#                             (pytest.ini), on the PDNN's numpy backend (--no-kernel: nothing
#                             imports or compiles the numba kernel); under a minute, and the
#                             set-up skips the kernel compile (scripts/setup.sh --quick)
# Both run on every core, up to 4 (pytest-xdist: -n auto --maxprocesses 4; each worker has
# DDS domains of its own, test/conftest.py); -n 0 runs them in this one process.
# Extra arguments go to pytest, e.g. scripts/test.sh -k chained -x
# Exits with pytest's code (non-zero also when no test was collected: code 5).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
setup_args=(--kernel all)   # the threaded driver and the elimination too: the suite uses them
pytest_args=(-n auto --maxprocesses 4 --dist worksteal)
for arg in "$@"; do
  if [[ "$arg" == --quick ]]; then
    setup_args=(--quick)
    pytest_args+=(-m 'not slow and not processes and not build' --no-kernel)
  else
    pytest_args+=("$arg")
  fi
done
scripts/setup.sh "${setup_args[@]}"
# Tests that start ROS stay on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec .venv/bin/python -m pytest -q "${pytest_args[@]}"
