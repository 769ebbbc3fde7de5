"""SIL tier: the POSIX HAL's lockstep clock (firmware/include/rt_hal.h, "POSIX: real time
and lockstep"), driven through firmware/tests/clock_driver.cpp as the host would drive it.

The driver runs a 1000 us period scheduler and answers on the pty with "B <us> <byte>" for
every byte it reads and "P <us> <n>" for every period; its pin 2 duty is n mod 256.
"""

from __future__ import annotations

import math
import os
import select
import shutil
import socket
import struct
import subprocess
import time
import tty
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
CXXFLAGS = ["-std=gnu++11", "-Wall", "-Wextra", "-Werror", "-O2"]
GRANT = struct.Struct("<QQ")
PINS = 70
REPORT = struct.Struct(f"<QQQ{PINS}s{PINS}s")
CHAR_NS = round(10 * 1e9 / 115200)  # one 8N1 byte at the driver's 115200 baud
EXIT_TIMEOUT_S = 5.0

pytestmark = pytest.mark.sil


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    if shutil.which("g++") is None:
        pytest.skip("g++ not installed (the sil tier needs a host C++ compiler)")
    exe = tmp_path_factory.mktemp("clock_driver") / "clock_driver"
    cmd = ["g++", *CXXFLAGS, f"-I{FIRMWARE / 'include'}", str(FIRMWARE / "src" / "rt_hal_posix.cpp"),
           str(FIRMWARE / "tests" / "clock_driver.cpp"), "-o", str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", f"{' '.join(cmd)}\n{res.stderr}"
    return exe


class Host:
    """The host's side: a pty master, the control socket, and the driver process."""

    def __init__(self, exe: Path, clock_arg: list[str] | None = None):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        path = os.ttyname(slave)
        self.sock, theirs = socket.socketpair()
        self.sock.settimeout(EXIT_TIMEOUT_S)
        args = clock_arg if clock_arg is not None else ["--clock-fd", str(theirs.fileno())]
        self.proc = subprocess.Popen([str(exe), "--port", path, *args], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     pass_fds=(theirs.fileno(),))
        theirs.close()
        os.close(slave)
        self.written = 0
        self.out = b""

    def write(self, data: bytes) -> None:
        self.written += os.write(self.master, data)

    def grant(self, until_us: int) -> tuple[int, int, int, bytes, bytes]:
        self.sock.sendall(GRANT.pack(until_us, self.written))
        buf = b""
        while len(buf) < REPORT.size:
            chunk = self.sock.recv(REPORT.size - len(buf))
            assert chunk, f"the driver closed the channel: {self.finish()[1]}"
            buf += chunk
        now_us, rx, tx, duty, level = REPORT.unpack(buf)
        self._read_until(tx)
        return now_us, rx, tx, duty, level

    def _read_until(self, total: int) -> None:
        deadline = time.monotonic() + EXIT_TIMEOUT_S
        while len(self.out) < total and time.monotonic() < deadline:
            if select.select([self.master], [], [], 0.1)[0]:
                self.out += os.read(self.master, total - len(self.out))
        assert len(self.out) == total, (len(self.out), total)

    def lines(self) -> list[tuple[str, int, int]]:
        return [(t, int(a), int(b)) for t, a, b in (x.split() for x in self.out.decode().splitlines())]

    def finish(self) -> tuple[int, str]:
        """Close the control channel and wait; returns (exit code, stderr)."""
        self.sock.close()
        try:
            _, err = self.proc.communicate(timeout=EXIT_TIMEOUT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.communicate()
            os.close(self.master)
        return self.proc.returncode, err.decode()


def test_lockstep_clock_meets_every_deadline_and_byte_arrival_exactly(driver):
    host = Host(driver)
    try:
        r1 = host.grant(2500)  # not a period multiple: periods still land on 1000 and 2000
        host.write(b"abc")     # written at 2500 us: arrive one character time apart
        r2 = host.grant(4000)
        r3 = host.grant(10_000)
    finally:
        code, err = host.finish()
    assert code == 0, err
    arrivals = [math.ceil((2_500_000 + (i + 1) * CHAR_NS) / 1000) for i in range(3)]
    assert arrivals == [2587, 2674, 2761]  # 86.8 us per byte at 115200 baud
    expected = [("P", 1000, 1), ("P", 2000, 2),
                ("B", arrivals[0], ord("a")), ("B", arrivals[1], ord("b")), ("B", arrivals[2], ord("c")),
                *[("P", 1000 * n, n) for n in range(3, 10)]]
    assert host.lines() == expected
    # a report is the state at until_us before anything the firmware does at until_us
    assert (r1[0], r1[1], r1[3][2], r1[4][3]) == (2500, 0, 2, 0)
    assert (r2[0], r2[1], r2[3][2], r2[4][3]) == (4000, 3, 3, 1)
    assert (r3[0], r3[1], r3[3][2], r3[4][3]) == (10_000, 3, 9, 1)
    assert "lockstep=1 clock_eof=1 clock_us=10000 grants=3 rx=3 dropped=0" in err


def test_lockstep_run_depends_only_on_grants_and_bytes(driver):
    outs = []
    for _ in range(2):
        host = Host(driver)
        try:
            for k in range(1, 40):
                host.write(bytes([k]) * (k % 5))
                host.grant(k * 700)
        finally:
            host.finish()
        outs.append(host.out)
    assert outs[0] == outs[1] and outs[0].count(b"P ") == 27  # 39 grants of 700 us: 27 periods


def test_lockstep_ends_cleanly_when_the_host_closes_the_control_channel(driver):
    host = Host(driver)
    host.grant(3000)
    t0 = time.monotonic()
    code, err = host.finish()  # the driver is blocked waiting for the next grant
    assert code == 0 and time.monotonic() - t0 < 2.0, err
    assert "clock_eof=1 clock_us=3000 grants=1" in err


def test_lockstep_ends_when_the_pty_closes_before_the_announced_bytes(driver):
    host = Host(driver)
    host.grant(1000)
    host.written += 5  # announce 5 bytes that never come, then hang up the pty
    host.sock.sendall(GRANT.pack(2000, host.written))
    os.close(host.master)
    host.master = os.open("/dev/null", os.O_RDONLY)  # keep finish() simple
    code, err = host.finish()
    assert code == 0, err
    assert "lockstep ends: the serial port closed" in err and "clock_eof=1" in err


@pytest.mark.parametrize("arg", [["--clock-fd", "999"], ["--clock-fd=x"]])
def test_lockstep_with_a_bad_clock_fd_says_what_it_expected_and_exits(driver, arg):
    host = Host(driver, clock_arg=arg)
    code, err = host.finish()
    assert code == 0
    assert "--clock-fd: expected the number of an open file descriptor" in err
    assert "lockstep=1 clock_eof=1 clock_us=0 grants=0" in err


def test_lockstep_rejects_a_grant_that_goes_back_in_time(driver):
    host = Host(driver)
    host.grant(5000)
    host.sock.sendall(GRANT.pack(4000, host.written))
    code, err = host.finish()
    assert code == 0
    assert "bad grant until_us=4000" in err and "expected at least 5000" in err


def test_native_board_names_the_expected_mode_and_lockstep_inputs(tmp_path):
    from arssmc.boards.native import NativeBoard
    from arssmc.core.errors import BoardError

    program = tmp_path / "program"
    program.write_bytes(b"")
    with pytest.raises(BoardError, match="expected one of lockstep, realtime, got 'fast'"):
        NativeBoard(program, mode="fast")
    with pytest.raises(BoardError, match="lockstep needs the wheels' PWM and direction pins"):
        NativeBoard(program, mode="lockstep")
    assert NativeBoard(program, mode="realtime").lockstep is False
