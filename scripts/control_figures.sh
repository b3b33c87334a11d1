#!/usr/bin/env bash
# The figures of docs/results.md's control law that rmpc_sim makes, with the shipped parameters
# (config/rob1.yaml, rob2.yaml as they are; no --set, no --excitation), the RMPC beside the
# polar-coordinate law (--baseline polar) where docs/results.md compares them, and the long-run
# holding bound of rmpc_disturbance_bound. Not a test: the whole run takes tens of minutes
# (the 1000-start batches and the 12 x 100 noisy runs of the RMPC dominate).
#
# Usage: scripts/control_figures.sh [--out DIR] [--only REGEX] [--list] [--demos]
#   --out DIR     each job's JSON goes to DIR/<job>.json (default runs/control_figures); a job
#                 whose JSON exists is not run again (delete it to re-run), so an interrupted
#                 run resumes where it stopped
#   --only REGEX  run only the jobs whose name matches (grep -E), e.g. 'fig6_rmpc$'
#   --list        print the jobs and their commands, run nothing
#   --demos       afterwards also run the full-stack figures (scripts/demo_figures.sh: rmpc_demo
#                 on fig6..fig9 x seeds 1..5, real time, about 10 more minutes) into DIR/demos
# At the end it prints one table of every JSON in DIR, with its pass criterion per row.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
sim="$repo/.venv/bin/rmpc_sim"
bound="$repo/.venv/bin/rmpc_disturbance_bound"
py="$repo/.venv/bin/python"
out="$repo/runs/control_figures"
only=''
list=0
demos=0
while (($#)); do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --only) only="$2"; shift 2 ;;
    --list) list=1; shift ;;
    --demos) demos=1; shift ;;
    -h|--help) sed -n '2,17p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "control_figures.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[[ -x "$sim" ]] || "$repo/scripts/setup.sh"

names=()
cmds=()
add() {  # $1 job name, rest: the command
  names+=("$1")
  cmds+=("$(printf '%q ' "${@:2}")")
}
figs=(fig6 fig7 fig8 fig9)
noises=(0.05 0.03 0.02)
for seed in 1 2; do
  add "random1000_seed${seed}_rmpc" "$sim" --random-starts 1000 --seed "$seed" --json
  add "random1000_seed${seed}_polar" "$sim" --random-starts 1000 --seed "$seed" \
    --baseline polar --json
done
add random200_xy8_seed3_rmpc "$sim" --random-starts 200 --xy-max 8 --seed 3 --json
for f in "${figs[@]}"; do
  add "${f}_rmpc" "$sim" --scenario "$f" --json
done
for d in "${noises[@]}"; do
  add "bound_noise${d}" "$bound" --long-run --d-max "$d" --json
  add "posebound_noise${d}" "$bound" --long-run --pose --d-max "$d" --json
  for f in "${figs[@]}"; do
    for c in rmpc polar; do
      extra=()
      [[ $c == polar ]] && extra=(--baseline polar)
      add "${f}_noise${d}_${c}" "$sim" --scenario "$f" --disturbance uniform --robust tightened \
        --runs 100 --noise "$d" --seed 1 "${extra[@]}" --json
    done
  done
done

mkdir -p "$out"
for i in "${!names[@]}"; do
  name="${names[$i]}"
  if [[ -n "$only" ]] && ! grep -qE -- "$only" <<<"$name"; then continue; fi
  if ((list)); then printf '%-28s %s\n' "$name" "${cmds[$i]}"; continue; fi
  if [[ -s "$out/$name.json" ]]; then echo "control_figures: $name: done already" >&2; continue; fi
  echo "control_figures: $name: ${cmds[$i]}" >&2
  t0=$(date +%s.%N)
  eval "${cmds[$i]}" >"$out/$name.json.part"
  t1=$(date +%s.%N)
  mv "$out/$name.json.part" "$out/$name.json"
  echo "$t0 $t1" | awk '{printf "%.1f\n", $2 - $1}' >"$out/$name.wall"
done
((list)) && exit 0

"$py" - "$out" "${names[@]}" <<'EOF'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
order = {name: i for i, name in enumerate(sys.argv[2:])}
paths = sorted(out.glob('*.json'), key=lambda p: (order.get(p.stem, len(order)), p.stem))
res = {p.stem: json.loads(p.read_text()) for p in paths}
wall = {p.stem: p.read_text().strip() for p in out.glob('*.wall')}


def f(x, fmt='{:.1f}'):
    return '-' if x is None else fmt.format(x)


