#!/usr/bin/env bash
# Debian's Chromium and ChromeDriver for the browser tests (test/browser.py) when they are missing.
set -euo pipefail
if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
  exit 0
fi
exec "$(dirname "${BASH_SOURCE[0]}")/apt_for_tests.sh" "chromium/chromedriver" "the browser tests" \
  chromium chromium-driver
