"""Worst-case cycles of the reference phase on the emulated ATmega2560 (prints figures, asserts nothing).

The reference phase alone (``ctl_reference``: the table walk and the evaluation of the nine
outputs; no interrupts run in it here, so the figures are net of them), built as the firmware
(avr-g++ -Os -flto) and run on simavr over every tick of each trajectory at the spec's rate
(arssmc.sil.run_reference_on_avr), for:

- I (the figure eight, a periodic table), II (linear pieces);
- a 255-piece cubic path (C1 Hermite cubics through random waypoints, 0.4 s each);
- a 10-minute planner trajectory with 100 Hz pieces (cubics of a smooth path). Its table
  does not fit the flash: the generator's message is printed and the longest stretch that
  fits is measured (the same table format, placed beyond 64 KB of flash).

Each case is checked bit for bit against the Python model (arssmc_codegen.reftable.evaluate).

    .venv/bin/python benchmarks/bench_reference_cycles.py [--spec profiles/mega-adk.toml]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _poly_trajectory(name, pp):
    from arssmc.core.trajectory import Trajectory

    class PolyTrajectory(Trajectory):
        def polynomials(self):
            return pp

        def reference(self, t):
            return pp.evaluate(t)

    tr = PolyTrajectory()
    tr.name, tr.duration_s, tr.initial_pose = name, pp.breaks_s[-1], pp.evaluate(0.0)[0]
    return tr


def _hermite(breaks, pos, vel):
    """C1 cubic pieces through ``pos`` (N+1, 3) with velocities ``vel`` at ``breaks``."""
    from arssmc.core.ppoly import PiecewisePolynomial

    dt = np.diff(breaks)[:, None]
    p0, p1, v0, v1 = pos[:-1], pos[1:], vel[:-1], vel[1:]
    a2 = (3 * (p1 - p0) / dt - 2 * v0 - v1) / dt
    a3 = (2 * (p0 - p1) / dt + v0 + v1) / dt ** 2
    coeffs = tuple(tuple((float(p0[i, j]), float(v0[i, j]), float(a2[i, j]), float(a3[i, j])) for j in range(3))
                   for i in range(len(dt)))
    b = tuple(float(v) for v in breaks)
    return PiecewisePolynomial(b, b[:-1], coeffs)


def cubic_255():
    rng = np.random.default_rng(7)
    breaks = np.arange(256) * 0.4
    pos = np.cumsum(rng.normal(0.0, 0.02, (256, 3)), axis=0)
    vel = rng.normal(0.0, 0.05, (256, 3))
    return _poly_trajectory("cubic-255", _hermite(breaks, pos, vel))


def planner_10min(n_pieces=None):
    """A smooth path (a slow Lissajous, heading turning) in 100 Hz pieces: 600 s, 60,000 pieces."""
    t = np.arange(60_001) / 100.0
    if n_pieces is not None:
        t = t[:n_pieces + 1]
    w = 2 * np.pi / 40.0
    pos = np.stack([1.0 + 0.8 * np.cos(w * t), 0.6 * np.sin(2 * w * t), 0.15 * t], axis=1)
    vel = np.stack([-0.8 * w * np.sin(w * t), 1.2 * w * np.cos(2 * w * t), np.full_like(t, 0.15)], axis=1)
    return _poly_trajectory("planner-100Hz", _hermite(t, pos, vel))


def measure(spec, traj, work):
    from arssmc import sil
    from arssmc_codegen.generate import generate
    from arssmc_codegen.reftable import compile_table, evaluate

    rate = spec.controller.rate_hz
    generate(spec, work / "p", trajectory=traj)
    n = int(traj.duration_s * rate) + 100
    ticks = np.arange(n)
    got, cycles = sil.run_reference_on_avr(work / "p", ticks, work / "avr")
    table = compile_table(traj.polynomials(), rate)
    want = evaluate(table, ticks)
    same = bool(np.all(got.view(np.uint32) == want.view(np.uint32)))
    return table, cycles[1:], same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "profiles" / "mega-adk.toml"))
    args = ap.parse_args(argv)
    from arssmc.core.errors import SpecError
    from arssmc.core.spec import load_spec
    from arssmc.core.trajectory import load_trajectory
    from arssmc_codegen.reftable import RECORD_BYTES, TABLE_BYTES_MAX, compile_table

    spec = load_spec(args.spec)
    rate = spec.controller.rate_hz
    cases = [load_trajectory("I"), load_trajectory("II"), cubic_255()]
    try:
        compile_table(planner_10min().polynomials(), rate)
    except SpecError as exc:
        print(f"planner, 10 min of 100 Hz pieces: {exc}")
    cases.append(planner_10min(TABLE_BYTES_MAX // RECORD_BYTES - 1))
    print(f"reference phase on the emulated ATmega2560, {spec.name} at {rate:g} Hz (cycles, net of interrupts)")
    print(f"{'trajectory':>16} {'pieces':>7} {'table bytes':>12} {'ticks':>7} {'worst':>6} {'mean':>6}  model bits")
    worst = []
    for traj in cases:
        with tempfile.TemporaryDirectory(prefix="arssmc-bench-ref-") as tmp:
            table, cyc, same = measure(spec, traj, Path(tmp))
        worst.append(int(cyc.max()))
        print(f"{traj.name:>16} {len(table.pieces):>7} {table.n_bytes:>12,} {len(cyc) + 1:>7} {int(cyc.max()):>6} "
              f"{cyc.mean():>6.0f}  {'equal' if same else 'DIFFERENT'}")
    spread = (max(worst) - min(worst)) / min(worst)
    print(f"worst cases within {100 * spread:.1f} % of each other; largest {max(worst)} cycles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
