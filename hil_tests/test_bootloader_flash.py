"""The real-board path on the emulated Mega ADK: Arduino's stk500v2 boot loader with the
board's fuses, avrdude's ``wiring`` upload through it, and ``arssmc hil --board serial`` on
the same pty in real time.

Real time on a shared machine: the harness runs at
:data:`~arssmc.boards.rt_priority.BOARD_RT_PRIORITY` and the ``arssmc hil`` process at
:data:`~arssmc.boards.rt_priority.HOST_RT_PRIORITY` (round-robin real-time scheduling where
permitted), and the run is compared with the lockstep run (IAE within 1.5x per axis) in one
attempt. Where the run's START falls in the board's period no longer matters: the board's
sample clock follows the poses' seq (the host tick), so its reference is that of each pose's
own time whichever period takes it. The run must complete with no damaged or refused frame.
"""

from __future__ import annotations

import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from arssmc.boards.emulated_elf import elf_flash_image
from arssmc.boards.emulated_mcu import MEGA_ADK_BOOTLOADER
from arssmc.boards.mega_adk import emulated_mega_adk
from arssmc.boards.rt_priority import HOST_RT_PRIORITY, set_realtime_priority
from arssmc.boards.simavr_harness import harness_path

pytestmark = pytest.mark.emulator

REPO = Path(__file__).resolve().parents[1]
MEGA = REPO / "profiles" / "mega-adk.toml"
ARSSMC = [sys.executable, "-m", "arssmc"]
IAE_RATIO_MAX = 1.5
BOOT_SECTION = 0x3E000  # 4096 words below the top of the 256 KiB flash (high fuse 0xD8)


