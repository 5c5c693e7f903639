#!/usr/bin/env bash
# Debian's PostgreSQL server for the fleet catalogue's PostgreSQL tests (test/pg_server.py starts a
# throw-away server of its own on a free loopback port) when it is missing.
set -euo pipefail
if command -v pg_ctl >/dev/null || compgen -G "/usr/lib/postgresql/*/bin/pg_ctl" >/dev/null; then
  exit 0
fi
exec "$(dirname "${BASH_SOURCE[0]}")/apt_for_tests.sh" "PostgreSQL server" "the PostgreSQL tests" postgresql
