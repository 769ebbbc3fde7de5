"""Speed of the tuner: full trajectory-I evaluations per second, and a 1000-iteration projection.

Usage: ``python benchmarks/bench_tune.py [--spec profiles/mega-adk.toml] [--rate 200]
[--evals 60] [--jobs 2] [--tune-iterations 100] [--sil]``.

Prints

1. full evaluations per second (whole 63 s of trajectory I at the rate, the spec's plant rate,
   all 21 ARSSMC gains varied, no pruning) in one process and in ``--jobs`` processes (the
   tuner's :class:`arssmc.tune.evaluators.Evaluator`), over the same ``--evals`` distinct candidates;
2. the projected wall time of a 1000-iteration tune over all gains: (a) the worst case, every
   poll failing (2 x 21 = 42 full evaluations per iteration, no pruning), at the measured
   multi-process rate; (b) measured: a real tune of ``--tune-iterations`` iterations from the
   spec's gains (pruning on), scaled to 1000 iterations;
3. with ``--sil``: what evaluating candidates on the generated firmware core would cost --
   generating and compiling one core (its gains are compiled in) and one SIL closed-loop run
   (:func:`arssmc.sil.closed_loop`, Python per step) -- for comparison with (1).

A benchmark prints figures; it asserts nothing. Other processes on the machine slow it down:
the load average is printed first.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "profiles" / "mega-adk.toml"))
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--evals", type=int, default=60)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tune-iterations", type=int, default=100)
    ap.add_argument("--sil", action="store_true", help="also time the SIL core (needs g++)")
    a = ap.parse_args(argv)

    from arssmc.core.spec import load_spec
    from arssmc.tune.evaluators import Evaluator
    from arssmc.tune.objective import Objective
    from arssmc.tune.problem import build_problem
    from arssmc.tune.search import pattern_search

    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    spec = load_spec(a.spec)
    problem = build_problem(spec, ["I"], a.rate)
    c = problem.spec.controller
    n = len(problem.params)
    print(f"spec {a.spec}: trajectory I {problem.scenarios[0].duration_s:g} s at {c.rate_hz:g} Hz, "
          f"plant {c.plant_rate_hz:g} Hz ({c.plant_substeps} RK4 steps per period), {n} gains")
    x0 = problem.x0()
    y0 = [p.encode(v) for p, v in zip(problem.params, x0)]
    cands = []
    for k in range(a.evals):  # distinct poll-like candidates around the start
        y = list(y0)
        i = k % n
        y[i] += (1.0 if (k // n) % 2 == 0 else -1.0) * (1.0 / 16) * (1 + k // (2 * n))
        cands.append(tuple(p.decode(v) for p, v in zip(problem.params, y)))
    inf = float("inf")

    t0 = time.perf_counter()
    obj = Objective(problem)
    obj.evaluate(x0)  # compile / load the cached machine code
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    outs = [obj.evaluate(x, inf) for x in cands]
    t1 = time.perf_counter() - t0
    feas = sum(o.feasible for o in outs)
    rate1 = len(cands) / t1
    print(f"1 process : {len(cands)} evaluations in {t1:.2f} s = {rate1:.1f} evaluations/s "
          f"({1e3 / rate1:.1f} ms each; {feas} feasible; set-up {t_setup:.2f} s)")
    with Evaluator(problem, a.jobs) as ev:
        ev([x0] * a.jobs, inf)  # start and warm the workers
        t0 = time.perf_counter()
        outs2 = ev(cands, inf)
        t2 = time.perf_counter() - t0
    rate2 = len(cands) / t2
    same = all(o1 == o2 for o1, o2 in zip(outs, outs2))
    print(f"{a.jobs} processes: {len(cands)} evaluations in {t2:.2f} s = {rate2:.1f} evaluations/s "
          f"(x{rate2 / rate1:.2f}; outcomes identical to 1 process: {same})")
    worst = 1000 * 2 * n / rate2
    print(f"projection, worst case (every poll fails: {2 * n} full evaluations per iteration): "
          f"1000 iterations in {worst / 60:.1f} min")

    if a.tune_iterations > 0:
        with Evaluator(problem, a.jobs) as ev:
            ev([x0] * a.jobs, inf)
            t0 = time.perf_counter()
            res = pattern_search(ev, problem.params, x0, iterations=a.tune_iterations,
                                      batch=a.jobs, progress=False)
            tt = time.perf_counter() - t0
        per = tt / max(res.iterations, 1)
        print(f"measured tune: {res.iterations} iterations ({res.stop}) in {tt:.1f} s, "
              f"{res.evaluations} evaluations ({res.evaluations / max(res.iterations, 1):.1f} per "
              f"iteration, pruning on), cost {res.start.describe()} -> {res.outcome.describe()}")
        print(f"projection, measured: 1000 iterations in {1000 * per / 60:.1f} min "
              f"({per:.2f} s per iteration)")

    if a.sil:
        _bench_sil(problem, x0)
    return 0


def _bench_sil(problem, x0) -> None:
    from arssmc.sil import SilBuildError, SilController, closed_loop
    from arssmc.core.spec import load_spec
    from arssmc.tune.spec_edit import tuned_spec_text

    try:
        from arssmc_codegen.generate import generate
    except ImportError as exc:  # pragma: no cover - part of the package
        print(f"SIL: skipped ({exc})")
        return
    text = tuned_spec_text(problem, Path(problem.spec.source).read_text(), x0)
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "candidate.toml"
        spec_path.write_text(text)
        spec = load_spec(spec_path)
        t0 = time.perf_counter()
        generate(spec, Path(tmp) / "project", trajectory="I")
        try:
            ctl = SilController(Path(tmp) / "project", build_dir=Path(tmp) / "build")
        except SilBuildError as exc:
            print(f"SIL: skipped ({str(exc).splitlines()[0]})")
            return
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        run = closed_loop(spec, "I", ctl)
        t_run = time.perf_counter() - t0
    print(f"SIL: generate + compile one candidate's core {t_build:.2f} s; one closed-loop "
          f"trajectory-I run through ctypes {t_run:.2f} s ({run.status.state}); per candidate "
          f"{t_build + t_run:.1f} s")


if __name__ == "__main__":
    sys.exit(main())
