#!/usr/bin/env python3
"""IAE of trajectory I with and without the rig's pose-timing injection, per phase of the host's
periods against the board's, on the native and the emulated board in lockstep.

For each phase ``i h / PHASES`` (board time run between the board's HELLO and START): one run
without jitter and one with :data:`arssmc.rig.JITTER_STANDARD` (offsets up to +-1.5 ms, 1 %
dropped, 1 % in pairs, seeded), both at that phase; prints both IAE triples, the worst
per-axis ratio and the stale periods.

    python benchmarks/bench_jitter.py [--spec PROFILE] [--boards native emulated] [--phases 8] [--duration 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    from arssmc.boards import open_board
    from arssmc.core.metrics import compute_metrics
    from arssmc.core.spec import load_spec
    from arssmc.hil_cli import prepare_firmware
    from arssmc.rig import JITTER_STANDARD, Jitter, run_hil
    from arssmc_codegen import pio

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(REPO / "profiles" / "mega-adk.toml"))
    ap.add_argument("--boards", nargs="+", default=["native", "emulated"], choices=("native", "emulated"))
    ap.add_argument("--phases", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args(argv)
    spec = load_spec(args.spec)
    h = spec.controller.period_s
    with tempfile.TemporaryDirectory(prefix="arssmc-jitter-") as tmp:
        project = prepare_firmware(spec, spec.controller.kind, "I", "emulated", Path(tmp) / "I")
        pio.build(project, "host")
        worst = 0.0
        for kind in args.boards:
            for i in range(args.phases):
                ph = i * h / args.phases
                iae, stale = [], 0
                for jit in (Jitter(phase_s=ph), dataclasses.replace(JITTER_STANDARD, phase_s=ph)):
                    res = run_hil(spec, "I", open_board(kind, spec, project, mode="lockstep"), jitter=jit,
                                  duration_s=args.duration)
                    iae.append(compute_metrics(res.run, spec.supply.voltage_v).iae)
                    stale = res.link["stale_periods"]
                ratio = max(a / b for a, b in zip(iae[1], iae[0]))
                worst = max(worst, ratio)
                print(f"{kind} phase {ph * 1e3:.3f} ms: IAE {tuple(round(v, 5) for v in iae[0])} without, "
                      f"{tuple(round(v, 5) for v in iae[1])} with jitter ({stale} stale periods): "
                      f"worst axis x{ratio:.3f}", flush=True)
        print(f"worst ratio over all phases and boards: x{worst:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
