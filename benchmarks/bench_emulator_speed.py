"""Emulation speed of the simavr board: emulated MHz and emulated seconds per wall second.

Runs the hil_tests fixture firmware (or ``--elf``) three ways:

1. lockstep slices of 5 ms (a 200 Hz control loop), no serial traffic;
2. the same slices with a 24-byte message each way per slice (the fixture echoes);
3. one long run;

each with stock simavr stepping and again with ``batch_cycles=1000`` (opt-in).

Prints figures only; nothing is asserted (machines differ, shared ones are noisy).

    .venv/bin/python benchmarks/bench_emulator_speed.py [--seconds 2] [--elf fw.elf]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "host"))

from arssmc.boards.emulated import EmulatedBoard  # noqa: E402
from arssmc.boards.emulated_mcu import F_CPU  # noqa: E402

FIXTURE_SRC = REPO / "hil_tests" / "fixtures" / "board_fixture.c"
SLICE_S = 0.005


def build_fixture(out_dir: Path) -> Path:
    avr_gcc = shutil.which("avr-gcc")
    if avr_gcc is None:
        sys.exit("avr-gcc is not installed (apt-get install gcc-avr avr-libc)")
    elf = out_dir / "board_fixture.elf"
    subprocess.run([avr_gcc, "-mmcu=atmega2560", "-DF_CPU=16000000UL", "-Os", "-std=gnu11",
                    "-o", str(elf), str(FIXTURE_SRC)], check=True)
    return elf


def report(name: str, cycles: int, wall_s: float, busy_s: float | None = None) -> None:
    mhz = cycles / wall_s / 1e6
    line = (f"{name:<50} {cycles / F_CPU:7.3f} emulated s in {wall_s:7.3f} wall s: "
            f"{mhz:7.2f} emulated MHz, {cycles / F_CPU / wall_s:6.2f} emulated s per wall s")
    if busy_s:
        line += f" (harness busy: {cycles / busy_s / 1e6:.1f} MHz)"
    print(line)


def bench_slices(elf: Path, seconds: float, traffic: bool, batch: int) -> None:
    n = round(seconds / SLICE_S)
    msg = bytes(range(65, 65 + 24))
    with EmulatedBoard(elf, pwm_pins=(2, 3, 5, 6), dir_pins=(22, 23, 24, 25),
                       batch_cycles=batch) as board:
        port = board.open_serial()
        board.run_seconds(0.01)  # boot, hello
        port.read(4096)
        s0 = board.stats()
        c0 = int(s0["cycle"])
        t0 = time.perf_counter()
        got = 0
        for _ in range(n):
            if traffic:
                port.write(msg)
            board.run_seconds(SLICE_S)
            got += len(port.read(65536))
        wall = time.perf_counter() - t0
        s1 = board.stats()
        cycles = int(s1["cycle"]) - c0
        busy = float(s1["busy_s"]) - float(s0["busy_s"])
    name = f"5 ms slices x{n}" + (f" + 24 B each way ({got} B back)" if traffic else "")
    report(f"[batch {batch}] " + name, cycles, wall, busy)


def _drain(port) -> None:
    try:
        while port.is_open:
            port.read(65536)
            time.sleep(0.001)
    except Exception:  # closed under our feet at the end
        pass


def bench_long(elf: Path, seconds: float, batch: int) -> None:
    with EmulatedBoard(elf, pwm_pins=(2, 3, 5, 6), dir_pins=(22, 23, 24, 25),
                       batch_cycles=batch) as board:
        port = board.open_serial()  # keep reading, or the harness waits on a full pty
        reader = threading.Thread(target=_drain, args=(port,), daemon=True)
        reader.start()
        t0 = time.perf_counter()
        res = board.run_seconds(seconds)
        wall = time.perf_counter() - t0
        busy = float(board.stats()["busy_s"])
    report(f"[batch {batch}] one run of {seconds:g} s", res.cycle, wall, busy)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="emulated seconds per case")
    ap.add_argument("--elf", type=Path, help="firmware to run instead of the fixture")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="arssmc-bench-") as tmp:
        elf = args.elf if args.elf else build_fixture(Path(tmp))
        print(f"firmware: {elf.name}, F_CPU {F_CPU / 1e6:g} MHz")
        for batch in (1, 1000):
            bench_slices(elf, args.seconds, traffic=False, batch=batch)
            bench_slices(elf, args.seconds, traffic=True, batch=batch)
            bench_long(elf, args.seconds, batch=batch)


if __name__ == "__main__":
    main()
