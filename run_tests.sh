#!/usr/bin/env bash
# The README's test command: set up .venv (no-op when current), then run the whole suite.
# Arguments go to pytest instead of the default `-q test` (setup.cfg [tool:pytest] testpaths
# keeps test/ as the default path): ./run_tests.sh -x -k metrics, ./run_tests.sh test/core.
# Exit code = pytest's.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
bash scripts/bootstrap.sh
# a DDS domain of its own per run, discovery limited to this machine, so concurrent runs
# (and other ROS graphs on the network) never see each other's topics
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
    ROS_DOMAIN_ID=$(( (RANDOM % 101) + 1 ))
fi
export ROS_DOMAIN_ID
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
echo "run_tests: ROS_DOMAIN_ID=$ROS_DOMAIN_ID" >&2
if [ "$#" -eq 0 ]; then
    set -- test
fi
exec .venv/bin/python -m pytest -q "$@"
