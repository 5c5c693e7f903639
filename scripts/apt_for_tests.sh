#!/usr/bin/env bash
# apt_for_tests.sh WHAT FOR PACKAGE...: install Debian PACKAGEs, which the caller found missing, for the
# tests named by FOR. Needs root and apt (CI's fresh machine); anywhere else it says why it cannot
# and leaves those tests to skip. Never fails the test command.
set -euo pipefail
what="$1" for="$2"
shift 2
if [[ "$(id -u)" != 0 ]] || ! command -v apt-get >/dev/null; then
  echo "bladevib: no $what and no root apt to install it: $for will skip" >&2
  exit 0
fi
echo "bladevib: installing Debian $* for $for ..." >&2
export DEBIAN_FRONTEND=noninteractive
{ apt-get update -qq && apt-get install -y -qq --no-install-recommends "$@"; } >/dev/null \
  || echo "bladevib: installing $* failed: $for will skip" >&2
