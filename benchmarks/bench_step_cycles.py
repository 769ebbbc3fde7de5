"""Cycles of the control step on the emulated ATmega2560 (prints figures, asserts nothing).

Default: the whole firmware (``arssmc timing``'s measurement, arssmc.timing.emulator.measure_emulated):
for each controller and trajectory the generated firmware runs the trajectory on the emulated
board in lockstep, closed with the plant, and every control step (GPIOR0 region 1: decode,
estimator, reference, law, Heun, PWM, telemetry) and each phase is timed exactly. Printed:
worst and mean cycles of the whole step and of each phase over the steps that ran the law,
and the core (estimator + reference + law + Heun + PWM write: what the core target covers),
both with the interrupts that landed inside (gross) and net of them (the core's own code:
each region's duration minus the ISR runs inside it and simavr's response + RETI charge for
each, exact); the net core is judged against ``--target-cycles`` (default 16,000 = 1.0 ms at 16 MHz).
The interrupt load is not lost: ``arssmc timing``'s CPU budget counts it.

    .venv/bin/python benchmarks/bench_step_cycles.py [--spec profiles/mega-adk.toml]
        [--duration S] [--controllers arssmc,arsmc,pid] [--trajectories I,II] [--jobs 2]

``--duration`` limits each run (default: the whole trajectory, about 45 s of wall time for I
and 80 s for II per controller at 200 Hz). ``--core-replay`` instead replays a model run's
measurements into the control core alone (arssmc.sil.run_core_on_avr, no firmware glue):
``--seconds`` of each trajectory (0 = whole).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
F_CPU = 16_000_000


def _measure(task):
    spec_path, rate, kind, traj, duration, work = task
    from arssmc.core.spec import load_spec
    from arssmc.timing.emulator import measure_emulated

    spec = load_spec(spec_path)
    if rate:
        spec = spec.with_rate(rate)
    return kind, traj, measure_emulated(spec, kind, traj, duration, Path(work))


def whole_firmware(args) -> int:
    from arssmc.core.spec import load_spec
    from arssmc.timing.emulator import CORE_PHASES, PHASES, build_firmware, project_dir

    spec = load_spec(args.spec)
    if args.rate:
        spec = spec.with_rate(args.rate)
    period = F_CPU / spec.controller.rate_hz
    kinds = args.controllers.split(",")
    trajs = args.trajectories.split(",")
    print(f"spec {spec.name!r}, {spec.controller.rate_hz:g} Hz (period {period:,.0f} cycles), "
          f"{spec.board.baud} baud; whole firmware on simavr (ATmega2560), lockstep, "
          f"{'whole trajectories' if not args.duration else f'{args.duration:g} s of each trajectory'}")
    with tempfile.TemporaryDirectory(prefix="arssmc-bench-") as work:
        tasks = []
        for kind in kinds:
            s = spec.with_controller(kind)
            for traj in trajs:  # build one at a time (PlatformIO), run in parallel
                build_firmware(s, kind, traj, project_dir(s, kind, traj, Path(work)))
                tasks.append((str(Path(args.spec).resolve()), args.rate, kind, traj, args.duration, work))
        t0 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            results = list(pool.map(_measure, tasks))
        wall = time.perf_counter() - t0
    names = [n for n, _ in PHASES]
    print("gross: interrupts inside included; net: the region's own code (ISR runs and their "
          "response + RETI taken out)")
    print(f"{'controller':10} {'traj':4} {'steps':>6} | {'step max':>9} {'step mean':>9} {'CPU':>6} | "
          f"{'core max':>9} {'core mean':>9} | {'core net':>9} {'net mean':>9} | "
          + " ".join(f"{n[:9] + ' net':>13}" for n in names))
    worst: dict[str, tuple[int, int, int]] = {}
    for kind, traj, r in results:
        run = r.running
        step = r.step_cycles[run]
        core = sum(r.phases[p] for p in CORE_PHASES)[run]
        core_net = sum(r.phases_net[p] for p in CORE_PHASES)[run]
        cells = " ".join(f"{int(r.phases_net[n][run].max()) if run.any() else 0:>13,}" for n in names)
        print(f"{kind:10} {traj:4} {int(run.sum()):>6} | {int(step.max()):>9,} {step.mean():>9,.0f} "
              f"{100 * step.max() / period:>5.1f}% | {int(core.max()):>9,} {core.mean():>9,.0f} | "
              f"{int(core_net.max()):>9,} {core_net.mean():>9,.0f} | {cells}"
              + ("" if r.status["state"] == "ok" else f"  [{r.status['state']}]"))
        w = worst.get(kind, (0, 0, 0))
        worst[kind] = (max(w[0], int(core_net.max())), max(w[1], int(core.max())), max(w[2], int(step.max())))
    print(f"({len(results)} runs in {wall:.0f} s wall, {args.jobs} processes)")
    for kind, (core_net, core, step) in worst.items():
        verdict = "meets" if core_net <= args.target_cycles else "misses"
        print(f"{kind.upper()} worst case: core net of interrupts {core_net:,} cycles = "
              f"{core_net / F_CPU * 1e3:.3f} ms, {verdict} the {args.target_cycles:,}-cycle target ("
              f"interrupts excluded here, counted in arssmc timing's CPU budget); core with the interrupts "
              f"inside {core:,}; whole step {step:,} cycles = {step / F_CPU * 1e3:.2f} ms")
    return 0


def core_replay(args) -> int:
    from arssmc.core.scenario import Disturbances
    from arssmc.sil import AVR_PHASES, avr_tools_missing, run_core_on_avr
    from arssmc.core.sim import simulate
    from arssmc.core.spec import load_spec
    from arssmc_codegen.generate import generate

    why = avr_tools_missing()
    if why:
        print(f"cannot run: {why}")
        return 1
    spec = load_spec(args.spec)
    if args.rate:
        spec = spec.with_rate(args.rate)
    period = F_CPU / spec.controller.rate_hz
    print(f"spec {spec.name!r}, {spec.controller.rate_hz:g} Hz (period {period:.0f} cycles); control core "
          f"alone on simavr (avr-g++ -Os -flto), replaying a model run")
    names = [n for n, _ in AVR_PHASES]
    print(f"{'controller':10} {'traj':4} {'steps':>7} | " + " ".join(f"{n + ' max':>13}" for n in names)
          + f" | {'step mean':>9}")
    worst = {}
    with tempfile.TemporaryDirectory(prefix="arssmc-bench-") as tmp:
        for kind in args.controllers.split(","):
            for traj in args.trajectories.split(","):
                run = simulate(spec, traj, kind, dtype=np.float32, duration_s=args.seconds or None)
                dist = Disturbances(spec.experiment.disturbance, traj)
                meas = [(tuple(run.pose[k]), tuple(run.vel[k]), dist.f_ex(float(run.t[k])))
                        for k in range(len(run.t))]
                proj = Path(tmp) / f"{kind}-{traj}"
                generate(spec, proj, kind, traj)
                res = run_core_on_avr(proj, meas, proj / "avr")
                step = res.phase_cycles("step")
                worst[kind] = max(worst.get(kind, 0), int(step.max()))
                print(f"{kind:10} {traj:4} {len(meas):>7} | "
                      + " ".join(f"{int(res.phase_cycles(n).max()):>13,}" for n in names)
                      + f" | {step.mean():>9,.0f}")
    for kind, w in worst.items():
        print(f"{kind.upper()} worst-case core step: {w:,} cycles ({'meets' if w <= args.target_cycles else 'misses'} "
              f"the {args.target_cycles:,}-cycle target)")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "profiles" / "mega-adk.toml"))
    ap.add_argument("--duration", type=float, default=None, help="seconds of each trajectory (default: whole)")
    ap.add_argument("--controllers", default="arssmc,arsmc,pid")
    ap.add_argument("--trajectories", default="I,II")
    ap.add_argument("--rate", type=float, default=None, help="control rate override, Hz")
    ap.add_argument("--jobs", type=int, default=2, help="parallel emulator runs (default 2)")
    ap.add_argument("--target-cycles", type=int, default=16_000,
                    help="worst-case core cycles net of interrupts to meet (default 16000 = 1 ms)")
    ap.add_argument("--core-replay", action="store_true", help="time the control core alone (sil replay)")
    ap.add_argument("--seconds", type=float, default=5.0, help="--core-replay: replayed window (0: whole)")
    args = ap.parse_args(argv)
    return core_replay(args) if args.core_replay else whole_firmware(args)


if __name__ == "__main__":
    sys.exit(main())
