"""Wall time of the six paper runs (arssmc/arsmc/pid x trajectories I/II) on the model.

Usage: ``python benchmarks/bench_model.py [--spec profiles/paper.toml] [--rate 2000] [--jobs 2]
[--dtype float64|float32]``. Prints, per run, the wall seconds, the wall seconds per simulated
second, the CPU seconds (``time.process_time``, robust to other load on the machine), the status
and the IAE per axis (:func:`arssmc.core.metrics.compute_metrics`); then the total wall time of the
batch (the six runs spread over ``--jobs`` processes) and the load average. A benchmark prints figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNS = [(k, tr) for tr in ("II", "I") for k in ("arssmc", "arsmc", "pid")]  # longest first


def _one(args):
    spec_path, kind, traj, rate, dtype = args
    from arssmc.core.sim import simulate
    from arssmc.core.spec import load_spec

    from arssmc.core.metrics import compute_metrics

    spec = load_spec(spec_path)
    t0, c0 = time.perf_counter(), time.process_time()
    r = simulate(spec, traj, kind=kind, rate_hz=rate, dtype=np.dtype(dtype).type)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim_s = float(r.t[-1]) if len(r.t) else 0.0
    iae = list(compute_metrics(r).iae)
    return kind, traj, wall, cpu, sim_s, r.status.state, r.status.time_s, iae


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "profiles" / "paper.toml"))
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    a = ap.parse_args(argv)
    jobs = [(a.spec, k, tr, a.rate, a.dtype) for k, tr in RUNS]
    t0 = time.perf_counter()
    if a.jobs > 1:
        with ProcessPoolExecutor(max_workers=a.jobs) as pool:
            results = list(pool.map(_one, jobs))
    else:
        results = [_one(j) for j in jobs]
    total = time.perf_counter() - t0
    print(f"spec {a.spec}  rate {a.rate:g} Hz  dtype {a.dtype}  processes {a.jobs}")
    print(f"{'controller':<8} {'traj':<4} {'wall_s':>7} {'wall/sim_s':>10} {'cpu_s':>7} {'status':<9} "
          f"{'IAE x':>10} {'IAE y':>10} {'IAE phi':>10}")
    walls = cpus = 0.0
    for kind, traj, wall, cpu, sim_s, state, t_div, iae in sorted(results, key=lambda r: (r[1], r[0])):
        walls += wall
        cpus += cpu
        st = state if t_div is None else f"{state}@{t_div:g}s"
        print(f"{kind:<8} {traj:<4} {wall:7.2f} {wall / max(sim_s, 1e-9):10.4f} {cpu:7.2f} {st:<9} "
              f"{iae[0]:10.4g} {iae[1]:10.4g} {iae[2]:10.4g}")
    print(f"sum of run walls {walls:.2f} s, of run CPU times {cpus:.2f} s; "
          f"batch wall {total:.2f} s on {a.jobs} process(es)")
    print(f"load average at the end: {', '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"(other processes share the {os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