def _need_tools():
    for tool in ("avrdude", "avr-gcc"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (scripts/setup.sh)")
    if not MEGA_ADK_BOOTLOADER.is_file():
        pytest.skip(f"{MEGA_ADK_BOOTLOADER} missing (Debian package arduino-core-avr)")
    harness_path()


def _ihex(chunks: dict[int, bytes]) -> str:
    """Intel hex with extended linear address records, 16 data bytes a line."""
    lines = []

    def rec(kind: int, addr: int, data: bytes) -> None:
        body = bytes([len(data), addr >> 8 & 0xFF, addr & 0xFF, kind]) + data
        lines.append(":" + (body + bytes([-sum(body) & 0xFF])).hex().upper())

    for base, data in sorted(chunks.items()):
        for off in range(0, len(data), 16):
            a = base + off
            rec(4, 0, (a >> 16).to_bytes(2, "big"))
            rec(0, a & 0xFFFF, data[off:off + 16])
    rec(1, 0, b"")
    return "\n".join(lines) + "\n"


def _avrdude(port: str, *ops: str) -> subprocess.CompletedProcess:
    return subprocess.run(["avrdude", "-p", "m2560", "-c", "wiring", "-b", "115200", "-P", port,
                           "-D", *ops], capture_output=True, text=True, timeout=120)


def test_bootloader_self_programs_pages_across_the_64k_and_128k_boundaries(tmp_path):
    """SPM through the boot loader on simavr: pages at 0x0, 0x10000 and 0x2FF00 (RAMPZ 0, 1
    and 2) are written, everything else stays erased and the boot section is untouched."""
    _need_tools()
    rng = random.Random(16)
    chunks = {a: bytes(rng.randrange(256) for _ in range(256)) for a in (0x0, 0x10000, 0x2FF00)}
    hexfile = tmp_path / "pattern.hex"
    hexfile.write_text(_ihex(chunks))
    with emulated_mega_adk() as board:
        boot = board.read_flash(BOOT_SECTION, 0x2000)
        assert int(board.ready["boot_pc"]) == BOOT_SECTION
        assert board.ready["fuses"] == "0xFF,0xD8,0xFD"
        board.start_seconds(120)
        proc = _avrdude(board.pty_path, "-U", f"flash:w:{hexfile}:i")
        res = board.stop()
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "bytes of flash verified" in proc.stderr
        assert board.opens == 1 and res.interrupted
        for base, data in chunks.items():
            assert board.read_flash(base, len(data)) == data, hex(base)
        assert board.read_flash(0x100, 0x100) == b"\xff" * 0x100
        assert board.read_flash(0x10100, 0x100) == b"\xff" * 0x100
        assert board.read_flash(BOOT_SECTION, 0x2000) == boot


def test_an_open_of_the_port_resets_the_board_into_the_bootloader():
    """Each open of the pty is one reset: the boot loader then answers avrdude's sign-on."""
    _need_tools()
    with emulated_mega_adk() as board:
        board.start_seconds(60)
        first = _avrdude(board.pty_path)   # no -U: connect, read the signature, leave
        second = _avrdude(board.pty_path)
        board.stop()
        for proc in (first, second):
            assert proc.returncode == 0, proc.stderr[-2000:]
            assert "device signature = 0x1e9801" in proc.stderr
        assert board.opens == 2


def _hil_json(args: list[str], out: Path, rt_priority: int | None = None) -> dict:
    def _prio():
        if rt_priority is not None:
            set_realtime_priority(0, rt_priority)

    proc = subprocess.run(ARSSMC + ["hil", "--spec", str(MEGA), "--trajectory", "I",
                                    "--duration", "10", "--json", str(out), *args],
                          capture_output=True, text=True, timeout=600, preexec_fn=_prio,
                          cwd=out.parent)  # the run's log goes where the JSON goes
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(out.read_text())


def _assert_link_intact(run: dict) -> None:
    """What no host load may change: the run completes and no frame is damaged or refused."""
    link = run["link"]
    assert run["status"]["state"] == "ok", run["status"]
    assert link["poses_sent"] == 2001
    assert (link["board"]["crc_errors"], link["board"]["framing_errors"],
            link["board"]["rejected"]) == (0, 0, 0)
    assert (link["host_rx"]["crc_errors"], link["host_rx"]["framing_errors"]) == (0, 0)


def _clean(run: dict) -> bool:
    """Real time kept: no fail-safe period, overrun or slip, a telemetry frame per period
    (bar the last one or few)."""
    link = run["link"]
    return (link["failsafe_periods"] == 0 and link["board"]["overruns"] == 0
            and link["board"]["slips"] == 0 and link["telemetry_frames"] >= 1990)


def test_generate_flash_through_the_bootloader_then_serial_hil_tracks_trajectory_I(tmp_path):
    """generate -> build -> ``arssmc flash`` through the boot loader on the emulated board
    -> flash read-back equals the ELF -> ``arssmc hil --board serial`` on the same pty tracks
    trajectory I for 10 s with a clean link, IAE within 1.5x of the lockstep run per axis."""
    _need_tools()
    project = tmp_path / "proj"
    for cmd in (["generate", "--spec", str(MEGA), "--out", str(project)], ["build", str(project)]):
        proc = subprocess.run(ARSSMC + cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
    elf = project / ".pio" / "build" / "megaADK" / "firmware.elf"
    image = elf_flash_image(elf)
    lockstep = _hil_json(["--board", "emulated"], tmp_path / "lockstep.json")
    _assert_link_intact(lockstep)
    assert _clean(lockstep)

    with emulated_mega_adk() as board:
        board.start_seconds(3600)
        proc = subprocess.run(ARSSMC + ["flash", str(project), "--port", board.pty_path],
                              capture_output=True, text=True, timeout=300)
        board.stop()
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        assert board.read_flash(0, len(image)) == image
        assert board.read_flash(len(image), 256) == b"\xff" * 256

        board.start_seconds(3600)
        run = _hil_json(["--board", "serial", "--port", board.pty_path], tmp_path / "serial.json",
                        rt_priority=HOST_RT_PRIORITY)
        res = board.stop()
        _assert_link_intact(run)
        ratio = max(s / l for s, l in zip(run["metrics"]["iae"], lockstep["metrics"]["iae"]))
        summary = {"worst_axis_iae_ratio": round(ratio, 3), "clean": _clean(run),
                   "failsafe_periods": run["link"]["failsafe_periods"],
                   "board_lag_max_ms": round(res.lag_max_us / 1000, 1)}
        print(f"serial: IAE {run['metrics']['iae']} vs lockstep {lockstep['metrics']['iae']}: {summary}")
        assert summary["clean"] and ratio <= IAE_RATIO_MAX, summary
        assert board.opens == 2  # avrdude's open, then the hil run


def _tcp_bridge(pty_path: str):
    """A ser2net-like bridge: one TCP client at a time to the board's pty (opened on accept,
    which resets the board as a real one resets on open). Returns (port, closer)."""
    import select
    import socket
    import threading

    import serial

    srv = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve():
        conn, _ = srv.accept()
        port = serial.Serial(pty_path, 115200, timeout=0)
        with conn, port:
            while not stop.is_set():
                r, _, _ = select.select([conn, port.fileno()], [], [], 0.1)
                if conn in r:
                    data = conn.recv(4096)
                    if not data:
                        return
                    port.write(data)
                if port.fileno() in r:
                    data = port.read(4096)
                    if data:
                        conn.sendall(data)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()

    def close():
        stop.set()
        srv.close()
        thread.join(5)

    return srv.getsockname()[1], close


def test_serial_hil_over_a_socket_url_runs_clean(tmp_path):
    """``--port socket://...`` (pyserial URL) through a TCP bridge to the emulated board:
    HELLO after the reset of the bridge's open, 3 s of trajectory I, a clean link."""
    _need_tools()
    project = tmp_path / "proj"
    for cmd in (["generate", "--spec", str(MEGA), "--out", str(project)], ["build", str(project)]):
        proc = subprocess.run(ARSSMC + cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
    with emulated_mega_adk(project / ".pio" / "build" / "megaADK" / "firmware.elf") as board:
        board.start_seconds(3600)
        tcp_port, close = _tcp_bridge(board.pty_path)
        try:
            proc = subprocess.run(ARSSMC + ["hil", "--spec", str(MEGA), "--trajectory", "I",
                                            "--duration", "3", "--json", str(tmp_path / "s.json"),
                                            "--board", "serial", "--port",
                                            f"socket://127.0.0.1:{tcp_port}"],
                                  capture_output=True, text=True, timeout=300, cwd=tmp_path,
                                  preexec_fn=lambda: set_realtime_priority(0, HOST_RT_PRIORITY))
        finally:
            close()
        board.stop()
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        run = json.loads((tmp_path / "s.json").read_text())
        assert run["status"]["state"] == "ok" and run["link"]["poses_sent"] == 601
        assert run["link"]["board"]["crc_errors"] == run["link"]["board"]["framing_errors"] == 0
        assert run["link"]["host_rx"]["crc_errors"] == run["link"]["host_rx"]["framing_errors"] == 0
        assert run["link"]["failsafe_periods"] == 0
        assert max(run["metrics"]["max_abs_error"]) < 0.05  # m / rad: tracking, not stopped
        assert board.opens == 1
