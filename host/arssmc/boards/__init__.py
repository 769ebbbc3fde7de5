"""Boards the host talks to: emulated (simavr), native (host build) and serial (real).

``open_board(kind, spec, project_dir, port, mode)`` makes the board for ``arssmc hil``; the
rig (:mod:`arssmc.rig`) is the same code for all three. ``mode``: ``lockstep`` (emulated and
native boards: board time advances only as the rig asks) or ``realtime`` (every board;
the only mode of a real one).
"""

from __future__ import annotations

from pathlib import Path

from ..core.errors import BoardError
from .base import Board

BOARD_KINDS = ("emulated", "native", "serial")


def firmware_elf(project_dir: str | Path) -> Path:
    return Path(project_dir) / ".pio" / "build" / "megaADK" / "firmware.elf"


def native_program(project_dir: str | Path) -> Path:
    return Path(project_dir) / ".pio" / "build" / "host" / "program"


def open_board(kind: str, spec, project_dir: str | Path | None = None, port: str | None = None,
               mode: str = "lockstep") -> Board:
    if kind == "emulated":
        from .emulated_rig import EmulatedRigBoard

        elf = firmware_elf(project_dir or ".")
        if not elf.is_file():
            raise BoardError(f"emulated board: {elf} not found; run `arssmc build {project_dir}`")
        return EmulatedRigBoard(elf, spec, mode)
    if kind == "native":
        from .native import NativeBoard

        return NativeBoard.for_spec(native_program(project_dir or "."), spec, mode)
    if mode != "realtime" and kind == "serial":
        raise BoardError(f"{kind} board: only --mode realtime is possible (it keeps its own clock)")
    if kind == "serial":
        from .serial_board import SerialBoard

        return SerialBoard(port or "", spec.board.baud)
    raise BoardError(f"--board: expected one of {', '.join(BOARD_KINDS)}, got {kind!r}")
