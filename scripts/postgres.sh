#!/usr/bin/env bash
# Install Debian's PostgreSQL server for the fleet catalogue's PostgreSQL tests (test/pg_server.py starts
# a throw-away server of its own on a free loopback port) when it is missing. Needs root and apt (CI's
# fresh machine); anywhere else it says why it cannot and leaves those tests to skip.
set -euo pipefail
if command -v pg_ctl >/dev/null || compgen -G "/usr/lib/postgresql/*/bin/pg_ctl" >/dev/null; then
  exit 0
fi
if [[ "$(id -u)" != 0 ]] || ! command -v apt-get >/dev/null; then
  echo "bladevib: no PostgreSQL server and no root apt to install it: the PostgreSQL tests will skip" >&2
  exit 0
fi
echo "bladevib: installing Debian postgresql for the fleet catalogue tests ..." >&2
export DEBIAN_FRONTEND=noninteractive
{ apt-get update -qq && apt-get install -y -qq --no-install-recommends postgresql; } >/dev/null \
  || echo "bladevib: installing postgresql failed: the PostgreSQL tests will skip" >&2
