#!/usr/bin/env bash
# The wheel works outside the checkout: build it, install it into a fresh venv in a temporary
# folder, then from there generate the default profile's firmware, build it offline and run
# a short emulated hil (lockstep). Everything the tools write goes to that folder
# ($ARSSMC_HOME); the checkout is only read to build the wheel.
#
#   scripts/wheel_smoke.sh [--keep]     (--keep: leave the temporary folder for a look)
#
# Needs the Debian packages of scripts/setup.sh and PyPI (the wheel's dependencies, from
# pip's cache when they were installed before).
set -euo pipefail

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
KEEP=0
[[ "${1:-}" == "--keep" ]] && KEEP=1
TMP="$(mktemp -d -t arssmc-wheel-XXXXXX)"
cleanup() { if ((KEEP)); then echo "wheel_smoke: kept $TMP"; else rm -rf "$TMP"; fi; }
trap cleanup EXIT
say() { printf 'wheel_smoke: %s\n' "$*"; }
PY="${PYTHON:-$REPO_ROOT/.venv/bin/python}"   # scripts/setup.sh's venv: has pip
[[ -x "$PY" ]] || PY=python3

say "building the wheel"
"$PY" -m pip wheel --disable-pip-version-check -q --no-deps -w "$TMP/dist" "$REPO_ROOT"
WHEEL="$(ls "$TMP"/dist/arssmc-*.whl)"

say "installing $(basename "$WHEEL") into a fresh venv"
"$PY" -m venv "$TMP/venv"
"$TMP/venv/bin/python" -m pip install --disable-pip-version-check -q "$WHEEL" 2>&1 \
    | grep -v "^WARNING: Location .* is ignored" || true

export ARSSMC_HOME="$TMP/home"
export PLATFORMIO_DISABLE_UPGRADE_CHECK=true PLATFORMIO_SETTING_ENABLE_TELEMETRY=No MPLBACKEND=Agg
unset ARSSMC_BOARD_HARNESS ARSSMC_PROTOCOL_TOML
mkdir -p "$TMP/work"
cd "$TMP/work"
ARSSMC="$TMP/venv/bin/arssmc"

"$TMP/venv/bin/python" - "$REPO_ROOT" <<'EOF'
import sys
from pathlib import Path

import arssmc
import arssmc_codegen
from arssmc.core import resources

repo = Path(sys.argv[1]).resolve()
for mod in (arssmc, arssmc_codegen):
    where = Path(mod.__file__).resolve()
    assert repo not in where.parents, f"{mod.__name__} imported from the checkout: {where}"
assert resources.checkout_root() is None
harness_sources = sorted(p.name for p in (repo / "host" / "simavr_board").iterdir()
                         if p.suffix in (".c", ".h") or p.name == "Makefile")
for path in (resources.protocol_toml(), resources.runtime_dir() / "include" / "arssmc_rt.h",
             resources.standin_dir() / "atmelavr" / "platform.json",
             *(resources.harness_source_dir() / name for name in harness_sources)):
    assert path.is_file(), path
print(f"wheel_smoke: resources from {resources.runtime_dir().parent}")
EOF

say "arssmc generate / build / hil from $TMP/work"
SPEC="$("$TMP/venv/bin/python" -c 'from arssmc.cli import PROFILE_DIR; print(PROFILE_DIR / "mega-adk.toml")')"
"$ARSSMC" generate --spec "$SPEC" --out proj
"$ARSSMC" build proj
"$ARSSMC" hil --spec mega-adk --trajectory I --board emulated --duration 2 --json hil.json >hil.out
"$TMP/venv/bin/python" - <<'EOF'
import json

run = json.load(open("hil.json"))
link = run["link"]
assert run["status"]["state"] == "ok", run["status"]
assert link["poses_sent"] == 401 and link["telemetry_frames"] >= 400, link
assert link["failsafe_periods"] == 0 and link["register_mismatches"] == 0, link
print("wheel_smoke: hil 2 s on the emulated board: IAE (x, y, phi) =",
      ", ".join(f"{v:.3g}" for v in run["metrics"]["iae"]))
EOF
[[ -x "$ARSSMC_HOME/simavr_board/arssmc-board" ]] || { say "error: harness not built under \$ARSSMC_HOME"; exit 1; }
[[ -d "$ARSSMC_HOME/pio-core/platforms/atmelavr" ]] || { say "error: no PlatformIO core under \$ARSSMC_HOME"; exit 1; }
say "ok"
