"""The emulated Mega ADK as a serial device: its own boot loader, a reset on every open, real time.

Contract: :func:`emulated_mega_adk` makes an :class:`~arssmc.boards.emulated.EmulatedBoard`
that behaves like the real board on a serial port (Arduino's stk500v2 boot loader with the
Mega ADK's fuses, a reset on every open of its pty as the DTR pulse gives, real time at
:data:`BOARD_RT_PRIORITY`); ``python -m arssmc.boards.mega_adk`` (:func:`serve_main`) serves
one on a pty until stopped. ``arssmc flash`` uploads through the boot loader and
``arssmc hil --board serial`` runs on the same pty (``docs/emulated-board.md``).
"""

from __future__ import annotations

import os
import signal
import threading
import time

from .emulated import EmulatedBoard
from .emulated_mcu import MEGA_ADK_BOOTLOADER
from .rt_priority import BOARD_RT_PRIORITY
from .simavr_harness import EmulatorError

def emulated_mega_adk(elf_path: str | os.PathLike | None = None, **kwargs) -> EmulatedBoard:
    """An emulated Mega ADK that behaves like the real one on a serial port: Arduino's
    stk500v2 boot loader with the Mega ADK fuses, a reset on every open of its pty (the DTR
    pulse), real time at :data:`BOARD_RT_PRIORITY` with simavr batching, and the application
    section erased unless ``elf_path`` is given. Start it, then
    ``start_seconds(...)`` to let it run while ``arssmc flash`` / ``arssmc hil --board serial``
    use :attr:`EmulatedBoard.pty_path`. ``kwargs`` override the constructor's arguments."""
    opts = dict(bootloader=MEGA_ADK_BOOTLOADER, reset_on_open=True, mode="realtime",
                batch_cycles=1000, rt_priority=BOARD_RT_PRIORITY)
    opts.update(kwargs)
    return EmulatedBoard(elf_path, **opts)


def serve_main(argv: list[str] | None = None) -> int:
    """``python -m arssmc.boards.mega_adk [--elf ELF] [--seconds S]``: run an emulated Mega ADK
    (:func:`emulated_mega_adk`) in real time, print its serial port, serve until Ctrl-C /
    SIGTERM or ``S`` seconds; then ``arssmc flash DIR --port PTY`` and
    ``arssmc hil --board serial --port PTY`` talk to it as to a real board."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m arssmc.boards.mega_adk",
                                     description="an emulated Arduino Mega ADK on a pty (boot "
                                                 "loader, reset on open, real time)")
    parser.add_argument("--elf", default=None, help="application already in flash (default: erased)")
    parser.add_argument("--seconds", type=float, default=3600.0, help="serve this long (default 3600)")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        with emulated_mega_adk(args.elf) as board:
            board.start_seconds(args.seconds)
            print(f"pty: {board.pty_path}", flush=True)
            deadline = time.monotonic() + args.seconds
            while not stop.is_set() and time.monotonic() < deadline:
                stop.wait(0.2)
            res = board.stop() if stop.is_set() else board.wait()
            print(f"served {res.time_s:.1f} s of board time; {board.opens} opens (resets); "
                  f"worst lag behind the wall clock {res.lag_max_us / 1000:.1f} ms", flush=True)
    except EmulatorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(serve_main())
