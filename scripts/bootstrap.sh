#!/usr/bin/env bash
# Create or refresh the project's Python environment .venv/ at the repository root:
#   1. python3 -m venv .venv            (only if .venv is missing or broken)
#   2. pip install -r requirements.txt  (everything pinned, incl. the ROS 2 Jazzy wheels)
#   3. pip install -e .                 (servo_sim editable; every executable in .venv/bin)
# A stamp (.venv/.servo_sim_stamp) holds a hash of the inputs (requirements.txt, setup.py,
# setup.cfg and this script); when it matches, the script does nothing and returns at once
# (editable install: edits to servo_sim/*.py need no re-run). Nothing needs to be sourced
# or exported.
# Environment: PYTHON=/path/to/python3.11 picks the interpreter for a new venv;
# SERVO_SIM_BOOTSTRAP_FORCE=1 reinstalls even when the stamp matches.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="$root/.venv"
stamp="$venv/.servo_sim_stamp"

inputs_hash() {
    local f
    {
        printf '%s\n' "$root"
        for f in requirements.txt setup.py setup.cfg scripts/bootstrap.sh; do
            [ -f "$f" ] || continue
            printf '%s\n' "$f"
            sha256sum < "$f"
        done
    } | sha256sum | cut -d' ' -f1
}

stamp_current() {
    [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]
}

want="$(inputs_hash)"
if [ -z "${SERVO_SIM_BOOTSTRAP_FORCE:-}" ] && stamp_current; then
    exit 0
fi

# one bootstrap at a time per checkout (e.g. run_tests.sh and run_experiments.sh together)
if command -v flock >/dev/null 2>&1; then
    lock="${TMPDIR:-/tmp}/servo_sim_bootstrap_$(printf '%s' "$root" | sha256sum | cut -c1-16).lock"
    exec 9>"$lock"
    flock 9
    if [ -z "${SERVO_SIM_BOOTSTRAP_FORCE:-}" ] && stamp_current; then
        exit 0
    fi
fi

# pip prints this harmless warning for find-links/index locations that do not exist here
quiet_pip() {
    "$venv/bin/python" -m pip "$@" 2> >(grep -v -E "^WARNING: Location '.*' is ignored" >&2)
}

# (re)create the venv when missing, broken, or copied from another checkout (its scripts'
# #! lines would point into the other checkout)
venv_usable() {
    [ -x "$venv/bin/python" ] && "$venv/bin/python" -c '' 2>/dev/null || return 1
    case "$(head -n1 "$venv/bin/pip" 2>/dev/null)" in
        "#!$venv/bin/python"*) return 0 ;;
        *) return 1 ;;
    esac
}
if ! venv_usable; then
    py="${PYTHON:-}"
    if [ -z "$py" ]; then
        if command -v python3.11 >/dev/null 2>&1; then py=python3.11; else py=python3; fi
    fi
    echo "bootstrap: creating .venv with $("$py" --version 2>&1)" >&2
    rm -rf "$venv"
    "$py" -m venv "$venv"
fi

rm -f "$stamp"
echo "bootstrap: installing pinned requirements and servo_sim into .venv" >&2
quiet_pip install -q --disable-pip-version-check -r requirements.txt
# --use-pep517: build a PEP 660 editable wheel. Without it pip falls back to the legacy
# `setup.py develop`, which obeys setup.cfg [develop] script_dir (the ament layout
# <prefix>/lib/servo_sim) and would put the executables outside .venv/bin.
quiet_pip install -q --disable-pip-version-check --no-deps --no-build-isolation \
    --use-pep517 -e .

exes="$("$venv/bin/python" - <<'PY'
import ast
for node in ast.parse(open('setup.py').read()).body:
    if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'CONSOLE_SCRIPTS':
        print(' '.join(s.split('=')[0].strip() for s in ast.literal_eval(node.value)))
PY
)"
missing=()
for exe in $exes; do
    [ -x "$venv/bin/$exe" ] || missing+=("$exe")
done
if [ -z "$exes" ] || [ "${#missing[@]}" -ne 0 ]; then
    echo "bootstrap: executables missing from .venv/bin: ${missing[*]:-CONSOLE_SCRIPTS}" >&2
    exit 1
fi

if ! "$venv/bin/python" -c 'import rclpy' ; then
    echo "bootstrap: 'import rclpy' fails in .venv" >&2
    exit 1
fi

printf '%s\n' "$want" > "$stamp"
echo "bootstrap: .venv ready; executables in .venv/bin" >&2
