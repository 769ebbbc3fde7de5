"""Closed-loop HIL speed: emulated seconds per wall second for lockstep trajectory I.

Generates and builds profiles/mega-adk.toml (ARSSMC, trajectory I), then runs the whole
63 s trajectory on the emulated ATmega2560 in lockstep with the Python plant and prints
the figures. Target: >= 2x real time on this 2-core machine.

    .venv/bin/python benchmarks/bench_hil_speed.py [--duration S] [--slices N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from arssmc.boards import open_board
from arssmc.hil_cli import prepare_firmware
from arssmc.rig import run_hil
from arssmc.core.spec import load_spec

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="board seconds (default: 63)")
    ap.add_argument("--slices", type=int, default=4, help="register read-backs per period")
    ap.add_argument("--batch", type=int, default=1, help="simavr run_cycle_limit (1 = stock)")
    args = ap.parse_args()
    spec = load_spec(REPO / "profiles" / "mega-adk.toml")
    with tempfile.TemporaryDirectory() as tmp:
        project = prepare_firmware(spec, "arssmc", "I", "emulated", Path(tmp) / "fw")
        board = open_board("emulated", spec, project, mode="lockstep")
        board.emu.batch_cycles = args.batch
        t0 = time.perf_counter()
        res = run_hil(spec, "I", board, duration_s=args.duration, slices=args.slices)
        wall = time.perf_counter() - t0
    board_s = float(res.run.t[-1])
    print(f"trajectory I, {board_s:.1f} s of board time in {wall:.1f} s wall "
          f"({args.slices} slices per 5 ms period, status {res.run.status.state})")
    print(f"emulated seconds per wall second: {board_s / wall:.2f}  (target >= 2.00)")
    print(f"wall ms per control period: {1000 * wall / len(res.run.t):.3f}")


if __name__ == "__main__":
    main()
