#!/usr/bin/env bash
# The full-stack figures of docs/results.md ("Full stack with the error-driven excitation"):
# rmpc_demo on fig6..fig9 x seeds 1..5 with the robot files as shipped, one run after the
# other (real time, about 10 minutes on 2 cores; run it with nothing else busy: the stack's
# CAN cycle and heartbeats run on the wall clock). Not a test.
#
# Usage: scripts/demo_figures.sh [--out DIR] [--seeds "1 2 3 4 5"] [--scenarios "fig6 fig7"]
# Each run's directory (bag, png, summary.json, log) goes to DIR/<scenario>_s<seed> (default
# runs/demo_figures); one line per run, then one table row per scenario.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$repo/runs/demo_figures"
seeds='1 2 3 4 5'
scenarios='fig6 fig7 fig8 fig9'
while (($#)); do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --seeds) seeds="$2"; shift 2 ;;
    --scenarios) scenarios="$2"; shift 2 ;;
    -h|--help) sed -n '2,9p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "demo_figures.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[[ -x "$repo/.venv/bin/rmpc_demo" ]] || "$repo/scripts/setup.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
mkdir -p "$out"
for f in $scenarios; do
  for k in $seeds; do
    d="$out/${f}_s$k"
    rm -rf "$d"
    rc=0
    timeout 200 "$repo/.venv/bin/rmpc_demo" --scenario "$f" --seed "$k" --quiet --out "$d" \
      > "$d.log" 2>&1 || rc=$?
    echo "$f seed $k: exit $rc"
  done
done
"$repo/.venv/bin/python" - "$out" "$scenarios" "$seeds" <<'PY'
import json, sys
out, scenarios, seeds = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
print('| scenario | reached and held | goal reached (odom) | true settle | true final error '
      '| odometry drift | tick p50 / p99 |')
for f in scenarios:
    runs = []
    for k in seeds:
        try:
            runs.append(json.load(open(f'{out}/{f}_s{k}/summary.json')))
        except (OSError, ValueError):
            pass
    ok = [s for s in runs if s['status'] == 'goal reached and held'
          and s['final_position_error_m'] <= 0.1 and s['final_heading_error_rad'] <= 0.1]
    def span(key, fmt='{:.1f}'):
        vals = [s[key] for s in runs if s.get(key) is not None]
        return (fmt.format(min(vals)) + '-' + fmt.format(max(vals))) if vals else '-'
    if not runs:
        print(f'| {f} | 0 of {len(seeds)} | - | - | - | - | - |')
        continue
    print(f"| {f} | {len(ok)} of {len(seeds)} | {span('goal_reached_time_s')} s "
          f"| {span('settle_time_s')} s "
          f"| <= {max(s['final_position_error_m'] for s in runs):.3f} m, "
          f"<= {max(s['final_heading_error_rad'] for s in runs):.3f} rad "
          f"| <= {max(s['odometry_drift_m'] for s in runs):.3f} m "
          f"| {span('tick_time_ms_p50', '{:.0f}')} / {span('tick_time_ms_p99', '{:.0f}')} ms |")
PY
