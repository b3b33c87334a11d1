#!/usr/bin/env bash
# The main job: install everything into .venv, then run the paper's Fig. 6 scenario on the
# simulated robot in the full stack (rmpc_demo: controller node + CAN bridge + two simulated
# Elmo drives on a virtual CAN bus + recorder, real DDS, real time). Writes runs/fig6/:
# bag/ (rosbag2, mcap), fig6.png and summary.json (also printed). Progress goes to stderr.
# Extra arguments go to rmpc_demo (e.g. --scenario fig9, --robot rob2, --out runs/x).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
scripts/setup.sh   # the kernel's serial driver only: the controller's
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # DDS on this machine only
out=runs/fig6
if [[ -e "$out/bag" ]]; then
  out="runs/fig6_$(date +%Y%m%d_%H%M%S)"   # never overwrite an earlier run's bag
fi
exec .venv/bin/rmpc_demo --scenario fig6 --out "$out" "$@"
