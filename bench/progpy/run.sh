#!/usr/bin/env bash
# Side-by-side benchmark: uav_prognosis vs NASA ProgPy (BatteryCircuit + UKF + MonteCarlo/UT).
# ProgPy is installed ONLY into bench/.venv-progpy (never a dependency of the package).
# Usage: bench/progpy/run.sh [args for bench/progpy/bench_progpy.py]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="$repo/bench/.venv-progpy"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import progpy" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check 'progpy==1.9.0'
  # uav_prognosis itself (no extras: the bench needs the core only)
  "$venv/bin/pip" install -q --disable-pip-version-check -e "$repo"
fi
export MPLBACKEND=Agg
exec "$venv/bin/python" "$here/bench_progpy.py" "$@"
