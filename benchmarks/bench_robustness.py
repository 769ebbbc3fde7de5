"""Robustness study speed: samples per second on this machine, and the time of 10,000 samples.

Runs `arssmc robustness`'s engine on the default profile (profiles/mega-adk.toml) on
trajectory I (the whole 63 s), ARSSMC, ARSMC and PID per sample, the default distributions
(+-20 % on the robot's parameters), on a local Dask cluster of one worker per core (or
--workers N, 0 = in this process). The first chunk wave includes the workers' start and the
compiled kernels' load; the rate is also given without it (after the first chunk finished).
Prints the measured rate, the projected time of a 10,000-sample study (target <= 10 min),
and the machine's load average (wall-clock figures depend on what else runs); in process
(--workers 0) also the CPU time per sample, which does not.

    .venv/bin/python benchmarks/bench_robustness.py [--samples N] [--workers N] [--chunk N]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from arssmc.robust_engine import Study, run_study
from arssmc.robust_store import Store
from arssmc.core.spec import _Reader, load_spec, parse_robustness
from arssmc.core.trajectory import load_trajectory

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--workers", type=int, default=None, help="default: one per core")
    ap.add_argument("--chunk", type=int, default=25)
    ap.add_argument("--trajectory", default="I")
    args = ap.parse_args()
    spec = load_spec(REPO / "profiles" / "mega-adk.toml")
    rob = spec.robustness or parse_robustness(_Reader({}, "robustness"), spec)
    study = Study(spec, rob, (args.trajectory,), ("arssmc", "arsmc", "pid"), args.samples, 1, None,
                  args.chunk)
    first: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-robustness-") as tmp:
        store = Store(tmp, study)
        t0 = time.monotonic()
        cpu0 = time.process_time()

        def chunk_done(_start):
            first.append(time.monotonic())

        run_study(study, store, workers=args.workers, progress=False, on_chunk=chunk_done)
        wall = time.monotonic() - t0
        cpu = time.process_time() - cpu0
        rows = store.table().num_rows
    n = args.samples
    rate = n / wall
    steady = (n - args.chunk) / (first[-1] - first[0]) if len(first) > 1 and first[-1] > first[0] else rate
    workers = args.workers if args.workers is not None else os.cpu_count()
    print(f"samples: {n} (x 3 controllers = {rows} closed-loop runs of {args.trajectory}, "
          f"{study.duration_of(load_trajectory(args.trajectory)):g} s each)")
    print(f"workers: {workers} ({'in process' if workers == 0 else 'local Dask cluster'}), "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end")
    print(f"wall: {wall:.1f} s including the start-up -> {rate:.2f} samples/s")
    print(f"after the first chunk: {steady:.2f} samples/s")
    print(f"10,000 samples: projected {10000 / rate / 60:.1f} min (with start-up), "
          f"{10000 / steady / 60:.1f} min at the steady rate (target <= 10 min)")
    if workers == 0:  # CPU time does not depend on the machine's load as wall time does
        cores = os.cpu_count() or 1
        print(f"CPU: {cpu / n * 1000:.1f} ms per sample in this process -> 10,000 samples = "
              f"{cpu / n * 10000 / 60:.1f} CPU-min, {cpu / n * 10000 / 60 / cores:.1f} min on {cores} free cores")


if __name__ == "__main__":
    main()
