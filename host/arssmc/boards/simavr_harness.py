"""The ``arssmc-board`` harness executable: where it is, building it, and how its process runs.

Contract: :func:`harness_path` returns an up-to-date executable (``$ARSSMC_BOARD_HARNESS``,
or the build of ``host/simavr_board`` with ``make``, redone when a source is newer; one build
at a time across processes) or raises :class:`EmulatorError`, the error of everything the
emulated board fails at. :class:`HarnessChannel` runs one harness process and speaks its control channel, one
command and one reply line at a time.
"""

from __future__ import annotations

import fcntl
import os
import select
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from arssmc.core import resources
from arssmc.core.errors import BoardError

from .rt_priority import set_realtime_priority

_BOARD_DIR = resources.harness_source_dir()
_BUILD_DIR = resources.harness_build_dir()
_HARNESS = _BUILD_DIR / "arssmc-board"
_HARNESS_ENV = "ARSSMC_BOARD_HARNESS"


class EmulatorError(BoardError):
    """The emulated board could not be built, started or driven."""


def harness_sources() -> list[Path]:
    """The files the harness is built from: its C sources and headers, and the Makefile."""
    return sorted(p for p in _BOARD_DIR.iterdir()
                  if p.suffix in (".c", ".h") or p.name == "Makefile")


def _newest_source_mtime() -> float:
    return max(p.stat().st_mtime for p in harness_sources())


def _simavr_dev_present() -> bool:
    if Path("/usr/include/simavr/sim_avr.h").exists():
        return True
    pc = shutil.which("pkg-config")
    if pc is None:
        return False
    return subprocess.run([pc, "--exists", "simavr"], capture_output=True).returncode == 0


