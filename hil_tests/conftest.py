"""Shared fixtures of the emulator tier: firmware generated and built once per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MEGA = REPO / "profiles" / "mega-adk.toml"


def pytest_addoption(parser):
    parser.addoption("--port", default=None, help="serial port of a real Mega ADK for the board tier")


def _toolchain_missing() -> str | None:
    for tool in ("avr-gcc", "make", "cc"):
        if shutil.which(tool) is None:
            return f"{tool} not found (run scripts/setup.sh)"
    return None


@pytest.fixture(scope="session")
def mega_spec():
    from arssmc.spec import load_spec

    return load_spec(MEGA)


@pytest.fixture(scope="session")
def firmware(tmp_path_factory, mega_spec):
    """Build the default profile for trajectories I and II (ELF and host program each)."""
    missing = _toolchain_missing()
    if missing:
        pytest.fail(missing)
    from arssmc.hil_cli import prepare_firmware

    root = tmp_path_factory.mktemp("firmware")
    out = {}
    for traj in ("I", "II"):
        project = prepare_firmware(mega_spec, "arssmc", traj, "emulated", root / traj)
        from arssmc_codegen import pio

        pio.build(project, "host")
        out[traj] = project
    return out
