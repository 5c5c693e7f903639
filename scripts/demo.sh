#!/usr/bin/env bash
# The main job: sets up .venv if needed, replays the bundled bag (bags/demo)
# through the live node graph and prints what it measured next to the truth.
# Extra arguments go to `bladevib demo` (e.g. --processes, --out DIR).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="$("$root/scripts/env.sh")"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 200) + 1 ))}"
# One BLAS thread per process: the nodes already share the cores, and OpenBLAS'
# thread pool made one modal window 4-10x slower on 2 cores (docs/bench/modal.md).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
cd "$root"
exec "$py" -m bladevib_ros.cli demo "$@"
