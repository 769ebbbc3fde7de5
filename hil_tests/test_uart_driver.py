"""The firmware's own USART0 driver (firmware/src/rt_hal_arduino.cpp, rt_hal_uart_isr.S) on the
emulated ATmega2560, with the test program firmware/tests/uart_selftest.cpp.

What the driver promises (rt_hal.h): bytes that do not fit the RX ring are never lost
silently -- the reader gets RT_HAL_SERIAL_LOST exactly once, at the place of the loss; and the
writer never drops a byte, blocking while the TX ring is full.
"""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import pytest

from arssmc.boards.emulated import EmulatedBoard
from arssmc.boards.emulated_elf import elf_symbols
from arssmc.boards.simavr_harness import EmulatorError, harness_path

pytestmark = pytest.mark.emulator

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
ARDUINO_AVR = Path("/usr/share/arduino/hardware/arduino/avr")
SLICE = 80_000  # cycles (5 ms)
RX_RING = 256  # RT_HAL_SERIAL_RX_RING: 255 bytes usable


@pytest.fixture(scope="module", params=["read", "runs"])
def uart_elf(request, tmp_path_factory) -> Path:
    """The test program reading with rt_hal_serial_read(), or ("runs") with the zero-copy
    rt_hal_serial_rx_run()/_consume() the generated main uses."""
    cxx = shutil.which("avr-g++")
    if cxx is None:
        pytest.skip("avr-g++ is not installed (apt-get install gcc-avr avr-libc)")
    if not (ARDUINO_AVR / "cores" / "arduino" / "Arduino.h").is_file():
        pytest.skip("the Arduino AVR core headers are not installed (arduino-core-avr)")
    try:
        harness_path()
    except EmulatorError as e:
        pytest.skip(f"simavr harness unavailable: {e}")
    out = tmp_path_factory.mktemp("uart") / f"uart_selftest_{request.param}.elf"
    mode = ["-DUART_SELFTEST_RUNS"] if request.param == "runs" else []
    cmd = [cxx, "-mmcu=atmega2560", "-DF_CPU=16000000L", "-DARDUINO=10807", "-DARDUINO_ARCH_AVR",
           f"-I{ARDUINO_AVR / 'cores' / 'arduino'}", f"-I{ARDUINO_AVR / 'variants' / 'mega'}",
           f"-I{FIRMWARE / 'include'}", "-Os", "-std=gnu++11", "-Wall", "-Wextra", "-Werror",
           "-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections", *mode, "-o", str(out),
           str(FIRMWARE / "src" / "rt_hal_arduino.cpp"), str(FIRMWARE / "src" / "rt_hal_uart_isr.S"),
           str(FIRMWARE / "tests" / "uart_selftest.cpp")]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    syms = elf_symbols(out)  # the ISRs need each ring at a multiple of 256 (rt_hal_uart_isr.S)
    assert syms["rt_hal_rx_buf"] % 256 == 0 and syms["rt_hal_tx_buf"] % 256 == 0
    return out


def _run_until(board: EmulatedBoard, port, got: bytearray, done, max_slices: int = 400) -> bytes:
    for _ in range(max_slices):
        board.run_cycles(SLICE)
        got += port.read(65536)
        if done(got):
            break
    return bytes(got)


def test_rx_overflow_is_reported_once_at_its_place_and_tx_never_drops(uart_elf):
    burst = bytes(range(256)) + bytes(range(144))  # sent while the program does not read for 100 ms
    with EmulatedBoard(uart_elf) as board:
        port = board.open_serial()
        got = bytearray()
        assert _run_until(board, port, got, lambda g: len(g) >= 2)[:2] == b"R\n"
        port.write(burst)
        out = _run_until(board, port, got, lambda g: g.count(b"\n") >= 2)
        report = out[2:out.index(b"\n", 2) + 1]
        # the ring kept the first 255 bytes; the other 145 arrived with the ring full: one
        # LOST after the kept bytes, nothing else. The report (2 x 256 + 1 characters) is
        # over twice the TX ring: it came through whole because the writer waits.
        kept = burst[:RX_RING - 1]
        ready = "Y" if uart_elf.stem.endswith("_runs") else ""  # rx_ready(): the ring is full
        assert report == (ready + kept.hex() + "LL\n").encode()
        assert board.interrupts()[25].count == len(burst)  # every byte reached the RX ISR

        if ready:
            # rt_hal_serial_rx_ready(): bytes without a 0x00 can wait; a 0x00 makes a frame
            del got[:len(report) + 2]
            assert _run_until(board, port, got, lambda g: len(g) >= 2) == b"Q\n"
            port.write(b"\x00")  # a delimiter: ready; taken: not
            assert _run_until(board, port, got, lambda g: len(g) >= 4)[2:] == b"YN"
            port.write(b"\x05\x01\x02\x03")  # a frame's first bytes: they can wait
            assert _run_until(board, port, got, lambda g: len(g) >= 5)[4:] == b"N"
            port.write(b"\x00")  # its delimiter
            assert _run_until(board, port, got, lambda g: g.endswith(b"\n"))[5:] == b"YN\n"
            # zero-copy send: the empty ring's run starts at its beginning; 200 bytes there; then
            # no 60-byte run before the ring's end, a 55-byte one at 200
            got.clear()
            sent = _run_until(board, port, got, lambda g: len(g) > 200 and g.endswith(b"\n"))
            assert sent == bytes(range(200)) + b"T00--c8\n"

        # echo: a random burst at line rate comes back whole and in order, no LOST ("!"); in
        # "runs" mode through reserved runs of the transmit ring, rt_hal_serial_write when the
        # free space is split by the ring's end
        echo = random.Random(5).randbytes(3000)
        port.write(echo)
        got.clear()
        back = _run_until(board, port, got, lambda g: len(g) >= len(echo))
        assert back == echo

        # a byte with a frame error (the harness sets FE0 with it) is dropped and the loss is
        # reported at its place: once, echoed as "!", the bytes around it untouched
        fed = int(board.stats()["rx_fed"])
        assert fed == board.interrupts()[25].count  # every byte sent so far has been taken
        board.frame_error_at(fed + 2)
        port.write(b"abcdef")
        got.clear()
        assert _run_until(board, port, got, lambda g: len(g) >= 6) == b"ab!def"
