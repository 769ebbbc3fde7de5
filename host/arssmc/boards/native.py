"""The native board: the generated firmware built for the host (POSIX HAL) on a pty.

``pio run -e host`` (or ``arssmc build DIR --env host``) builds ``.pio/build/host/program``
from the very sources the ATmega2560 build uses, with ``rt_hal_posix.cpp`` in place of the
Arduino HAL. This board creates a pty pair, starts the program with ``--port <slave>`` and
talks to it on the master side. The program keeps its own wall clock, so this board runs
in real time only (``advance`` waits for the wall-clock deadline).
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import termios
import tty
from pathlib import Path

from ..errors import BoardError
from .base import Board, Transport, WallClockPacer


class PtyMaster(Transport):
    """The host's end of a pty pair, non-blocking."""

    def __init__(self):
        self.fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd, termios.TCSANOW)
        os.set_blocking(self.fd, False)
        self.slave_path = os.ttyname(self.slave_fd)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                continue
            view = view[n:]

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


class NativeBoard(Board):
    kind = "native"
    lockstep = False

    def __init__(self, program: str | os.PathLike):
        self.program = Path(program)
        if not self.program.is_file():
            raise BoardError(f"native board: program {self.program} not found; build the "
                             f"project with `arssmc build DIR --env host` first")
        self._proc: subprocess.Popen | None = None
        self._pty: PtyMaster | None = None
        self._log = None
        self._pacer = WallClockPacer()

    def open(self) -> Transport:
        self._pty = PtyMaster()
        self._log = tempfile.TemporaryFile()
        self._proc = subprocess.Popen([str(self.program), "--port", self._pty.slave_path],
                                      stdin=subprocess.DEVNULL, stdout=self._log,
                                      stderr=subprocess.STDOUT, start_new_session=True)
        return self._pty

    def advance(self, seconds: float) -> None:
        if self._proc is not None and self._proc.poll() is not None:
            raise BoardError(f"native board: program exited with code {self._proc.returncode}")
        self._pacer.advance(seconds)
        return None

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            os.killpg(self._proc.pid, signal.SIGTERM)
            try:
                self._proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                os.killpg(self._proc.pid, signal.SIGKILL)
                self._proc.wait(timeout=3)
        if self._pty is not None:
            self._pty.close()
        if self._log is not None:
            self._log.close()
        self._proc = self._pty = self._log = None
