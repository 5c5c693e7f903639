#!/usr/bin/env bash
# Install Debian's Chromium and ChromeDriver for the browser test of `bladevib points --serve`
# (test/test_points_web.py) when they are missing. Needs root and apt (CI's fresh machine);
# anywhere else it says why it cannot and leaves the test to skip.
set -euo pipefail
if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
  exit 0
fi
if [[ "$(id -u)" != 0 ]] || ! command -v apt-get >/dev/null; then
  echo "bladevib: no chromium/chromedriver and no root apt to install them: the browser test will skip" >&2
  exit 0
fi
echo "bladevib: installing Debian chromium + chromium-driver for the browser test ..." >&2
export DEBIAN_FRONTEND=noninteractive
{ apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium chromium-driver; } >/dev/null \
  || echo "bladevib: installing chromium failed: the browser test will skip" >&2