def check(name, r):
    """The pass criterion of this row ('' if it states none)."""
    bad = []
    if name.startswith('random1000') and name.endswith('_rmpc'):
        polar = res.get(name.replace('_rmpc', '_polar'))
        if r['settled_fraction'] < 1:
            bad.append('not all settle')
        if (r['settle_time_s_max'] or 1e9) > 20:
            bad.append('max > 20 s')
        if polar and (r['settle_time_s_median'] or 1e9) > (polar['settle_time_s_median'] or 0):
            bad.append('median > polar')
        if r['constraint_violations'] or r['pdnn_not_converged']:
            bad.append('violations / not converged')
        q = r.get('settle_over_time_optimal') or {}
        if not q or q['median'] > 1.15 or q['p90'] > 1.35 or q['max'] > 2.0:
            bad.append('settle / T* above 1.15 / 1.35 / 2.0')
    elif name.startswith('random200_xy8'):
        if r['settled_fraction'] < 1:
            bad.append('not all settle')
        if (r['settle_time_s_max'] or 1e9) > 40:
            bad.append('max > 40 s')
        q = r.get('settle_over_time_optimal') or {}
        if not q or q['median'] > 1.1 or q['max'] > 1.5:
            bad.append('settle / T* above 1.1 / 1.5')
    elif name.endswith('_rmpc') and '_noise' not in name:
        if r['settle_time_s'] is None or r['settle_time_s'] > 13:
            bad.append('settle > 13 s')
        if r['constraint_violations']:
            bad.append('violations')
    elif name.endswith('_rmpc'):
        b = res.get('bound_noise' + name.split('_noise')[1].split('_')[0])
        if b and r['hold_fraction'] < 0.9 * b['long_run_fraction']:
            bad.append('hold < 0.9 bound')
        pb = res.get('posebound_noise' + name.split('_noise')[1].split('_')[0])
        if pb and r['hold_pose_fraction'] < 0.7 * pb['long_run_pose_fraction']:
            bad.append('pose hold < 0.7 pose bound')
        if r['state_constraint_violations']:
            bad.append('state violations')
    else:
        return ''
    return 'FAIL: ' + ', '.join(bad) if bad else 'ok'


head = ('job', 'runs', 'settled', 'settle med/p90/max [s]', 'viol (state)', 'not conv',
        'hold / pose', 'bound', 'hold/bound', 'wall [s]', 'criterion')
rows = []
for name, r in res.items():
    if name.startswith('posebound_'):
        rows.append((name, '-', '-', '-', '-', '-', '-',
                     f(r.get('long_run_pose_fraction'), '{:.3f}'), '-', wall.get(name, '-'),
                     'pose bound'))
        continue
    if name.startswith('bound_'):
        rows.append((name, '-', '-', '-', '-', '-', '-', f(r.get('long_run_fraction'), '{:.3f}'),
                     '-', wall.get(name, '-'), f'final instant {f(r.get("p_best"), "{:.3f}")}'))
        continue
    many = 'runs' in r
    if many:
        settled = f"{r['settled_fraction'] * r['runs']:.0f}/{r['runs']}"
        times = '/'.join(f(r[k]) for k in ('settle_time_s_median', 'settle_time_s_p90',
                                           'settle_time_s_max'))
    else:
        settled = 'yes' if r['settle_time_s'] is not None else 'no'
        times = f(r['settle_time_s'])
    hold = f"{f(r.get('hold_fraction'), '{:.3f}')} / {f(r.get('hold_pose_fraction'), '{:.3f}')}"
    b = None
    if '_noise' in name:
        b = res.get('bound_noise' + name.split('_noise')[1].split('_')[0])
    lr = b.get('long_run_fraction') if b else None
    ratio = f(r['hold_fraction'] / lr, '{:.2f}') if lr and r.get('hold_fraction') is not None \
        else '-'
    rows.append((name, str(r.get('runs', 1)), settled, times,
                 f"{r['constraint_violations']} ({r['state_constraint_violations']})",
                 str(r['pdnn_not_converged']), hold, f(lr, '{:.3f}'), ratio,
                 wall.get(name, '-'), check(name, r)))
widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
for line in (head, tuple('-' * w for w in widths), *rows):
    print('  '.join(str(x).ljust(w) for x, w in zip(line, widths)).rstrip())
EOF
if ((demos)); then
  "$repo/scripts/demo_figures.sh" --out "$out/demos"
fi
