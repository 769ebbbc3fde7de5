"""``arssmc tune`` on the command line: options parsed, the search run, the tuned spec written.

:func:`run_cli` builds the :class:`~arssmc.tune.problem.TuneProblem` from the options
(:func:`parse_weights`, :func:`parse_bounds`, ...), chooses the evaluator (``--jobs``
processes, or the Dask engine for Monte-Carlo plants or ``--scheduler``), runs
:func:`~arssmc.tune.search.pattern_search` (resumable with ``--checkpoint``), writes the
tuned spec (:func:`~arssmc.tune.spec_edit.tuned_spec_text`, its header naming
:func:`command_text`), prints the start and final figures per scenario and the gains, and
confirms the result when asked (``--confirm``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from pathlib import Path
from typing import Any

import tomlkit

from .. import __version__
from ..core.spec import load_spec
from .confirm import confirm
from .evaluators import DaskEvaluator, Evaluator
from .problem import AXES, TuneProblem, Weights, build_problem
from .search import Checkpoint, TuneError, pattern_search
from .spec_edit import toml_value, tuned_spec_text

_log = logging.getLogger(__name__)


def parse_weights(text: str | None) -> Weights:
    """``"energy=1e-4,tv=1e-3,saturation=1,iae=1:1:0.5"`` -> :class:`Weights` (unlisted: default)."""
    w = Weights()
    if not text:
        return w
    kw: dict[str, Any] = {}
    for item in text.split(","):
        key, sep, val = item.partition("=")
        key = key.strip()
        try:
            if not sep:
                raise ValueError
            if key == "iae":
                vals = tuple(float(v) for v in val.split(":"))
                if len(vals) == 1:
                    vals = vals * 3
                if len(vals) != 3:
                    raise ValueError
                kw["iae"] = vals
            elif key in ("energy", "tv", "saturation"):
                kw[key] = float(val)
            else:
                raise KeyError
        except KeyError:
            raise TuneError("--weights", f"expected keys iae, energy, tv, saturation, got {key!r}") from None
        except ValueError:
            raise TuneError("--weights",
                            f"expected KEY=NUMBER (iae=X or iae=X:Y:PHI), got {item!r}") from None
    vals = [*kw.get("iae", w.iae), *(kw.get(k, 0.0) for k in ("energy", "tv", "saturation"))]
    if not all(math.isfinite(v) and v >= 0 for v in vals):
        raise TuneError("--weights", f"expected finite weights >= 0, got {text!r}")
    return dataclasses.replace(w, **kw)


def parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    """``"kp=1:1000,delta.phi=0.01:1"`` -> ``{"kp": (1, 1000), "delta.phi": (0.01, 1)}``."""
    out: dict[str, tuple[float, float]] = {}
    if not text:
        return out
    for item in text.split(","):
        key, sep, val = item.partition("=")
        lo, sep2, hi = val.partition(":")
        try:
            if not (sep and sep2):
                raise ValueError
            out[key.strip()] = (float(lo), float(hi))
        except ValueError:
            raise TuneError("--bounds", f"expected GAIN[.AXIS]=LOW:HIGH, got {item!r}") from None
    return out


def _delays(text: str | None) -> tuple[float, ...]:
    """``"1.5"`` or ``"1.25,1.5,2"`` (periods) -> floats; None -> (0,)."""
    if not text:
        return (0.0,)
    try:
        return tuple(float(v) for v in _split(text))
    except ValueError:
        raise TuneError("--output-delay", f"expected PERIODS[,PERIODS...], got {text!r}") from None


def _split(text: str | None) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip()) if text else ()


def command_text(args) -> str:
    """The ``arssmc tune`` command line of ``args`` (options that change the result; no --jobs)."""
    import shlex

    parts = ["arssmc", "tune", "--spec", args.spec, "--trajectory", args.trajectory]
    opts = [("--rate", args.rate), ("--plant-rate", args.plant_rate), ("--controller", args.controller),
            ("--iterations", args.iterations), ("--params", args.params), ("--bounds", args.bounds),
            ("--linear", args.linear), ("--weights", args.weights), ("--margin", args.margin),
            ("--mu-headroom", args.mu_headroom), ("--delay-iae-ratio", args.delay_iae_ratio),
            ("--disturbance", args.disturbance), ("--monte-carlo", args.monte_carlo),
            ("--mc-spread", args.mc_spread if args.monte_carlo else None),
            ("--seed", args.seed if args.monte_carlo else None), ("--duration", args.duration),
            ("--step", args.step), ("--min-step", args.min_step), ("--backend", args.backend),
            ("--reference", args.reference), ("--output-delay", args.output_delay),
            ("--pwm", "" if args.pwm else None), ("--stress", args.stress),
            ("--out", args.out)]
    for flag, v in opts:
        if v == "":
            parts.append(flag)
        elif v is not None and v is not False:
            parts += [flag, _num_text(v) if isinstance(v, float) else str(v)]
    return shlex.join(parts)


def run_cli(args) -> int:
    """``arssmc tune`` (see cli.py for the options)."""
    import time

    from ..core.profiles import resolve_spec_path

    spec_path = resolve_spec_path(args.spec)
    spec = load_spec(spec_path)
    source_text = Path(spec_path).read_text(encoding="utf-8")
    trajs = ("I", "II") if args.trajectory == "all" else _split(args.trajectory)
    dist = {"spec": ("spec",), "none": ("none",), "both": ("spec", "none")}.get(args.disturbance)
    if dist is None:
        raise TuneError("--disturbance", f"expected spec, none or both, got {args.disturbance!r}")
    problem = build_problem(
        spec, trajs, args.rate, kind=args.controller, fields=_split(args.params) or None,
        bounds=parse_bounds(args.bounds), linear=_split(args.linear),
        weights=parse_weights(args.weights), margin=args.margin, disturbances=dist,
        monte_carlo=args.monte_carlo, mc_spread=args.mc_spread, mc_seed=args.seed,
        duration_s=args.duration, plant_rate_hz=args.plant_rate, backend=args.backend,
        reference=args.reference, output_delay=_delays(args.output_delay), pwm=args.pwm,
        stress=_split(args.stress), mu_headroom=args.mu_headroom,
        delay_iae_ratio=args.delay_iae_ratio)
    x0 = tuple(p.decode(p.encode(v)) for p, v in zip(problem.params, problem.x0()))
    tuned_spec_text(problem, source_text, x0)  # the output can be written (fails early if not)
    ev = _evaluator(problem, args)
    where = (f"{ev.jobs} process(es)" if not isinstance(ev, DaskEvaluator) else
             (f"the Dask cluster at {args.scheduler}" if args.scheduler else
              ("this process" if ev.workers == 0 else "a local Dask cluster")))
    _log.info(f"tuning {len(problem.params)} gains of {problem.kind} on {spec_path} at "
              f"{problem.spec.controller.rate_hz:g} Hz (plant {problem.spec.controller.plant_rate_hz:g} Hz), "
              f"{len(problem.scenarios)} scenario(s), {where}, backend {problem.backend}")
    ckpt = (Checkpoint(args.checkpoint, problem.fingerprint(), problem.describe())
            if args.checkpoint else None)
    t0 = time.monotonic()
    with ev:
        try:
            res = pattern_search(ev, problem.params, x0, iterations=args.iterations,
                                 initial_step=args.step, min_step=args.min_step, batch=ev.batch,
                                 checkpoint=ckpt, progress=not args.no_progress)
        except KeyboardInterrupt:
            if ckpt is not None:
                _log.warning(f"interrupted: finished evaluations are in {ckpt.path}; rerun the same "
                             "command to resume")
            raise
        wall = time.monotonic() - t0
        start_d = ev.local.details(res.start_x)
        final_d = ev.local.details(res.x)
    header = [
        f"by `arssmc tune` (arssmc {__version__}): generalised pattern search (log-scaled gains, "
        f"opportunistic coordinate poll, expand x2 / contract x0.5)",
        f"command: {command_text(args)}",
        f"objective: {problem.objective_text()}",
        f"feasibility: {problem.feasibility_text()}",
        f"search: {res.iterations} iterations, stopped by {res.stop}; {res.polled} points polled; "
        f"start cost {res.start.describe()}",
        f"final cost: {res.outcome.describe()}",
        *(f"final {d['label']}: {d['status_name']}, IAE (x, y, phi) = ({d['iae_x']:.4g}, "
          f"{d['iae_y']:.4g}, {d['iae_phi']:.4g}), max mu = ({d['mu_peak_x']:.3g}, "
          f"{d['mu_peak_y']:.3g}, {d['mu_peak_phi']:.3g})" for d in final_d[:8]),
        f"gains: {', '.join(dict.fromkeys(f for f, _ in problem.fields))} per axis (x, y, phi)",
    ]
    text = tuned_spec_text(problem, source_text, res.x, header)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    print(f"{res.iterations} iterations ({res.stop}), {res.polled} points polled: {res.evaluations} "
          f"evaluations run, {res.cached} answered from the cache or checkpoint, {wall:.1f} s")
    print(f"start cost {res.start.describe()}")
    print(f"final cost {res.outcome.describe()}")
    print(f"{'scenario':<24} {'':>6} {'status':<10} {'IAE x':>10} {'IAE y':>10} {'IAE phi':>10} "
          f"{'mu/limit':>9}")
    for tag, ds in (("start", start_d), ("final", final_d)):
        xs = res.start_x if tag == "start" else res.x
        for i, d in enumerate(ds):
            lim = problem.limits(problem.gains(xs, problem.scenarios[i].trajectory))
            ratio = max(d[f"mu_peak_{a}"] / lim[j] for j, a in enumerate(AXES)) if d["samples"] else math.nan
            st = d["status_name"] if d["status_name"] == "ok" else f"{d['status_name'][:8]}@{d['t_bad']:.3g}s"
            print(f"{d['label']:<24} {tag:>6} {st:<10} {d['iae_x']:10.4g} {d['iae_y']:10.4g} "
                  f"{d['iae_phi']:10.4g} {ratio:9.3g}")
    print("gains:")
    for (f, j), v in zip(problem.fields, res.x):
        if j == 0:
            vals = [res.x[k] for k, (ff, _) in enumerate(problem.fields) if ff == f]
            print(f"  {f:<6} = {tomlkit.item(toml_value(vals)).as_string()}")
    print(f"wrote {out}")
    if not res.outcome.feasible:
        _log.warning("warning: no feasible gains were found (see the final cost); more iterations, a "
                     "larger --step or other --bounds may help")
    if args.confirm != "none":
        confirm(out, problem, args.confirm, final_d)
    return 0


def _evaluator(problem: TuneProblem, args) -> Evaluator:
    """The tune's evaluator: the Dask engine (:class:`DaskEvaluator`) for Monte-Carlo plants or
    with ``--scheduler``, else the local process pool (``--jobs``)."""
    scheduler = getattr(args, "scheduler", None)
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 0:
        raise TuneError("--workers", f"expected a number of worker processes >= 0, got {workers}")
    if not (args.monte_carlo or scheduler):
        if workers is not None:
            raise TuneError("--workers", "the local Dask cluster evaluates Monte-Carlo tunes "
                                         "(--monte-carlo N); use --jobs for the process pool")
        return Evaluator(problem, args.jobs or min(3, os.cpu_count() or 1))  # as the other commands
    if workers is None and args.jobs is not None:  # --jobs 1: this process, as without Dask
        workers = 0 if args.jobs == 1 else args.jobs
    return DaskEvaluator(problem, scheduler, workers)


def _num_text(v: float) -> str:
    """Shortest text that reads back as ``v`` (``200`` for 200.0)."""
    r = repr(float(v))
    return r[:-2] if r.endswith(".0") else r
