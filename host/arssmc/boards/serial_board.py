"""A real board on a serial port (any pyserial URL: /dev/ttyACM0, socket://..., a pty).

Opening a Mega's USB serial port pulses DTR, which resets the ATmega2560; the boot loader
waits about a second, then the firmware sends its HELLO frame, which the rig waits for.
Runs in real time: :meth:`SerialBoard.advance` waits for wall-clock deadlines.

Phase: the board's control periods run on its own crystal, so a pose sent at an arbitrary
wall-clock phase may complete right at the board's period boundary, where a little host
latency decides whether it counts for this period or the next (stale periods and two poses
in one). Once, at the first control period, the host therefore places its deadlines so that
each pose frame completes in the middle of the board's period: the board's period start is
estimated from TELEMETRY frames (arrival time minus the frame's time on the wire minus the
``step_cycles`` it reports; the median over the latest :data:`PHASE_SAMPLES` frames), the
pose's time on the wire from the pose frame the host just wrote. This is done at the control
periods :data:`ALIGN_AT_PERIODS` (the first, then with more frames), each time moving the
deadline later by less than one period; otherwise the deadlines are plain wall-clock periods
(no feedback loop with the board's clock).
"""

from __future__ import annotations

import math
import select
import statistics
import time

import serial

from ..core.errors import BoardError
from ..core.protocol import LinkReceiver
from .base import Board, SerialTransport, Transport

F_CPU_HZ = 16_000_000
BITS_PER_BYTE = 10  # 8N1 on the wire
ALIGN_AT_PERIODS = (1, 20)  # control periods at which the deadlines are placed
PHASE_SAMPLES = 9  # latest TELEMETRY frames whose median period start places them


def aligned_deadline(period_starts: list[float], pose_bytes: int, baud: int, period_s: float,
                     planned: float) -> float:
    """The deadline in ``[planned, planned + period_s)`` at which a pose of ``pose_bytes``
    sent then completes in the middle of the board's period.

    ``period_starts``: estimates of the board's period starts (wall-clock seconds, one per
    TELEMETRY frame); the median of the last :data:`PHASE_SAMPLES`, folded onto the latest,
    is taken: robust to a frame read late and to frames that came early while an emulated
    board caught up after a stall."""
    recent = period_starts[-PHASE_SAMPLES:]
    ref = recent[-1]
    start = statistics.median(s + round((ref - s) / period_s) * period_s for s in recent)
    target = start + period_s / 2 - pose_bytes * BITS_PER_BYTE / baud
    return target + math.ceil((planned - target) / period_s) * period_s


class _ClockedTransport(Transport):
    """The port as the rig sees it, plus the arrival time of every TELEMETRY frame."""

    def __init__(self, port, baud: int):
        self._inner = SerialTransport(port)
        self._rx = LinkReceiver("board_to_host", keep_rejects=0)
        self._held = bytearray()
        self._frame_bytes = 0  # bytes of the frame being received
        self.baud = baud
        self.period_starts: list[float] = []  # estimated board period start per TELEMETRY
        self.last_write_bytes = 0

    def write(self, data: bytes) -> None:
        self._inner.write(data)
        self.last_write_bytes = len(data)

    def pull(self) -> None:
        """Read what the port has now (kept for the rig) and time-stamp its TELEMETRY frames."""
        data = self._inner.read_available()
        if not data:
            return
        now = time.monotonic()
        self._held += data
        sizes = []
        for part in data.split(b"\0")[:-1]:  # every completed frame in this chunk
            sizes.append(self._frame_bytes + len(part) + 1)
            self._frame_bytes = 0
        self._frame_bytes += len(data) - (data.rfind(b"\0") + 1)
        frames = [f for f in self._rx.feed(data)]
        if len(frames) == len(sizes):
            for f, size in zip(frames, sizes):
                if f.name == "TELEMETRY":
                    wire_s = size * BITS_PER_BYTE / self.baud
                    self.period_starts.append(now - wire_s - int(f.fields["step_cycles"]) / F_CPU_HZ)

    def read_available(self) -> bytes:
        self.pull()
        data, self._held = bytes(self._held), bytearray()
        return data


class SerialBoard(Board):
    kind = "serial"
    lockstep = False

    def __init__(self, port: str, baud: int, *, align_phase: bool = True):
        if not port:
            raise BoardError("serial board: --port is required (a device such as /dev/ttyACM0 "
                             "or a pyserial URL)")
        self.port_name = port
        self.baud = baud
        self.align_phase = align_phase
        self.phase_shift_s: float | None = None  # how far the first deadline was moved
        self.late_max_s = 0.0  # how far behind its deadlines the host ever fell
        self._port = None
        self._link: _ClockedTransport | None = None
        self._next: float | None = None
        self._periods = 0

    def open(self) -> Transport:
        try:
            self._port = serial.serial_for_url(self.port_name, baudrate=self.baud, timeout=0)
        except (serial.SerialException, ValueError) as exc:
            raise BoardError(f"serial board: cannot open --port {self.port_name}: {exc}") from exc
        self._link = _ClockedTransport(self._port, self.baud)
        return self._link

    def advance(self, seconds: float) -> None:
        """Wait until the next deadline, ``seconds`` after the previous one (the deadlines of
        the first control periods are placed as the module docstring says)."""
        link = self._link
        if link is None:
            raise BoardError("serial board: advance before open")
        now = time.monotonic()
        if self._next is None:
            self._next = now
        if not self._periods and not (link.last_write_bytes and link.period_starts):
            self._next += seconds  # still waiting for HELLO
            return self._sleep_until(self._next)
        self._periods += 1  # the rig's first pose is out: the control loop has begun
        self._next += seconds
        if self.align_phase and self._periods in ALIGN_AT_PERIODS:
            link.pull()
            planned = self._next
            self._next = aligned_deadline(link.period_starts, link.last_write_bytes, self.baud,
                                          seconds, planned)
            self.phase_shift_s = self._next - planned
        return self._sleep_until(self._next)

    def _sleep_until(self, deadline: float) -> None:
        wait = deadline - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            self.late_max_s = max(self.late_max_s, -wait)
        return None

    def _wait_readable(self, timeout_s: float) -> None:
        """Until the port has bytes or ``timeout_s`` passed (1 ms steps for ports without a
        file descriptor, e.g. loop://)."""
        timeout_s = max(timeout_s, 0.0)
        try:
            fd = self._port.fileno()
        except (AttributeError, OSError, ValueError, serial.SerialException):
            fd = None
        if fd is None:
            time.sleep(min(0.001, timeout_s))
        else:
            select.select([fd], [], [], timeout_s)

    def close(self) -> None:
        if self._port is not None:
            self._port.close()
            self._port = None
