#!/usr/bin/env bash
# Idempotent set-up of an arssmc work tree (Debian 12; as root, e.g. in CI, or as a user
# with sudo for the apt step):
#   1. Debian packages (AVR toolchain, Arduino core, simavr, avrdude, host compiler),
#      installed only when one is missing;
#   2. .venv (python3 -m venv) and `pip install -e '.[dev,robustness]'`, redone only when
#      pyproject.toml changed;
#   3. the project-local PlatformIO core .pio-core (offline stand-in platforms and
#      tool-scons): python -m arssmc_codegen.pio seed;
#   4. the simavr board harness, if host/simavr_board/Makefile exists.
# A second run with everything in place takes well under 5 s.
set -euo pipefail

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO_ROOT"

say() { printf 'setup: %s\n' "$*"; }
die() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

APT_PACKAGES=(
    gcc-avr binutils-avr avr-libc arduino-core-avr
    simavr libsimavr-dev libsimavr2 libsimavrparts1 libelf-dev pkg-config
    avrdude g++ make python3-venv
)

# --- 1. Debian packages --------------------------------------------------------------
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
    status="$(dpkg-query -W -f='${db:Status-Status}' "$pkg" 2>/dev/null || true)"
    [[ "$status" == "installed" ]] || missing+=("$pkg")
done
if ((${#missing[@]})); then
    if [[ "$(id -u)" -eq 0 ]]; then
        SUDO=()
    elif command -v sudo >/dev/null 2>&1; then
        SUDO=(sudo)
    else
        die "missing Debian packages (${missing[*]}); run as root or install sudo"
    fi
    say "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    "${SUDO[@]}" apt-get update -qq
    "${SUDO[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
    say "Debian packages present"
fi

# --- 2. Python virtual environment and editable install ------------------------------
VENV="$REPO_ROOT/.venv"
PY="$VENV/bin/python"
if [[ ! -x "$PY" ]]; then
    command -v python3 >/dev/null 2>&1 || die "python3 not found"
    python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
        || die "python3 >= 3.11 needed, found $(python3 -V 2>&1)"
    say "creating .venv ($(python3 -V 2>&1))"
    python3 -m venv "$VENV"
fi

[[ -f pyproject.toml ]] || die "pyproject.toml not found in $REPO_ROOT"
STAMP="$VENV/.arssmc-install-stamp"
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
have="$(cat "$STAMP" 2>/dev/null || true)"
if [[ "$want" != "$have" ]]; then
    say "pip install -e '.[dev,robustness]'"
    "$PY" -m pip install --disable-pip-version-check -q -e '.[dev,robustness]'
    printf '%s\n' "$want" >"$STAMP"
else
    say ".venv up to date"
fi

# --- 3. project-local PlatformIO core --------------------------------------------------
say "seeding .pio-core"
"$PY" -m arssmc_codegen.pio seed >/dev/null

# --- 4. simavr board harness (written elsewhere; optional) ---------------------------
if [[ -f host/simavr_board/Makefile ]]; then
    say "make -C host/simavr_board"
    make -s -C host/simavr_board
fi

say "done"
