#!/usr/bin/env bash
# README test command: set up (idempotent), then run every test tier (unit, SIL, emulator).
# Extra arguments go to pytest. Exits non-zero on any failure, including "no tests ran" (5).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export PLATFORMIO_DISABLE_UPGRADE_CHECK=true PLATFORMIO_SETTING_ENABLE_TELEMETRY=No MPLBACKEND=Agg
set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "error: pytest collected no tests" >&2
fi
exit "$rc"
