"""Shared fixtures of the emulator tier: firmware generated and built once per test run."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MEGA = REPO / "profiles" / "mega-adk.toml"
BOARD_FIXTURE_SRC = Path(__file__).parent / "fixtures" / "board_fixture.c"


def pytest_addoption(parser):
    parser.addoption("--port", default=None, help="serial port of a real Mega ADK for the board tier")


def _toolchain_missing() -> str | None:
    for tool in ("avr-gcc", "make", "cc"):
        if shutil.which(tool) is None:
            return f"{tool} not found (run scripts/setup.sh)"
    return None


@pytest.fixture(scope="session")
def mega_spec():
    from arssmc.core.spec import load_spec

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


def build_elf(out_dir: Path, src: Path, *defines: str) -> Path:
    """Compile one fixture with avr-gcc (skips the test when the tools are missing)."""
    from arssmc.boards.simavr_harness import EmulatorError, harness_path

    avr_gcc = shutil.which("avr-gcc")
    if avr_gcc is None:
        pytest.skip("avr-gcc is not installed (apt-get install gcc-avr avr-libc)")
    try:
        harness_path()
    except EmulatorError as e:
        pytest.skip(f"simavr harness unavailable: {e}")
    out = out_dir / (src.stem + "".join(f"_{d.lower()}" for d in defines) + ".elf")
    subprocess.run([avr_gcc, "-mmcu=atmega2560", "-DF_CPU=16000000UL", "-Os", "-std=gnu11",
                    "-Wall", "-Wextra", "-Werror", *(f"-D{d}" for d in defines),
                    "-o", str(out), str(src)], check=True, capture_output=True)
    return out


@pytest.fixture
def build_fixture(tmp_path):
    """``build_fixture(src, *defines)``: :func:`build_elf` into the test's tmp_path."""
    return lambda src, *defines: build_elf(tmp_path, src, *defines)


@pytest.fixture(scope="session")
def fixture_elf(tmp_path_factory) -> Path:
    """hil_tests/fixtures/board_fixture.c built once (its header lists its exact cycle counts)."""
    return build_elf(tmp_path_factory.mktemp("fixture"), BOARD_FIXTURE_SRC)
