#!/usr/bin/env bash
# The main job: sets up .venv if needed, replays the bundled bag (bags/demo)
# through the live node graph and prints what it measured next to the truth.
# Extra arguments go to `bladevib demo` (e.g. --processes, --out DIR).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="$("$root/scripts/env.sh")"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 200) + 1 ))}"
cd "$root"
exec "$py" -m bladevib_ros.cli demo "$@"
