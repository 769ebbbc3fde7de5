#!/usr/bin/env bash
# README main command: set up (idempotent), then generate, build and run the default MCU
# profile on the emulated ATmega2560 and print the metrics and the timing verdict.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export PLATFORMIO_DISABLE_UPGRADE_CHECK=true PLATFORMIO_SETTING_ENABLE_TELEMETRY=No MPLBACKEND=Agg
# outputs in build/demo (a later --out in "$@" wins); a repeated run adds hil-I-2.jsonl, ...
exec .venv/bin/arssmc demo --out build/demo "$@"
