"""Cycles of the generated control step on the emulated ATmega2560 (prints figures, asserts nothing).

For each controller and trajectory: the spec's closed loop is run on the Python model (float32),
its measurement sequence is replayed into the generated control core compiled with avr-g++
(-Os -flto, as the PlatformIO build) on simavr, and the exact cycles of every control step and
of its phases are counted (arssmc.sil.run_core_on_avr). The step here is the control core
alone: estimator + reference + Heun + law + output (saturation, duty, direction); the
firmware's frame decode, pin writes and telemetry come on top (issue 5 measures the whole
firmware on the rig).

    .venv/bin/python benchmarks/bench_step_cycles.py [--spec profiles/paper.toml] [--seconds 5]
        [--controllers arssmc,arsmc,pid] [--trajectories I,II] [--rate HZ]

Cycles depend on the data (soft float), so a window of the run is replayed from its start
(``--seconds``; 0 = the whole trajectory, about a minute of emulation per 100k steps).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET_CYCLES = 16_000  # issue 5: ARSSMC worst case, 1.0 ms at 16 MHz
F_CPU = 16_000_000


def main(argv=None) -> int:
    from arssmc.scenario import Disturbances
    from arssmc.sil import AVR_PHASES, avr_tools_missing, run_core_on_avr
    from arssmc.sim import simulate
    from arssmc.spec import load_spec
    from arssmc_codegen.generate import generate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "profiles" / "paper.toml"))
    ap.add_argument("--seconds", type=float, default=5.0, help="replayed window (0: whole run)")
    ap.add_argument("--controllers", default="arssmc,arsmc,pid")
    ap.add_argument("--trajectories", default="I,II")
    ap.add_argument("--rate", type=float, default=None, help="control rate override, Hz")
    args = ap.parse_args(argv)
    why = avr_tools_missing()
    if why:
        print(f"cannot run: {why}")
        return 1
    spec = load_spec(args.spec)
    if args.rate:
        spec = spec.with_rate(args.rate)
    rate = spec.controller.rate_hz
    period = F_CPU / rate
    print(f"spec {spec.name!r}, {rate:g} Hz (period {period:.0f} cycles), feedback "
          f"{spec.controller.feedback}; control core on simavr (ATmega2560, avr-g++ -Os -flto)")
    names = [n for n, _ in AVR_PHASES]
    print(f"{'controller':10} {'traj':4} {'steps':>7} | " + " ".join(f"{n + ' max':>13}" for n in names)
          + f" | {'step mean':>9} {'CPU max':>7}")
    worst = {}
    with tempfile.TemporaryDirectory(prefix="arssmc-bench-") as tmp:
        for kind in args.controllers.split(","):
            for traj in args.trajectories.split(","):
                dur = args.seconds if args.seconds > 0 else None
                run = simulate(spec, traj, kind, dtype=np.float32, duration_s=dur)
                dist = Disturbances(spec.experiment.disturbance, traj)
                meas = [(tuple(run.pose[k]), tuple(run.vel[k]), dist.f_ex(float(run.t[k])))
                        for k in range(len(run.t))]
                proj = Path(tmp) / f"{kind}-{traj}"
                generate(spec, proj, kind, traj)
                t0 = time.perf_counter()
                res = run_core_on_avr(proj, meas, proj / "avr")
                wall = time.perf_counter() - t0
                cells = []
                for name in names:
                    c = res.phase_cycles(name)
                    cells.append(f"{int(c.max()):>13,}")
                step = res.phase_cycles("step")
                worst[(kind, traj)] = int(step.max())
                print(f"{kind:10} {traj:4} {len(meas):>7} | " + " ".join(cells)
                      + f" | {step.mean():>9,.0f} {100 * step.max() / period:>6.1f}%"
                      + f"   ({wall:.1f} s wall)")
    if any(k == "arssmc" for k, _ in worst):
        w = max(v for (k, _), v in worst.items() if k == "arssmc")
        verdict = "meets" if w <= TARGET_CYCLES else "misses"
        print(f"ARSSMC worst-case step: {w:,} cycles = {w / F_CPU * 1e3:.2f} ms; {verdict} the "
              f"{TARGET_CYCLES:,}-cycle target (issue 5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
