#!/usr/bin/env bash
# The test command: sets up .venv if needed, then runs the test suite with
# ROS traffic isolated to this machine and to a domain id of its own.
# Extra arguments go to pytest (e.g. scripts/test.sh -m slow, -k tracker).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="$("$root/scripts/env.sh")"
"$root/scripts/browser.sh"  # Chromium + ChromeDriver for the browser test, when missing
"$root/scripts/postgres.sh"  # PostgreSQL server binaries for the fleet catalogue tests, when missing
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# Domain ids above ~232 fail with Fast DDS; 1..200 keeps clear of 0 (default).
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 200) + 1 ))}"
# One BLAS thread per process: the nodes already share the cores, and OpenBLAS'
# thread pool made one modal window 4-10x slower on 2 cores (docs/bench/modal.md).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
cd "$root"
exec "$py" -m pytest "$@"
