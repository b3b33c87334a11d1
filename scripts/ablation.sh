#!/usr/bin/env bash
# Figures for docs/design.md's "Differences from the paper": each fix of the clock excitation
# removed on its own, on the four experiments (rmpc_sim with the robot files' parameters, OSQP
# backend for speed; the PDNN gives the same closed loop).
# Prints one line per (variant, scenario): settle time [s] and final position error [m].
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
sim="$repo/.venv/bin/rmpc_sim"
run() {  # $1 label, rest: rmpc_sim args
  local label="$1"; shift
  for s in fig6 fig7 fig8 fig9; do
    "$sim" --scenario "$s" --solver osqp --json "$@" | python3 -c "
import json, sys
d = json.load(sys.stdin)
st = d['settle_time_s']
print(f\"{'$label':34s} $s  settle {('%.1f s' % st) if st is not None else 'never':>7s}  \"
      f\"final {d['final_position_error_m']:.3f} m  {d['final_heading_error_rad']:.3f} rad\")"
  done
}
run 'paper scheme, paper lambda/alpha' --formulation paper
run 'ours (shipped: error excitation)'
W='--set q_xi2=0.1 --set r_u2=0.1'   # the weights the clock scheme was tuned with (the paper's)
run 'ours, clock, paper lambda/alpha' --excitation paper $W
run 'ours, clock (lambda 0.75, alpha 0.3)' --excitation clock $W
# the fixes of the clock scheme, each removed on its own (they act on excitation: clock)
run 'clock without state scaling' --excitation clock --set scaling=none $W
run 'clock without heading reference' --excitation clock --set heading_mode=paper $W
run 'clock without lambda sign choice' --excitation clock --set excitation_sign=fixed $W
run 'clock without velocity rows' --excitation clock --set velocity_constraint=false $W
run 'clock with N=3, Nu=2' --excitation clock --set n1=3 --set nu1=2 --set n2=3 --set nu2=2 $W
