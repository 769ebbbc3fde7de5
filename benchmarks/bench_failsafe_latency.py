#!/usr/bin/env python3
"""Fail-safe latency after link loss, from the emulated board's PWM registers, in board time.

For each profile: the generated firmware on the emulated board in lockstep, START, then one
POSE_ONLY a period at the origin while the reference moves on (every duty saturates at 255);
then the poses stop. The PWM compare registers are read every ``--resolution-us`` of board
time; the latency is from the moment the last pose's last byte was in (written onto an idle
line: its wire time at the emulator's 11 bits a byte) to the first readback with every duty 0.
The cut is repeated at ``--phases`` offsets within a period (the pose's arrival against the
board's own period starts), giving the range.

    python benchmarks/bench_failsafe_latency.py [--spec PROFILE ...] [--phases 8] [--resolution-us 10]

The fail-safe trips at the first period start at least failsafe_periods periods after the
period start that used the last pose, which comes up to a period after its arrival: expect
(N - 1) h .. (N + 1) h (N = controller.failsafe_periods), plus the few hundred cycles until the
motors are off, and one period more at a phase where a pose waits behind another (two in one
period: the older is taken first).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIMAVR_BITS = 11
POSE = {"x_m": 0.0, "y_m": 0.0, "phi_rad": 0.0, "f_ex_n": 0.0}


def latencies_s(spec, project: Path, phases: int, resolution_s: float) -> list[float]:
    from arssmc.boards.probe import LinkProbe

    h = spec.controller.period_s
    out = []
    for i in range(phases):
        with LinkProbe(spec, project) as p:
            p.run(i * h / phases)  # shift the host's periods against the board's
            p.send("COMMAND", {"op": 1, "tick": 0})
            for _ in range(int(0.2 / h)):
                p.send("POSE_ONLY", POSE)
                p.period()
            if not any(d > 0 for d in p.slices[-1].duties):
                raise RuntimeError(f"{spec.name}: the board is not driving before the cut")
            last = p.send("POSE_ONLY", POSE)
            arrived = p.t_s + len(last) * SIMAVR_BITS / spec.board.baud
            p.run((spec.controller.failsafe_periods + 3) * h, resolution_s)
            zero = next(s.t_s for s in p.slices if s.t_s >= arrived and all(d == 0 for d in s.duties))
            out.append(zero - arrived)
    return out


def main(argv: list[str] | None = None) -> int:
    from arssmc.hil_cli import prepare_firmware
    from arssmc.core.spec import load_spec

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", nargs="+", default=[str(REPO / "profiles" / "mega-adk.toml"),
                                                   str(REPO / "profiles" / "mega-adk-400hz.toml")])
    ap.add_argument("--phases", type=int, default=8)
    ap.add_argument("--resolution-us", type=float, default=10.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="arssmc-latency-") as tmp:
        for path in args.spec:
            spec = load_spec(path)
            project = prepare_firmware(spec, spec.controller.kind, "I", "emulated", Path(tmp) / spec.name)
            lat = latencies_s(spec, project, args.phases, args.resolution_us * 1e-6)
            c = spec.controller
            print(f"{Path(path).name}: {c.rate_hz:g} Hz, failsafe_periods {c.failsafe_periods} "
                  f"({c.failsafe_periods * c.period_s * 1e3:g} ms): fail-safe latency after the last pose "
                  f"{min(lat) * 1e3:.2f} .. {max(lat) * 1e3:.2f} ms (mean {sum(lat) / len(lat) * 1e3:.2f} ms, "
                  f"{len(lat)} phases, {args.resolution_us:g} us readback)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
