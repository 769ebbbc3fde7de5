#!/usr/bin/env bash
# README test command: set up (idempotent), then run the unit, SIL and emulator tiers.
# Extra arguments go to pytest instead of the default `-m "not slow"` (the slow tier, the
# real-time native board, is timing-sensitive on a loaded machine: `scripts/test.sh -m slow`).
# Exits non-zero on any failure, including "no tests ran" (5).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export PLATFORMIO_DISABLE_UPGRADE_CHECK=true PLATFORMIO_SETTING_ENABLE_TELEMETRY=No MPLBACKEND=Agg
set +e
if [ "$#" -eq 0 ]; then set -- -m "not slow"; fi
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "error: pytest collected no tests" >&2
fi
exit "$rc"
