"""The native board: the generated firmware built for the host (POSIX HAL) on a pty.

``pio run -e host`` (or ``arssmc build DIR --env host``) builds ``.pio/build/host/program``
from the very sources the ATmega2560 build uses, with ``rt_hal_posix.cpp`` in place of the
Arduino HAL. This board creates a pty pair, starts the program with ``--port <slave>`` and
talks to it on the master side. Two modes:

- ``lockstep`` (default): the program also gets ``--clock-fd N``, its end of a socket pair,
  and runs on a virtual clock that only this board advances (the HAL contract is in
  ``firmware/include/rt_hal.h``, "POSIX: real time and lockstep"). ``advance(s)`` grants
  the time up to the absolute target ``round(T 1e6)`` us (T = board time so far; every
  multiple of the control period in between is a grant boundary too) and returns the PWM
  duties and direction levels the firmware holds at the end (:class:`Readback`), like the
  emulated board. Host bytes reach the firmware at the line rate of its baud; its work
  takes no virtual time. A run is a function of the spec and the scenario: host load
  cannot change it.
- ``realtime``: the program keeps its own wall clock; ``advance`` waits for the wall-clock
  deadline and returns ``None`` (the rig then applies the telemetry voltages). The program
  runs at :data:`~arssmc.boards.rt_priority.BOARD_RT_PRIORITY` where the system permits
  (:attr:`NativeBoard.rt_priority_granted` says whether it was).
"""

from __future__ import annotations

import os
import select
import signal
import socket
import struct
import subprocess
import tempfile
import termios
import time
import tty
from pathlib import Path

from ..core.errors import BoardError
from .base import Board, Readback, Transport, WallClockPacer
from .rt_priority import BOARD_RT_PRIORITY, set_realtime_priority

MODES = ("lockstep", "realtime")
HAL_PINS = 70  # RT_HAL_POSIX_PINS
GRANT = struct.Struct("<QQ")  # until_us, host_bytes_total
REPORT = struct.Struct(f"<QQQ{HAL_PINS}s{HAL_PINS}s")  # now_us, rx, tx totals, duties, levels
REPLY_TIMEOUT_S = 10.0  # a grant of a few ms must be answered long before (hang guard)
CYCLES_PER_US = 16  # the HAL's "16 MHz equivalent" cycle count


class PtyMaster(Transport):
    """The host's end of a pty pair, non-blocking."""

    def __init__(self):
        self.fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd, termios.TCSANOW)
        os.set_blocking(self.fd, False)
        self.slave_path = os.ttyname(self.slave_fd)
        self.bytes_written = 0

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                continue
            view = view[n:]
            self.bytes_written += n

    def read_available(self) -> bytes:
        chunks = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, OSError):
                break
            if not data:
                break
            chunks.append(data)
        return b"".join(chunks)

    def close(self) -> None:
        for fd in (self.fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass


class LockstepPty(PtyMaster):
    """The pty in lockstep: the rig reads exactly the bytes the firmware wrote up to the
    last report (a pty delivers them asynchronously, so :meth:`collect` waits for them)."""

    def __init__(self):
        super().__init__()
        self._pending = bytearray()
        self.bytes_read = 0

    def collect(self, tx_total: int, timeout_s: float = REPLY_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while self.bytes_read < tx_total:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.fd], [], [], left)[0]:
                raise BoardError(f"native board: the firmware wrote {tx_total} bytes, "
                                 f"{self.bytes_read} reached the host within {timeout_s:g} s")
            try:
                data = os.read(self.fd, tx_total - self.bytes_read)
            except BlockingIOError:
                continue
            if not data:
                raise BoardError("native board: the pty closed")
            self._pending += data
            self.bytes_read += len(data)

    def read_available(self) -> bytes:
        out = bytes(self._pending)
        self._pending.clear()
        return out


