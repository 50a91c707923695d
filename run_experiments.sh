#!/usr/bin/env bash
# The README's main command: set up .venv (no-op when current), then run every paper
# experiment through the node graph (bags/<preset>/ + metrics + figures).
# Extra arguments go to `experiment --all`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
bash scripts/bootstrap.sh
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
    ROS_DOMAIN_ID=$(( (RANDOM % 101) + 1 ))
fi
export ROS_DOMAIN_ID
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
# the main job regenerates bags/<preset>/ and replaces what is there (and says so)
echo "run_experiments: replacing the bags in bags/<preset>/ with new recordings" \
     "(experiment --all --overwrite; keep a run with: experiment PRESET --out DIR)" >&2
exec .venv/bin/experiment --all --overwrite "$@"
