#!/usr/bin/env bash
# Run the test suite: install everything into .venv first (the kernel compiled whole), then
# pytest.
# Extra arguments go to pytest, e.g. scripts/test.sh -k chained -x
# Exits with pytest's code (non-zero also when no test was collected: code 5).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
scripts/setup.sh --kernel all   # the threaded driver and the elimination too: the suite uses them
# Tests that start ROS stay on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec .venv/bin/python -m pytest -q "$@"
