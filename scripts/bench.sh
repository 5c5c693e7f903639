#!/usr/bin/env bash
# Benchmarks, with OpenCV's contrib trackers (CSRT, KCF) as baselines.
# opencv-contrib-python-headless replaces opencv-python-headless (the two wheels
# must never share a venv), so the benchmarks get a venv of their own:
# .venv-bench, made from requirements.txt with that one line swapped.
# Arguments go to `bladevib bench` (e.g. --quick, --only tracking).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
reqs="$(mktemp)"
trap 'rm -f "$reqs"' EXIT
sed 's/^opencv-python-headless==/opencv-contrib-python-headless==/' "$root/requirements.txt" > "$reqs"
BLADEVIB_VENV="$root/.venv-bench" BLADEVIB_REQUIREMENTS="$reqs" "$root/scripts/env.sh" >/dev/null
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 200) + 1 ))}"
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
cd "$root"
exec "$root/.venv-bench/bin/python" -m bladevib_ros.cli bench "$@"