def harness_path(build: bool = True) -> Path:
    """Path of the ``arssmc-board`` harness, building it with make if missing or stale.

    Parameters
    ----------
    build : bool
        Run ``make -C host/simavr_board`` when the binary is missing or older than its
        sources. With ``False`` a missing binary raises.

    Returns
    -------
    pathlib.Path
        The executable. ``$ARSSMC_BOARD_HARNESS`` overrides the location (no build then).

    Raises
    ------
    EmulatorError
        If libsimavr-dev is missing, or make fails.
    """
    override = os.environ.get(_HARNESS_ENV)
    if override:
        p = Path(override)
        if not os.access(p, os.X_OK):
            raise EmulatorError(f"${_HARNESS_ENV}={override}: expected an executable harness")
        return p
    stale = not _HARNESS.exists() or _HARNESS.stat().st_mtime < _newest_source_mtime()
    if not stale:
        return _HARNESS
    if not build:
        raise EmulatorError(f"{_HARNESS} is missing or stale: run make -C {_BOARD_DIR} BUILD={_BUILD_DIR}")
    if not _simavr_dev_present():
        raise EmulatorError(
            "libsimavr-dev is missing: expected /usr/include/simavr/sim_avr.h "
            "(apt-get install libsimavr-dev libelf-dev pkg-config)")
    make = shutil.which("make")
    if make is None:
        raise EmulatorError("make is missing: expected GNU make to build the simavr harness")
    _BUILD_DIR.mkdir(parents=True, exist_ok=True)
    # one build at a time, also across processes (parallel test workers)
    with open(_BUILD_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if _HARNESS.exists() and _HARNESS.stat().st_mtime >= _newest_source_mtime():
                return _HARNESS
            proc = subprocess.run([make, "-C", str(_BOARD_DIR), f"BUILD={_BUILD_DIR}"],
                                  capture_output=True, text=True)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    if proc.returncode != 0 or not _HARNESS.exists():
        raise EmulatorError(
            f"building the simavr harness failed (make -C {_BOARD_DIR}, exit "
            f"{proc.returncode}):\n{proc.stdout[-2000:]}{proc.stderr[-4000:]}")
    return _HARNESS


class HarnessChannel:
    """A running harness process and its control channel: one command at a time, one reply
    line each; the harness's stderr is kept in a private temporary folder.

    The base of :class:`arssmc.boards.emulated.EmulatedBoard`, which builds the command line
    (:meth:`_spawn`) and the commands; :meth:`close` never hangs and never leaves the process
    running.
    """

    def __init__(self, reply_timeout_s: float):
        self.reply_timeout_s = float(reply_timeout_s)
        self._proc: subprocess.Popen | None = None
        self._tmpdir: Path | None = None
        self._stderr = None
        self._buf = b""
        self._lock = threading.Lock()
        self._pending: str | None = None   # command whose reply is still due
        self.rt_priority_granted = False   # the harness runs under SCHED_RR (rt_priority given)

    def _spawn(self, cmd: list[str], rt_priority: int | None) -> str:
        """Start the harness command line ``cmd`` and return its READY line (on failure the
        process is killed, :meth:`close` cleans up and :class:`EmulatorError` is raised)."""
        self._tmpdir = Path(tempfile.mkdtemp(prefix="arssmc-emu-"))
        self._stderr = open(self._tmpdir / "harness.stderr", "w+b")
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._stderr, cwd=self._tmpdir,
                                      start_new_session=True)
        if rt_priority is not None:
            self.rt_priority_granted = set_realtime_priority(self._proc.pid, rt_priority)
        try:
            line = self._read_line(min(self.reply_timeout_s, 30.0))
            if not line.startswith("READY"):
                raise EmulatorError(f"harness did not start: {line}{self._stderr_tail()}")
        except EmulatorError:
            self._kill()
            self.close()
            raise
        return line

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the harness (QUIT, then SIGTERM, then SIGKILL) and clean up. Never hangs."""
        proc = self._proc
        if proc is not None:
            if proc.poll() is None and self._pending is not None:
                # a slice is running: QUIT would wait behind it, SIGTERM stops it now
                proc.send_signal(signal.SIGTERM)
            if proc.poll() is None:
                try:
                    assert proc.stdin is not None
                    proc.stdin.write(b"QUIT\n")
                    proc.stdin.flush()
                except (BrokenPipeError, OSError, ValueError):
                    pass
                try:
                    proc.stdin.close()
                except (BrokenPipeError, OSError, ValueError):
                    pass
            try:
                proc.wait(timeout=timeout_s / 2)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=timeout_s / 2)
                except subprocess.TimeoutExpired:
                    self._kill()
            if proc.stdout is not None:
                proc.stdout.close()
            self._proc = None
            self._pending = None
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def _kill(self) -> None:
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.kill()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def __del__(self):
        try:
            if self._proc is not None and self._proc.poll() is None:
                self._proc.kill()
        except Exception:
            pass

    @property
    def tmpdir(self) -> Path | None:
        """This instance's private temporary folder (harness stderr lives there)."""
        return self._tmpdir

    @property
    def stderr_text(self) -> str:
        """Everything the harness printed on stderr so far (diagnostics)."""
        if self._stderr is None:
            return ""
        self._stderr.flush()
        pos = self._stderr.tell()
        self._stderr.seek(0)
        data = self._stderr.read()
        self._stderr.seek(pos)
        return data.decode("utf-8", "replace")

    def _command(self, text: str) -> str:
        self._send(text)
        return self._receive(None)

    def _send(self, text: str) -> None:
        proc = self._proc
        if proc is None or proc.poll() is not None:
            raise EmulatorError(f"{text.split()[0]}: the board is not running{self._stderr_tail()}")
        with self._lock:
            if self._pending is not None:
                raise EmulatorError(f"{text.split()[0]}: {self._pending} is still running")
            try:
                assert proc.stdin is not None
                proc.stdin.write(text.encode() + b"\n")
                proc.stdin.flush()
            except (BrokenPipeError, OSError) as e:
                raise EmulatorError(f"{text}: harness gone ({e}){self._stderr_tail()}") from None
            self._pending = text

    def _receive(self, timeout_s: float | None) -> str:
        cmd = self._pending
        line = self._read_line(self.reply_timeout_s if timeout_s is None else timeout_s)
        self._pending = None
        if line.startswith("ERR"):
            raise EmulatorError(f"{cmd}: {line}")
        return line

    def _read_line(self, timeout_s: float) -> str:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise EmulatorError(f"no reply from the harness within {timeout_s:.1f} s"
                                    f"{self._stderr_tail()}")
            r, _, _ = select.select([fd], [], [], min(left, 1.0))
            if not r:
                if proc.poll() is not None:
                    raise EmulatorError(f"harness exited with {proc.returncode}"
                                        f"{self._stderr_tail()}")
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                proc.poll()
                raise EmulatorError(f"harness closed its control channel (exit "
                                    f"{proc.returncode}){self._stderr_tail()}")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return line.decode("utf-8", "replace").rstrip("\r")

    def _stderr_tail(self) -> str:
        text = self.stderr_text.strip()
        return f"\nharness stderr:\n{text[-2000:]}" if text else ""
