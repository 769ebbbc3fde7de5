"""One board interface for the rig: emulated (simavr), native (host build on a pty), serial.

The rig only ever talks to a board through a byte stream (the serial link) plus
:meth:`Board.advance`, which lets ``seconds`` of board time pass:

- a **lockstep** board (the emulator, or the native build on its virtual clock) runs exactly
  that long and returns what its PWM and direction pins hold at the end (:class:`Readback`),
  so the plant sees the voltages the firmware really wrote, when it wrote them;
- a **real-time** board (serial, or the emulator or native build on the wall clock) is simply
  waited for until the wall-clock deadline; it returns ``None`` and the rig takes the
  voltages from the board's telemetry instead.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Readback:
    """Pin-level view of the motor outputs at the end of a slice (lockstep boards)."""

    cycle: int
    duties: tuple[float, ...]  # per wheel, in [0, 1]
    dir_levels: tuple[int, ...]  # per wheel, level of its (first) direction pin


class Transport(abc.ABC):
    """The serial link as the rig sees it: non-blocking reads, writes of whole frames."""

    @abc.abstractmethod
    def write(self, data: bytes) -> None: ...

    @abc.abstractmethod
    def read_available(self) -> bytes: ...


class SerialTransport(Transport):
    """A pyserial port (``timeout=0``), or anything with ``write`` and ``read``/``in_waiting``."""

    def __init__(self, port):
        self.port = port

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def read_available(self) -> bytes:
        chunks = []
        while True:
            data = self.port.read(4096)
            if not data:
                return b"".join(chunks)
            chunks.append(data)


class Board(abc.ABC):
    """A board the rig can drive. Use as a context manager."""

    kind: str = "?"
    lockstep: bool = False
    rt_priority_granted: bool | None = None  # real time: the board's process at SCHED_RR (None: no such process)

    @abc.abstractmethod
    def open(self) -> Transport:
        """Start/attach the board and return its serial link."""

    @abc.abstractmethod
    def advance(self, seconds: float) -> Readback | None:
        """Let ``seconds`` of board time pass (see the module docstring)."""

    def reset(self) -> None:
        """Reset the MCU (emulated board only)."""
        raise NotImplementedError(f"{self.kind} board: reset is not supported")

    def close(self) -> None:
        """Stop the board and release its resources; never hangs."""

    def __enter__(self) -> "Board":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class WallClockPacer:
    """Deadlines on the wall clock for real-time boards: ``advance`` sleeps until the next one."""

    def __init__(self):
        self._t0: float | None = None
        self._elapsed_s = 0.0
        self.late_max_s = 0.0  # how far behind the host ever fell

    def advance(self, seconds: float) -> None:
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
        self._elapsed_s += seconds
        wait = self._t0 + self._elapsed_s - now
        if wait > 0:
            time.sleep(wait)
        else:
            self.late_max_s = max(self.late_max_s, -wait)
