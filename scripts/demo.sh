#!/usr/bin/env bash
# The main job: install everything into .venv, then run the paper's Fig. 6 scenario
# on the simulated robot. Writes runs/fig6.png (plot) and runs/fig6.json (metrics),
# and prints the JSON. Extra arguments go to rmpc_sim.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
scripts/setup.sh
mkdir -p runs
.venv/bin/rmpc_sim --scenario fig6 --plot runs/fig6.png --json "$@" > runs/fig6.json
cat runs/fig6.json
echo "demo.sh: wrote runs/fig6.json and runs/fig6.png" >&2
