#!/usr/bin/env bash
# Create or update the project's virtual environment (.venv) from
# requirements.txt and install the package into it (editable).
# A second run is a no-op when requirements.txt and setup.py are unchanged.
# Source it or run it; it prints the venv's python on success.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${BLADEVIB_VENV:-$root/.venv}"
python="${PYTHON:-python3}"
requirements="${BLADEVIB_REQUIREMENTS:-$root/requirements.txt}"
stamp_file="$venv/.bladevib-stamp"
want="$(cat "$requirements" "$root/setup.py" "$root/setup.cfg" | sha256sum | cut -d' ' -f1)"
if [[ -x "$venv/bin/python" && -f "$stamp_file" && "$(cat "$stamp_file")" == "$want" ]]; then
  echo "$venv/bin/python"
  exit 0
fi
echo "bladevib: setting up $venv (first run or requirements changed) ..." >&2
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
pipi() { "$venv/bin/python" -m pip install --quiet "$@" >"$log" 2>&1 || { grep -v "^WARNING: Location" "$log" >&2; exit 1; }; }
[[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
pipi --upgrade setuptools wheel
pipi -r "$requirements"
pipi --no-deps --no-build-isolation --use-pep517 -e "$root"  # PEP 660: setup.cfg keeps its ament [develop] options
echo "$want" > "$stamp_file"
echo "$venv/bin/python"
