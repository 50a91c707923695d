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
exec .venv/bin/experiment --all "$@"