class NativeBoard(Board):
    """The host build on a pty; ``mode`` is ``"lockstep"`` or ``"realtime"`` (module docstring).

    ``pwm_pins`` / ``dir_pins`` (Arduino numbers, one per wheel) say which pins the
    lockstep :class:`Readback` reports; ``period_us`` is the control period, whose
    multiples are always grant boundaries.
    """

    kind = "native"

    def __init__(self, program: str | os.PathLike, mode: str = "lockstep",
                 pwm_pins: tuple[int, ...] = (), dir_pins: tuple[int, ...] = (), period_us: int = 0):
        if mode not in MODES:
            raise BoardError(f"native board: --mode expected one of {', '.join(MODES)}, got {mode!r}")
        self.program = Path(program)
        if not self.program.is_file():
            raise BoardError(f"native board: program {self.program} not found; build the "
                             f"project with `arssmc build DIR --env host` first")
        if mode == "lockstep" and (not pwm_pins or len(pwm_pins) != len(dir_pins) or period_us <= 0):
            raise BoardError("native board: lockstep needs the wheels' PWM and direction pins "
                             "and the control period (use open_board, which takes them from the spec)")
        self.mode = mode
        self.lockstep = mode == "lockstep"
        self.pwm_pins, self.dir_pins, self.period_us = tuple(pwm_pins), tuple(dir_pins), int(period_us)
        self._proc: subprocess.Popen | None = None
        self._pty: PtyMaster | None = None
        self._clock: socket.socket | None = None
        self._log = None
        self._pacer = WallClockPacer()
        self._time_s = 0.0
        self._granted_us = 0
        self._last: Readback | None = None
        self.grants = 0
        self.rt_priority_granted = False

    @classmethod
    def for_spec(cls, program: str | os.PathLike, spec, mode: str = "lockstep") -> "NativeBoard":
        wheels = spec.board.wheels
        return cls(program, mode, pwm_pins=tuple(w.pwm for w in wheels),
                   dir_pins=tuple(w.dir[0] for w in wheels),
                   period_us=round(spec.controller.period_s * 1e6))

    # ------------------------------------------------------------------ Board
    def open(self) -> Transport:
        self._log = tempfile.TemporaryFile()
        if not self.lockstep:
            self._pty = PtyMaster()
            self._proc = self._spawn([])
            self.rt_priority_granted = set_realtime_priority(self._proc.pid, BOARD_RT_PRIORITY)
            return self._pty
        self._pty = LockstepPty()
        self._clock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._proc = self._spawn(["--clock-fd", str(theirs.fileno())], pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        self._clock.settimeout(REPLY_TIMEOUT_S)
        self._last = Readback(0, tuple(0.0 for _ in self.pwm_pins), tuple(0 for _ in self.dir_pins))
        return self._pty

    def advance(self, seconds: float) -> Readback | None:
        if not self.lockstep:
            if self._proc is not None and self._proc.poll() is not None:
                raise BoardError(f"native board: program exited with code {self._proc.returncode}"
                                 f"{self._log_tail()}")
            self._pacer.advance(seconds)
            return None
        self._time_s += seconds
        target_us = round(self._time_s * 1e6)
        for until_us in self._grant_targets(self._granted_us, target_us):
            self._grant(until_us)
        return self._last

    def close(self) -> None:
        if self._clock is not None:
            self._clock.close()  # lockstep: the program sees EOF and leaves its loop
            self._clock = None
            self._wait_exit(1.0)
        if self._proc is not None and self._proc.poll() is None:
            os.killpg(self._proc.pid, signal.SIGTERM)
            if not self._wait_exit(3.0):
                os.killpg(self._proc.pid, signal.SIGKILL)
                self._proc.wait(timeout=3)
        if self._pty is not None:
            self._pty.close()
        if self._log is not None:
            self._log.close()
        self._proc = self._pty = self._log = None

    # ------------------------------------------------------------------ lockstep
    def _grant_targets(self, from_us: int, to_us: int) -> list[int]:
        """Grant boundaries in (from_us, to_us]: each period multiple, then to_us."""
        p = self.period_us
        out = list(range((from_us // p + 1) * p, to_us, p))
        if to_us > from_us:
            out.append(to_us)
        return out

    def _grant(self, until_us: int) -> None:
        assert self._clock is not None and isinstance(self._pty, LockstepPty)
        try:
            self._clock.sendall(GRANT.pack(until_us, self._pty.bytes_written))
            reply = self._recv_report()
        except (OSError, socket.timeout) as exc:
            raise BoardError(f"native board: no report for the grant to {until_us} us ({exc})"
                             f"{self._exit_note()}") from exc
        now_us, rx_total, tx_total, duties, levels = REPORT.unpack(reply)
        if now_us != until_us or rx_total != self._pty.bytes_written:
            raise BoardError(f"native board: report at {now_us} us with {rx_total} bytes taken, "
                             f"expected {until_us} us and {self._pty.bytes_written} bytes")
        self._pty.collect(tx_total)
        self._granted_us = until_us
        self.grants += 1
        self._last = Readback(now_us * CYCLES_PER_US, tuple(duties[p] / 255.0 for p in self.pwm_pins),
                              tuple(levels[p] for p in self.dir_pins))

    def _recv_report(self) -> bytes:
        assert self._clock is not None
        buf = bytearray()
        while len(buf) < REPORT.size:
            chunk = self._clock.recv(REPORT.size - len(buf))
            if not chunk:
                raise OSError("the control channel closed")
            buf += chunk
        return bytes(buf)

    # ------------------------------------------------------------------ process
    def _spawn(self, extra: list[str], pass_fds: tuple[int, ...] = ()) -> subprocess.Popen:
        assert self._pty is not None
        return subprocess.Popen([str(self.program), "--port", self._pty.slave_path, *extra],
                                stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                start_new_session=True, pass_fds=pass_fds)

    def _wait_exit(self, timeout_s: float) -> bool:
        if self._proc is None:
            return True
        try:
            self._proc.wait(timeout=timeout_s)
            return True
        except subprocess.TimeoutExpired:
            return False

    def _exit_note(self) -> str:
        if self._proc is not None and self._wait_exit(0.5):
            return f"; program exited with code {self._proc.returncode}{self._log_tail()}"
        return self._log_tail()

    def _log_tail(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        text = self._log.read().decode(errors="replace").strip()
        return f"; its output ends: {text[-400:]}" if text else ""
