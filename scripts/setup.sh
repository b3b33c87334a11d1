#!/usr/bin/env bash
# Install everything the project needs into .venv/ at the repo root (idempotent).
#
#   scripts/setup.sh [--kernel serial|all]
#
#   - creates .venv with python3.11 (or python3 if it is 3.10-3.12),
#   - installs the pip pinned in requirements.txt, then all of requirements.txt
#     (the one place versions are pinned),
#   - installs this package editable, so .venv/bin/rmpc_sim & co. exist,
#   - compiles the PDNN's numba kernel (rmpc_compile): --kernel serial (the default) only the
#     serial driver, the one rmpc_node uses; --kernel all (scripts/test.sh) also the threaded
#     driver and the elimination's functions, which the suite uses (otherwise compiled on
#     their first use). The compile starts as soon as its four packages (numpy, scipy, numba,
#     llvmlite) are in and runs on one core while the rest is installed on the other,
#   - builds the ROS 2 interface packages that have no wheel (tf2_msgs) into .venv/ and makes
#     them importable from .venv/bin/python (scripts/build_interfaces.sh).
# --kernel none, or --quick (scripts/test.sh --quick): all of the above but the kernel compile,
# which the quick tests do not need (they run the PDNN on its numpy backend).
# Quiet when all is well; pip's errors are shown. A second run only lets pip
# confirm the pins (about a second), loads the compiled kernel from numba's cache and skips
# the editable install if setup.py/setup.cfg/package.xml did not change.
set -euo pipefail

kernel=serial
while [[ $# -gt 0 ]]; do
  case "$1" in
    --kernel) kernel="${2:-}"; shift 2 || shift ;;
    --kernel=*) kernel="${1#--kernel=}"; shift ;;
    --quick) kernel=none; shift ;;
    *) echo "usage: setup.sh [--kernel serial|all|none] [--quick]" >&2; exit 2 ;;
  esac
done
case "$kernel" in
  serial) compile_args=(--serial-only) ;;
  all|none) compile_args=() ;;
  *) echo "setup.sh: --kernel must be serial, all or none, got '$kernel'" >&2; exit 2 ;;
esac

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
venv="$repo/.venv"
pip_opts=(--quiet --disable-pip-version-check --no-input)

version_ok() {  # $1: interpreter; true if it is CPython 3.10-3.12
  "$1" -c 'import sys; sys.exit(0 if (3, 10) <= sys.version_info[:2] <= (3, 12) else 1)' \
    >/dev/null 2>&1
}

if [[ -x "$venv/bin/python" ]] && ! version_ok "$venv/bin/python"; then
  echo "setup.sh: $venv has an unsupported or broken Python; recreating it" >&2
  rm -rf "$venv"
fi

if [[ ! -x "$venv/bin/python" ]]; then
  py=""
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 && version_ok "$cand"; then
      py="$cand"
      break
    fi
  done
  if [[ -z "$py" ]]; then
    echo "setup.sh: need Python 3.11 (or python3 at 3.10-3.12); found:" \
      "$(python3 --version 2>&1 || echo 'no python3')" >&2
    exit 1
  fi
  echo "setup.sh: creating $venv with $("$py" --version 2>&1)" >&2
  "$py" -m venv "$venv"
fi

# pip first, at the version pinned in requirements.txt (it decides how -e installs).
pip_pin="$(grep -E '^pip==' requirements.txt || true)"
if [[ -z "$pip_pin" ]]; then
  echo "setup.sh: requirements.txt must pin pip (pip==X.Y)" >&2
  exit 1
fi
if [[ "$("$venv/bin/python" -m pip --version 2>/dev/null | cut -d' ' -f2)" != "${pip_pin#pip==}" ]]
then
  "$venv/bin/python" -m pip install "${pip_opts[@]}" "$pip_pin"
fi

# The PDNN's numba kernel: compiled now (a minute or two on a 2-core machine, the first time
# after a change of the kernel) rather than on the first solve of a test or a run; a cached
# one is only loaded (seconds). It needs only numpy, scipy, numba and llvmlite (their pins
# first), and it runs from the source tree (python -m, from the repo: the module the editable
# install points to, so the same numba cache), in the background while pip installs the rest
# and tf2_msgs is built; waited for at the end.
mapfile -t kernel_pins < <(grep -E '^(numpy|scipy|numba|llvmlite)==' requirements.txt)
[[ ${#kernel_pins[@]} == 4 ]] || {
  echo "setup.sh: requirements.txt must pin numpy, scipy, numba and llvmlite" >&2; exit 1; }
"$venv/bin/python" -m pip install "${pip_opts[@]}" "${kernel_pins[@]}"
compile_log="$(mktemp "${TMPDIR:-/tmp}/rmpc_compile.XXXXXX")"
compile_pid=""
finish() {
  if [[ -n "$compile_pid" ]]; then kill "$compile_pid" 2>/dev/null || true; fi
  rm -f "$compile_log"
}
trap finish EXIT
compile_start=$SECONDS
if [[ $kernel != none ]]; then
  "$venv/bin/python" -m rmpc_controller.tools.compile_kernel "${compile_args[@]}" \
    > "$compile_log" 2>&1 &
  compile_pid=$!
fi

"$venv/bin/python" -m pip install "${pip_opts[@]}" -r requirements.txt
# The benchmark extra (requirements-bench.txt: requirements.txt + the bench-only pins) is
# part of the development set-up, so that the benchmark's correctness tests run, not skip.
"$venv/bin/python" -m pip install "${pip_opts[@]}" -r requirements-bench.txt

# Editable install of this package (console scripts land in .venv/bin). Redone only
# when the files that define it change, or when it is missing.
stamp="$venv/.rmpc_controller-editable.stamp"
want="$repo $(cat setup.py setup.cfg package.xml | sha256sum | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" || ! -x "$venv/bin/rmpc_sim" ]] \
  || ! "$venv/bin/python" -c 'import rmpc_controller' >/dev/null 2>&1; then
  # No build isolation: build with the pinned setuptools/wheel already in .venv, offline.
  # (PYTHONWARNINGS only hides setuptools' generic "Editable installation" notice.)
  PYTHONWARNINGS=ignore "$venv/bin/python" -m pip install "${pip_opts[@]}" \
    --no-build-isolation --no-deps -e .
  if [[ ! -x "$venv/bin/rmpc_sim" ]]; then
    echo "setup.sh: editable install did not create $venv/bin/rmpc_sim" >&2
    exit 1
  fi
  echo "$want" > "$stamp"
fi

# ROS 2 interface packages with no wheel on the index (tf2_msgs, for the odom TF on /tf): built
# from source with the rosidl toolchain pinned in requirements.txt (about 10 s); skipped while
# the build is current. On a robot they come from apt.
"$repo/scripts/build_interfaces.sh"

# The kernel's compile (started above)
[[ -n "$compile_pid" ]] || exit 0
compile_wait=$SECONDS
if ! wait "$compile_pid"; then
  compile_pid=""
  cat "$compile_log" >&2
  echo "setup.sh: compiling the PDNN kernel (rmpc_compile ${compile_args[*]}) failed" >&2
  exit 1
fi
compile_pid=""
if (( SECONDS - compile_start >= 10 )); then
  echo "setup.sh: $(grep '^rmpc_compile:' "$compile_log" | tail -n 1) (waited" \
    "$((SECONDS - compile_wait)) s for it after the rest of the install)" >&2
fi
