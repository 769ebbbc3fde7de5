"""Gain tuning by a generalised pattern search (paper Sect. 6) at the target control rate.

Three layers, usable apart:

1. :func:`pattern_search` -- our own generalised pattern search over a box. Every parameter
   (:class:`Param`) is mapped to ``[0, 1]`` (linearly, or by its logarithm when ``log``: gains
   that span decades); the poll set is the coordinate basis ``+-step e_i`` around the
   incumbent (projected onto the box), polled *opportunistically* in a fixed order that puts
   the last successful direction first. A poll that finds a better point moves there and
   doubles the mesh size (``expand``, capped at ``max_step``); a poll that fails halves it
   (``contract``). One poll = one iteration; the search stops after ``iterations`` polls or
   when the mesh size drops below ``min_step``. Decoded points are rounded to ``digits``
   significant digits, so what the spec file records is exactly what was evaluated.
   Points are compared by :meth:`Outcome.rank`: any feasible point beats any infeasible one;
   infeasible points are ranked by their violation (so a search can start infeasible).
   Candidates are evaluated in batches (``batch``, e.g. the number of processes) and the
   *first* better point in poll order wins, so the path does not depend on the batch size.
   A :class:`Checkpoint` (JSON lines: a header, then one line per finished evaluation) makes
   an interrupted search resumable: the search restarts from its start, answering every
   point it has already evaluated from the file, and so reaches the same result.
2. :class:`TuneProblem` -- the tuning objective of a spec: per-axis ARSSMC gains over a set of
   scenarios (trajectories x disturbance scenarios x plants: the nominal robot plus optional
   Monte-Carlo parameter errors of mass, inertia, friction and the motor constants alpha,
   beta, from a fixed seed), controller in float32. The cost of a candidate is the mean over
   the scenarios of ``sum_j w_j IAE_j + w_energy sum_i E_i + w_tv sum_i TV_i +
   w_saturation sat_fraction`` (IAE per axis, the paper's tracking error norm, in m s and
   rad s; control energy in V^2 s; total variation in V; the share of saturated samples). A
   candidate is *infeasible* when a run diverges (the simulator's rules) or breaks the
   sampled-data condition at the target rate (docs/paper.md): ``mu_j`` must stay below
   ``2 delta_j / (kd_j h) / margin`` on every axis over the whole run. Its violation is the
   mean over the scenarios of ``1 - t_bad / T`` (how early it failed). With a feasible
   incumbent, runs stop as soon as their partial cost reaches the incumbent's (pruning).
3. Evaluation backends (``backend``): ``"numba"`` (:mod:`arssmc.tune_eval`, the whole closed
   loop compiled, no per-step Python; ARSSMC) and ``"python"`` (the reference model,
   :mod:`arssmc.core.sim`, float32; any controller kind, slow). Candidates are spread over local
   processes (:class:`Evaluator`), or, with Monte-Carlo plants or a scheduler's address, over
   the Dask engine of ``arssmc robustness`` (:class:`DaskEvaluator`). The generated firmware core has its gains compiled in, so
   evaluating candidates *on* it would mean generating and compiling a core per candidate
   (``benchmarks/bench_tune.py --sil`` measures that). Instead, with ``reference="firmware"``
   the controller is given the reference the core computes itself (float32, from its tick
   count; recorded once from the core's host build, :func:`firmware_references`): the
   compiled loop performs the core's float32 operations (the reference controllers' float32
   path, its ``sincos32``), so its runs equal the SIL runs of the core bit for bit
   (``tests/test_tune.py``, SIL tier). Optional board-like actuation (an output delay of
   the pose transfer plus the step, the 8-bit PWM) brings it close to the emulated board. :func:`confirm` reruns the written spec on the
   reference model or on the SIL core.

:func:`tuned_spec_text` writes the result: the input spec's text with the tuned gain values
(and the target rate) replaced in place, comments kept, and a header comment recording the
command, the objective and the final cost (no dates). ``arssmc tune`` is :func:`run_cli`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import tomlkit

from . import __version__
from .core.errors import SpecError
from .core.spec import Robot, Spec, load_spec, parse_spec

_log = logging.getLogger(__name__)

CHECKPOINT_SCHEMA = "arssmc.tune-checkpoint/1"
TUNABLE = {"arssmc": ("kp", "ki", "kd", "kappa", "rho", "gamma", "delta"),
           "arsmc": ("kp", "ki", "kd", "lam", "gamma", "delta"),
           "pid": ("kp", "ki", "kd")}
AXES = ("x", "y", "phi")
# bounds of a gain that starts at 0 (a log-scaled parameter needs a positive lower bound)
FALLBACK_BOUNDS = (1e-4, 1e2)
DEFAULT_SPAN = 100.0  # default bounds: start / 100 .. start * 100
HEADER_PREFIX = "# tuned:"


class TuneError(SpecError):
    """An invalid tuning request (bounds, weights, checkpoint); names the option."""


# ============================================================================ the search
@dataclass(frozen=True)
class Param:
    """One search coordinate: bounds, log or linear scaling, rounding of decoded values."""

    name: str
    lower: float
    upper: float
    log: bool = False
    digits: int = 6

    def __post_init__(self):
        if not (math.isfinite(self.lower) and math.isfinite(self.upper) and self.lower < self.upper):
            raise TuneError(f"bounds.{self.name}", f"expected finite lower < upper, got "
                                                   f"{self.lower:g} .. {self.upper:g}")
        if self.log and not self.lower > 0:
            raise TuneError(f"bounds.{self.name}", f"a log-scaled parameter needs lower > 0, "
                                                   f"got {self.lower:g}")

    def encode(self, x: float) -> float:
        """``x`` (clipped to the bounds) as a coordinate in [0, 1]."""
        x = min(max(float(x), self.lower), self.upper)
        if self.log:
            lo, hi = math.log(self.lower), math.log(self.upper)
            return (math.log(x) - lo) / (hi - lo)
        return (x - self.lower) / (self.upper - self.lower)

    def decode(self, y: float) -> float:
        """The parameter value at coordinate ``y`` (clipped to [0, 1]), rounded, within bounds."""
        y = min(max(float(y), 0.0), 1.0)
        if self.log:
            lo, hi = math.log(self.lower), math.log(self.upper)
            x = math.exp(lo + y * (hi - lo))
        else:
            x = self.lower + y * (self.upper - self.lower)
        x = float(f"{x:.{self.digits}g}")
        return min(max(x, self.lower), self.upper)


@dataclass(frozen=True)
class Outcome:
    """The result of evaluating one point.

    ``feasible``: a cost exists; ``cost``: the objective (feasible), or for a ``pruned`` point
    the bound its partial cost reached (its cost is at least that); ``violation`` in (0, 1]
    for an infeasible point (smaller = closer to feasible); ``note``: why it is infeasible.
    """

    feasible: bool
    cost: float
    violation: float = 0.0
    pruned: bool = False
    note: str = ""

    def rank(self) -> tuple[int, float]:
        """Sort key: feasible before infeasible; by cost, resp. violation. Pruned = no better."""
        if self.pruned:
            return (0, math.inf)
        if self.feasible:
            return (0, self.cost)
        return (1, self.violation)

    def valid_for(self, bound: float) -> bool:
        """Whether this stored outcome answers a request with ``bound`` (pruned: bound <= ours)."""
        return not self.pruned or bound <= self.cost

    def to_json(self) -> dict:
        return {"feasible": self.feasible, "cost": _jnum(self.cost), "violation": self.violation,
                "pruned": self.pruned, "note": self.note}

    @classmethod
    def from_json(cls, d: dict) -> "Outcome":
        cost = d["cost"]
        return cls(bool(d["feasible"]), math.nan if cost is None else float(cost),
                   float(d.get("violation", 0.0)), bool(d.get("pruned", False)), str(d.get("note", "")))

    def describe(self) -> str:
        if self.pruned:
            return f">= {self.cost:.6g} (pruned)"
        if self.feasible:
            return f"{self.cost:.6g}"
        return f"infeasible (violation {self.violation:.4g}: {self.note})"


BatchEvaluate = Callable[[list[tuple[float, ...]], float], list[Outcome]]


class Checkpoint:
    """Finished evaluations, one JSON line each, after a header line naming the problem.

    ``load()`` returns ``{point: Outcome}`` (an empty dict for a new file). A file written for
    another problem (other fingerprint) raises :class:`TuneError`. A torn last line (the
    process was killed while writing) is dropped and cut off the file.
    """

    def __init__(self, path: str | Path, fingerprint: str, problem: dict | None = None):
        self.path = Path(path)
        self.fingerprint = fingerprint
        self.problem = problem or {}
        self._fh = None

    def load(self) -> dict[tuple[float, ...], Outcome]:
        out: dict[tuple[float, ...], Outcome] = {}
        if not self.path.exists() or self.path.stat().st_size == 0:
            return out
        data = self.path.read_bytes()
        good = 0
        header = None
        pos = 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            if nl < 0:
                break  # torn last line
            line = data[pos:nl]
            try:
                doc = json.loads(line)
            except ValueError:
                break
            if header is None:
                header = doc
                if doc.get("schema") != CHECKPOINT_SCHEMA:
                    raise TuneError("--checkpoint", f"{self.path} is not a tune checkpoint "
                                                    f"(expected schema {CHECKPOINT_SCHEMA})")
                if doc.get("fingerprint") != self.fingerprint:
                    raise TuneError("--checkpoint", f"{self.path} was written for another tuning "
                                                    "problem (spec, scenarios, objective or bounds "
                                                    "differ); remove it or name another file")
            else:
                out[tuple(float(v) for v in doc["x"])] = Outcome.from_json(doc)
            pos = nl + 1
            good = pos
        if good < len(data):
            with open(self.path, "r+b") as fh:
                fh.truncate(good)
        if header is None:
            self.path.unlink()
        return out

    def append(self, items: Sequence[tuple[tuple[float, ...], Outcome]]) -> None:
        if self._fh is None:
            new = not self.path.exists() or self.path.stat().st_size == 0
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")
            if new:
                self._fh.write(json.dumps({"schema": CHECKPOINT_SCHEMA, "fingerprint": self.fingerprint,
                                           "problem": self.problem}, sort_keys=True) + "\n")
        for x, o in items:
            self._fh.write(json.dumps({"x": list(x), **o.to_json()}, sort_keys=True) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


@dataclass
class SearchResult:
    x: tuple[float, ...]
    outcome: Outcome
    start_x: tuple[float, ...]
    start: Outcome
    iterations: int
    polled: int  # points the search looked at, in poll order up to each winner (path property)
    evaluations: int  # evaluations run by this invocation (batches may run past a winner)
    cached: int  # answered from the cache (the checkpoint, or a point polled before)
    step: float  # final mesh size
    stop: str
    history: list[dict] = field(default_factory=list)  # per iteration: step, success, rank


def pattern_search(evaluate: BatchEvaluate, params: Sequence[Param], x0: Sequence[float], *,
                   iterations: int = 1000, initial_step: float = 1.0 / 16,
                   min_step: float = 1.0 / 4096, max_step: float = 0.25, expand: float = 2.0,
                   contract: float = 0.5, batch: int = 1, checkpoint: Checkpoint | None = None,
                   progress: bool = False, progress_desc: str = "tune") -> SearchResult:
    """Minimise over the box of ``params`` from ``x0``; see the module docstring.

    ``evaluate(points, bound)`` returns one :class:`Outcome` per point; ``bound`` is the
    incumbent's cost (``inf`` while it is infeasible): an evaluator may stop a run whose cost
    will reach it and return a pruned outcome.
    """
    if not 0 < contract < 1 or expand < 1 or not 0 < min_step <= initial_step <= max_step:
        raise ValueError("expected 0 < contract < 1 <= expand and 0 < min_step <= initial_step "
                         "<= max_step")
    params = list(params)
    n = len(params)
    cache = checkpoint.load() if checkpoint is not None else {}
    stats = {"new": 0, "cached": 0, "polled": 1}  # polled: the start and every candidate looked at

    def decode(y):
        return tuple(p.decode(v) for p, v in zip(params, y))

    def lookup(x, bound):
        o = cache.get(x)
        return o if o is not None and o.valid_for(bound) else None

    def run_batch(points, bound):
        if not points:
            return
        outs = evaluate(points, bound)
        for x, o in zip(points, outs):
            cache[x] = o
        stats["new"] += len(points)
        if checkpoint is not None:
            checkpoint.append(list(zip(points, outs)))

    y = [p.encode(v) for p, v in zip(params, x0)]
    x = decode(y)
    if lookup(x, math.inf) is None:
        run_batch([x], math.inf)
    else:
        stats["cached"] += 1
    best = cache[x]
    start_x, start = x, best
    step = float(initial_step)
    order = [(i, s) for i in range(n) for s in (1, -1)]
    history: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=iterations, desc=progress_desc, unit="it", file=sys.stderr,
                   dynamic_ncols=True)
    stop = "iterations"
    it = 0
    try:
        while it < iterations:
            if step < min_step:
                stop = f"mesh size {step:.3g} < {min_step:.3g}"
                break
            it += 1
            bound = best.cost if best.feasible else math.inf
            cands = []
            seen = {x}
            for d in order:
                i, s = d
                yy = list(y)
                yy[i] = min(max(y[i] + s * step, 0.0), 1.0)
                xx = decode(yy)
                if xx in seen:  # at a bound, or rounds to a point already polled
                    continue
                seen.add(xx)
                cands.append((d, yy, xx))
            winner = None
            k = 0
            while k < len(cands) and winner is None:
                window, need = [], []
                while k < len(cands) and len(need) < batch:
                    c = cands[k]
                    window.append(c)
                    k += 1
                    o = lookup(c[2], bound)
                    if o is None:
                        need.append(c[2])
                    elif o.rank() < best.rank():
                        break  # decided by the file: no later candidate matters
                stats["cached"] += len(window) - len(need)
                run_batch(need, bound)
                for c in window:
                    stats["polled"] += 1
                    if cache[c[2]].rank() < best.rank():
                        winner = c
                        break
            if winner is not None:
                d, y, x = winner
                best = cache[x]
                step = min(step * expand, max_step)
                order = [d] + [o for o in order if o != d]
            else:
                step *= contract
            history.append({"iteration": it, "step": step, "success": winner is not None,
                            "best": best.describe()})
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"best {best.describe()[:40]} step {step:.2g} "
                                    f"evals {stats['new']}", refresh=False)
    finally:
        if bar is not None:
            bar.close()
        if checkpoint is not None:
            checkpoint.close()
    return SearchResult(x=x, outcome=best, start_x=start_x, start=start, iterations=it,
                        polled=stats["polled"], evaluations=stats["new"], cached=stats["cached"],
                        step=step, stop=stop,
                        history=history)


# ============================================================================ the problem
@dataclass(frozen=True)
class Weights:
    """Cost weights: IAE per axis (x, y, phi), control energy, total variation, saturation."""

    iae: tuple[float, float, float] = (1.0, 1.0, 1.0)
    energy: float = 0.0
    tv: float = 0.0
    saturation: float = 0.0

    def vector(self) -> tuple[float, ...]:
        return (*self.iae, self.energy, self.tv, self.saturation)

    def describe(self) -> str:
        w = self.iae
        terms = [" + ".join(f"{_coef(w[j])}IAE_{a}" for j, a in enumerate(AXES) if w[j] != 0)]
        for name, v in (("sum_i E_i", self.energy), ("sum_i TV_i", self.tv),
                        ("sat_fraction", self.saturation)):
            if v != 0:
                terms.append(f"{_coef(v)}{name}")
        return " + ".join(t for t in terms if t) or "0"


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment of the objective."""

    trajectory: str
    disturbance: str  # "spec" (the spec's) or "none"
    plant: int  # 0: the nominal robot; i > 0: Monte-Carlo sample i
    robot: Robot  # what the plant simulates (the controller uses spec.robot)
    duration_s: float
    output_delay: float = 0.0  # board-like actuation: periods until new voltages act

    @property
    def label(self) -> str:
        plant = "nominal" if self.plant == 0 else f"mc{self.plant}"
        delay = f"/delay{self.output_delay:g}" if self.output_delay else ""
        return f"{self.trajectory}/{self.disturbance}/{plant}{delay}"


@dataclass(frozen=True)
class TuneProblem:
    """Which gains, over which scenarios, at which rate, under which objective (module doc)."""

    spec: Spec  # at the tuning rate (and plant rate)
    kind: str
    trajectories: tuple[str, ...]
    fields: tuple[tuple[str, int], ...]  # (gain field, axis) per parameter
    params: tuple[Param, ...]
    scenarios: tuple[Scenario, ...]
    weights: Weights = Weights()
    margin: float = 2.0
    backend: str = "numba"
    mc_spread: float = 0.0
    mc_seed: int = 0
    names: tuple[str, ...] = ()  # the trajectories' names (override tables are keyed by name)
    reference: str = "model"  # what the controller is given: "model" or "firmware" (module doc)
    controller_refs: tuple = ()  # "firmware": one (samples, 9) array per trajectory
    output_delays: tuple[float, ...] = (0.0,)  # board-like actuation (tune_eval.prepare)
    pwm: bool = False  # and 8-bit PWM of the supply
    stress: tuple[str, ...] = ()  # arssmc.stress cases a feasible point must not diverge on

    def controller_reference(self, trajectory: str) -> np.ndarray | None:
        """The recorded firmware reference of a tuned trajectory (None for ``"model"``)."""
        if not self.controller_refs:
            return None
        return self.controller_refs[self.trajectories.index(trajectory)]

    def name(self, trajectory: str) -> str:
        """The name of a tuned trajectory (``"I"``, ``"II"``, or a trajectory file's name)."""
        return dict(zip(self.trajectories, self.names)).get(trajectory, trajectory)

    @property
    def period_s(self) -> float:
        return self.spec.controller.period_s

    def x0(self) -> tuple[float, ...]:
        """The spec's gains of the first trajectory, as the start point."""
        g = self.spec.controller.gains_for(self.kind, self.name(self.trajectories[0]))
        return tuple(getattr(g, f)[j] for f, j in self.fields)

    def gains(self, x: Sequence[float], trajectory: str):
        """The gain set a trajectory runs with for the point ``x``."""
        g = self.spec.controller.gains_for(self.kind, self.name(trajectory))
        values = {f: list(getattr(g, f)) for f, _ in self.fields}
        for (f, j), v in zip(self.fields, x):
            values[f][j] = float(v)
        return dataclasses.replace(g, **{f: tuple(v) for f, v in values.items()})

    def limits(self, gains) -> tuple[float, float, float]:
        """Largest admissible mu per axis: ``2 delta / (kd h) / margin`` (inf for PID)."""
        if self.kind == "pid":
            return (math.inf,) * 3
        h = self.period_s
        return tuple(2.0 * d / (k * h) / self.margin for d, k in zip(gains.delta, gains.kd))

    def describe(self) -> dict:
        """Everything the cost of a point depends on (hashed into the checkpoint fingerprint)."""
        c = self.spec.controller
        return {
            "arssmc": __version__, "spec_sha256": self.spec.sha256, "kind": self.kind,
            "rate_hz": c.rate_hz, "plant_rate_hz": c.plant_rate_hz, "backend": self.backend,
            "trajectories": list(self.trajectories),
            "params": [{"name": p.name, "lower": p.lower, "upper": p.upper, "log": p.log,
                        "digits": p.digits} for p in self.params],
            "scenarios": [{"label": s.label, "duration_s": s.duration_s,
                           "robot": dataclasses.asdict(s.robot)} for s in self.scenarios],
            "weights": dataclasses.asdict(self.weights), "margin": self.margin,
            "reference": self.reference, "output_delays": list(self.output_delays), "pwm": self.pwm,
            "controller_refs_sha256": [hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()
                                       for a in self.controller_refs],
            **({"stress": list(self.stress)} if self.stress else {}),
        }

    def fingerprint(self) -> str:
        text = json.dumps(self.describe(), sort_keys=True, default=_jnum)
        return hashlib.sha256(text.encode()).hexdigest()

    def objective_text(self) -> str:
        n = len(self.scenarios)
        labels = ", ".join(s.label for s in self.scenarios[:6]) + (", ..." if n > 6 else "")
        return (f"mean over {n} scenario(s) [{labels}] of {self.weights.describe()} "
                f"(IAE in m s / rad s, E in V^2 s, TV in V); controller float32 at "
                f"{self.spec.controller.rate_hz:g} Hz, given the "
                + ("reference the firmware core computes" if self.reference == "firmware"
                   else "float32 of the exact reference")
                + (f"; outputs act {'/'.join(f'{d:g}' for d in self.output_delays)} period(s) late"
                   if any(self.output_delays) else "")
                + ("; 8-bit PWM of the supply" if self.pwm else ""))

    def feasibility_text(self) -> str:
        return ("infeasible if a run diverges or max mu_j > 2 delta_j / (kd_j h) / "
                f"{self.margin:g} on some axis (sampled-data condition, margin {self.margin:g})"
                + (f", or diverges on a stress case ({', '.join(self.stress)})" if self.stress else ""))


def build_problem(spec: Spec, trajectories: Sequence[str], rate_hz: float | None = None, *,
                  kind: str | None = None, fields: Sequence[str] | None = None,
                  bounds: dict[str, tuple[float, float]] | None = None,
                  linear: Sequence[str] = (), weights: Weights = Weights(), margin: float = 2.0,
                  disturbances: Sequence[str] = ("spec",), monte_carlo: int = 0,
                  mc_spread: float = 0.1, mc_seed: int = 1, duration_s: float | None = None,
                  plant_rate_hz: float | None = None, backend: str = "numba",
                  digits: int = 6, reference: str = "model",
                  output_delay: float | Sequence[float] = 0.0, pwm: bool = False,
                  stress: Sequence[str] = ()) -> TuneProblem:
    """A :class:`TuneProblem` for ``spec`` (see the module docstring).

    ``fields``: gain names to tune (default: all of the kind, :data:`TUNABLE`), each on the
    three axes. ``bounds``: ``{"kp": (lo, hi), "kp.y": (lo, hi), ...}`` (default: start / 100 ..
    start * 100). ``linear``: fields searched on a linear scale (default: all log-scaled).
    ``disturbances``: "spec" and/or "none". ``monte_carlo``: number of perturbed plants added
    to the nominal one; each of mass, inertia, friction x/y/z, alpha, beta is scaled by a factor
    drawn uniformly from ``1 +- mc_spread`` (``numpy.random.default_rng(mc_seed)``).
    ``reference``: ``"model"`` gives the controller ``float32(trajectory.reference(t))``;
    ``"firmware"`` gives it the reference the generated firmware core computes itself (float32,
    from its tick count), recorded once from the core's host build (needs a C++ compiler, see
    :func:`firmware_references`), so candidates see the float32 reference noise the board sees.
    ``output_delay`` (periods; several values: each is a scenario, for gains that stand an
    uncertain latency) and ``pwm``: board-like actuation, see :func:`arssmc.tune_eval.prepare`
    (numba backend only).
    """
    from .core.trajectory import load_trajectory

    if rate_hz is not None:
        spec = spec.with_rate(rate_hz)
    if plant_rate_hz is not None:
        ratio = plant_rate_hz / spec.controller.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise TuneError("--plant-rate", f"expected a whole multiple of the control rate "
                                            f"{spec.controller.rate_hz:g} Hz, got {plant_rate_hz:g}")
        spec = dataclasses.replace(spec, controller=dataclasses.replace(
            spec.controller, plant_rate_hz=float(plant_rate_hz)))
    kind = kind or spec.controller.kind
    if kind != spec.controller.kind:
        spec = spec.with_controller(kind)
    if backend not in ("numba", "python"):
        raise TuneError("--backend", f"expected numba or python, got {backend!r}")
    if backend == "numba" and kind != "arssmc":
        raise TuneError("--backend", f"the numba evaluator runs ARSSMC only; use --backend python "
                                     f"for {kind}")
    if not margin >= 1.0:
        raise TuneError("--margin", f"expected a factor >= 1, got {margin:g}")
    trajs = tuple(dict.fromkeys(trajectories))
    if not trajs:
        raise TuneError("--trajectory", "expected at least one trajectory")
    names = tuple(fields) if fields else TUNABLE[kind]
    for f in names:
        if f not in TUNABLE[kind]:
            raise TuneError("--params", f"expected gains of {kind} ({', '.join(TUNABLE[kind])}), got {f!r}")
    for f in linear:
        if f not in names:
            raise TuneError("--linear", f"{f!r} is not a tuned gain ({', '.join(names)})")
    bounds = dict(bounds or {})
    for key in bounds:
        base = key.split(".")[0]
        axis = key.split(".")[1] if "." in key else None
        if base not in names or (axis is not None and axis not in AXES):
            raise TuneError("--bounds", f"expected GAIN or GAIN.AXIS with GAIN in {', '.join(names)} "
                                        f"and AXIS in x, y, phi, got {key!r}")
    trajectories_obj = {t: load_trajectory(t) for t in trajs}
    g0 = spec.controller.gains_for(kind, trajectories_obj[trajs[0]].name)
    pairs, params = [], []
    for f in names:
        for j, a in enumerate(AXES):
            v = float(getattr(g0, f)[j])
            lo, hi = bounds.get(f"{f}.{a}", bounds.get(f, (None, None)))
            if lo is None:
                lo, hi = ((float(f"{v / DEFAULT_SPAN:.{digits}g}"), float(f"{v * DEFAULT_SPAN:.{digits}g}"))
                          if v > 0 else FALLBACK_BOUNDS)
            pairs.append((f, j))
            params.append(Param(f"{f}.{a}", float(lo), float(hi), log=f not in linear, digits=digits))
    robots = [spec.robot]
    if monte_carlo < 0:
        raise TuneError("--monte-carlo", f"expected a count >= 0, got {monte_carlo}")
    delays = tuple(dict.fromkeys(float(d) for d in (
        output_delay if isinstance(output_delay, (list, tuple)) else (output_delay,))))
    if not delays or not all(math.isfinite(d) and 0.0 <= d <= 10.0 for d in delays):
        raise TuneError("--output-delay", f"expected delays of 0 .. 10 periods, got {output_delay!r}")
    if (any(delays) or pwm) and backend != "numba":
        raise TuneError("--output-delay" if any(delays) else "--pwm",
                        "board-like actuation needs the numba backend")
    if monte_carlo and backend != "numba":
        raise TuneError("--monte-carlo", "Monte-Carlo plants need the numba backend (the reference "
                                         "model's plant always simulates the spec's robot)")
    if monte_carlo:
        if not 0 <= mc_spread < 1:
            raise TuneError("--mc-spread", f"expected a fraction in [0, 1), got {mc_spread:g}")
        from .robust_sample import perturbed_robots

        robots += perturbed_robots(spec.robot, monte_carlo, mc_spread, mc_seed)
    for d in disturbances:
        if d not in ("spec", "none"):
            raise TuneError("--disturbance", f"expected spec, none or both, got {d!r}")
    scen = []
    for t in trajs:
        dur = float(duration_s if duration_s is not None
                    else (spec.experiment.duration_s or trajectories_obj[t].duration_s))
        for d in dict.fromkeys(disturbances):
            for i, rb in enumerate(robots):
                for dl in delays:
                    scen.append(Scenario(t, d, i, rb, dur, dl))
    if reference not in ("model", "firmware"):
        raise TuneError("--reference", f"expected model or firmware, got {reference!r}")
    from .stress import CASES

    stress = tuple(CASES) if tuple(stress) == ("all",) else tuple(stress)
    for c in stress:
        if c not in CASES:
            raise TuneError("--stress", f"expected all or some of {', '.join(CASES)}, got {c!r}")
    if stress and backend != "numba":
        raise TuneError("--stress", f"stress cases need the numba backend, got {backend!r}")
    if stress and kind != "arssmc":
        raise TuneError("--stress", f"stress cases gate ARSSMC tuning only, got controller {kind!r}")
    refs: tuple = ()
    if reference == "firmware":
        h = spec.controller.period_s
        samples = [max(int(round(s.duration_s / h)) + 1 for s in scen if s.trajectory == t)
                   for t in trajs]
        refs = tuple(firmware_references(spec, kind, trajs, samples))
    problem = TuneProblem(spec=spec, kind=kind, trajectories=trajs, fields=tuple(pairs),
                          params=tuple(params), scenarios=tuple(scen), weights=weights,
                          margin=float(margin), backend=backend,
                          mc_spread=float(mc_spread) if monte_carlo else 0.0,
                          mc_seed=int(mc_seed) if monte_carlo else 0,
                          names=tuple(trajectories_obj[t].name for t in trajs),
                          reference=reference, controller_refs=refs,
                          output_delays=delays, pwm=bool(pwm), stress=stress)
    return problem


# ============================================================================ evaluation
class Objective:
    """Evaluates points of a :class:`TuneProblem` in this process (scenarios prepared once)."""

    def __init__(self, problem: TuneProblem):
        from .core.trajectory import load_trajectory

        self.problem = problem
        self._traj = {t: load_trajectory(t) for t in problem.trajectories}
        self._prep: dict[int, Any] = {}
        if problem.backend == "numba":
            from . import tune_eval

            self._te = tune_eval
            base: dict[tuple[str, str, float], Any] = {}
            for i, s in enumerate(problem.scenarios):
                key = (s.trajectory, s.disturbance, s.output_delay)
                if key not in base:
                    base[key] = tune_eval.prepare(
                        problem.spec, self._traj[s.trajectory], s.duration_s, None,
                        "none" if s.disturbance == "none" else None,
                        problem.controller_reference(s.trajectory), s.output_delay,
                        problem.pwm)
                prep = base[key]
                if s.plant != 0:
                    from .core.plant import plant_params
                    from .core.scenario import Disturbances

                    d = problem.spec.experiment.disturbance
                    dist = Disturbances(d, s.trajectory)
                    prep = dataclasses.replace(prep, p=plant_params(s.robot, dist.psi_rad, dist.lever_m))
                self._prep[i] = prep
            self._stress = [self._stress_prep(c) for c in problem.stress]

    def _stress_prep(self, name: str):
        """The tune_eval scenario of a stress case, the first output delay of the problem. A step
        or the over-speed path diverges when a commanded voltage exceeds the spec's
        ``divergence_voltage_v`` (its error is large by design); a glitch (added to the pose
        noise of its sample; its one commanded voltage is large by design) when an error
        exceeds the spec's ``divergence_error_m``."""
        from . import stress

        p = self.problem
        case = stress.make_case(p.spec, name)
        ex = p.spec.experiment
        ex = (dataclasses.replace(ex, divergence_voltage_v=1.0e30) if case.glitch is not None
              else dataclasses.replace(ex, divergence_error_m=1000.0))
        spec = dataclasses.replace(p.spec, experiment=ex)
        prep = self._te.prepare(spec, case.trajectory, case.duration_s, None,
                                "none" if case.glitch is None else None, None, p.output_delays[0], p.pwm)
        if case.glitch is not None:
            t_g, off = case.glitch
            noise = prep.noise.copy()
            noise[int(round(t_g / p.period_s))] += np.asarray(off)
            prep = dataclasses.replace(prep, noise=noise)
        return case, prep

    # -- one scenario -> RESULT_FIELDS vector
    def run_scenario(self, i: int, x: Sequence[float], bound: float = math.inf) -> np.ndarray:
        p = self.problem
        s = p.scenarios[i]
        gains = p.gains(x, s.trajectory)
        limits = p.limits(gains)
        if p.backend == "numba":
            return self._te.run(self._prep[i], gains, limits, p.weights.vector(), bound)
        return _python_scenario(p, s, self._traj[s.trajectory], gains, limits)

    def evaluate(self, x: Sequence[float], bound: float = math.inf) -> Outcome:
        """The :class:`Outcome` of ``x``; with a finite ``bound`` runs stop once it is reached."""
        from .tune_eval import CONDITION, DIVERGED, PRUNED, STATUS_NAMES

        p = self.problem
        n = len(p.scenarios)
        budget = n * bound
        acc = 0.0
        viol = 0.0
        notes = []
        for i, s in enumerate(p.scenarios):
            r = self.run_scenario(i, x, budget - acc if math.isfinite(budget) else math.inf)
            st = int(r[0])
            if st == PRUNED:
                return Outcome(True, bound, pruned=True, note=f"pruned in {s.label}")
            if st in (DIVERGED, CONDITION):
                note = f"{s.label}: {STATUS_NAMES[st]} at t = {r[1]:.4g} s"
                if math.isfinite(bound):  # worse than the feasible incumbent: no need to go on
                    return Outcome(True, bound, pruned=True, note=note)
                viol += 1.0 - min(max(r[1] / s.duration_s, 0.0), 1.0) + 1e-9
                notes.append(note)
                continue
            acc += float(r[17])
            if acc >= budget:
                return Outcome(True, bound, pruned=True, note=f"pruned after {s.label}")
        if not notes and p.stress:
            notes = self._stress_notes(x)
            viol = float(len(notes))
        if notes:
            more = " ..." if len(notes) > 2 else ""
            return Outcome(False, math.nan, viol / n, note="; ".join(notes[:2]) + more)
        return Outcome(True, acc / n)

    def _stress_notes(self, x: Sequence[float]) -> list[str]:
        """The stress cases ``x`` diverges on (or violates the sampled-data condition on)."""
        from .tune_eval import CONDITION, DIVERGED, STATUS_NAMES

        p = self.problem
        gains = p.gains(x, p.trajectories[0])
        notes = []
        for name, (_, prep) in zip(p.stress, self._stress):
            r = self._te.run(prep, gains, p.limits(gains), p.weights.vector(), math.inf)
            if int(r[0]) in (DIVERGED, CONDITION):
                notes.append(f"stress {name}: {STATUS_NAMES[int(r[0])]} at t = {r[1]:.4g} s")
        return notes

    def details(self, x: Sequence[float]) -> list[dict]:
        """Full runs of ``x``: per scenario its label, status and metrics."""
        from .tune_eval import RESULT_FIELDS, STATUS_NAMES

        out = []
        for i, s in enumerate(self.problem.scenarios):
            r = self.run_scenario(i, x)
            d = dict(zip(RESULT_FIELDS, (float(v) for v in r)))
            d["label"] = s.label
            d["status_name"] = STATUS_NAMES[int(r[0])]
            out.append(d)
        return out


def _python_scenario(p: TuneProblem, s: Scenario, traj, gains, limits) -> np.ndarray:
    """One scenario on the reference model (:mod:`arssmc.core.sim`, float32) -> RESULT_FIELDS vector."""
    from .core.metrics import compute_metrics
    from .core.scenario import Disturbances
    from .tune_eval import CONDITION, DIVERGED, N_RESULT, OK

    spec = p.spec
    ctl = spec.controller
    ov = {k: dict(v) for k, v in ctl.overrides.items()}
    ov.setdefault(p.kind, {})[traj.name] = gains
    spec = dataclasses.replace(spec, controller=dataclasses.replace(ctl, overrides=ov))
    if s.disturbance == "none":
        d = dataclasses.replace(spec.experiment.disturbance, kind="none")
        spec = dataclasses.replace(spec, experiment=dataclasses.replace(spec.experiment, disturbance=d))
    from .core.sim import simulate

    ctl = None
    cref = p.controller_reference(s.trajectory)
    if cref is not None:
        from .core.controllers import make_controller

        c = spec.controller
        dist = Disturbances(spec.experiment.disturbance, traj.name)
        ctl = _GivenReference(make_controller(p.kind, gains, spec.robot, spec.supply, c.anti_windup,
                                              c.period_s, np.float32, dist.psi_rad, dist.lever_m), cref)
    run = simulate(spec, traj, kind=p.kind, dtype=np.float32, duration_s=s.duration_s,
                   controller=ctl)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    out = np.full(N_RESULT, np.nan)
    status, t_bad = OK, math.nan
    if run.status.state != "ok":
        status, t_bad = DIVERGED, float(run.status.time_s)
    if len(run.mu):
        over = np.nonzero((run.mu > np.asarray(limits)[None, :]).any(axis=1))[0]
        if len(over) and (status == OK or run.t[over[0]] <= t_bad):
            status, t_bad = CONDITION, float(run.t[over[0]])
    w = p.weights
    cost = (sum(wj * v for wj, v in zip(w.iae, m.iae)) + w.energy * sum(m.energy_v2s)
            + w.tv * sum(m.tv_v) + w.saturation * m.saturated_fraction)
    out[0], out[1] = status, t_bad
    out[2:5] = m.iae
    out[5:9] = m.energy_v2s
    out[9:13] = m.tv_v
    out[13] = m.saturated_fraction
    out[14:17] = m.mu_max
    out[17] = cost
    out[18] = m.samples
    return out


class _GivenReference:
    """A reference controller that is given a recorded reference instead of the sim's."""

    float32 = True

    def __init__(self, controller, reference: np.ndarray):
        self._c = controller
        self._ref = reference
        self._k = 0

    def reset(self) -> None:
        self._c.reset()
        self._k = 0

    def step(self, meas, ref=None):
        r = self._ref[self._k]
        self._k += 1
        return self._c.step(meas, (tuple(r[0:3]), tuple(r[3:6]), tuple(r[6:9])))


def firmware_references(spec: Spec, kind: str, trajectories: Sequence[str],
                        samples: Sequence[int]) -> list[np.ndarray]:
    """The reference the generated control core computes at samples ``0 .. n-1`` of each trajectory.

    For each trajectory the firmware project of ``spec`` is generated into a temporary
    directory (:func:`arssmc_codegen.generate.generate`), its core built for the host and
    stepped ``n`` times (:class:`arssmc.sil.SilController`, fed the exact reference pose so
    nothing saturates); each row is the core's ``ref_pos, ref_vel, ref_acc`` (float32 values).
    The reference depends on the tick count only, not on the gains, so it is recorded once.
    """
    import tempfile

    from .core.trajectory import load_trajectory

    try:
        from arssmc_codegen.generate import generate

        from .sil import SilBuildError, SilController
    except ImportError as exc:  # pragma: no cover - both are part of the project
        raise TuneError("--reference", f"the firmware reference needs the code generator and "
                                       f"arssmc.sil ({exc}); use --reference model") from None
    rate = spec.controller.rate_hz
    out = []
    for t, n in zip(trajectories, samples):
        traj = load_trajectory(t)
        with tempfile.TemporaryDirectory(prefix="arssmc-tune-ref-") as tmp:
            generate(spec, Path(tmp) / "project", controller_kind=kind, trajectory=t)
            try:
                ctl = SilController(Path(tmp) / "project", build_dir=Path(tmp) / "build")
            except SilBuildError as exc:
                first = str(exc).splitlines()[0]
                raise TuneError("--reference", f"building the firmware core for the host failed "
                                               f"({first}); use --reference model") from None
            ctl.reset()
            arr = np.empty((n, 9))
            for k in range(n):
                pos, vel, _acc = traj.reference(k / rate)
                ctl.step((pos, vel, 0.0))
                rp, rv, ra = ctl.reference()
                arr[k, 0:3], arr[k, 3:6], arr[k, 6:9] = rp, rv, ra
        out.append(arr)
    return out


_WORKER: Objective | None = None  # per worker process, set by the pool initializer


def _init_worker(problem: TuneProblem) -> None:
    global _WORKER
    _WORKER = Objective(problem)


def _work(task: tuple[tuple[float, ...], float]) -> Outcome:
    x, bound = task
    return _WORKER.evaluate(x, bound)


class Evaluator:
    """Batch evaluation over ``jobs`` local processes (1: in this process). Use as a context.
    ``batch``: the points evaluated at once."""

    def __init__(self, problem: TuneProblem, jobs: int = 1):
        self.problem = problem
        self.jobs = self.batch = max(1, int(jobs))
        self._local: Objective | None = None
        self._pool: ProcessPoolExecutor | None = None

    @property
    def local(self) -> Objective:
        if self._local is None:
            self._local = Objective(self.problem)
        return self._local

    def __enter__(self) -> "Evaluator":
        if self.jobs > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.jobs, initializer=_init_worker,
                                             initargs=(self.problem,))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __call__(self, points: list[tuple[float, ...]], bound: float) -> list[Outcome]:
        if self._pool is None:
            return [self.local.evaluate(x, bound) for x in points]
        return list(self._pool.map(_work, [(x, bound) for x in points], chunksize=1))


_DASK_OBJECTIVE: tuple[TuneProblem, Objective] | None = None  # per Dask worker process


def _dask_work(problem: TuneProblem, x: tuple[float, ...], bound: float) -> Outcome:
    """One point on a Dask worker; the worker's :class:`Objective` (its prepared scenarios) is
    built once per problem."""
    global _DASK_OBJECTIVE
    held = _DASK_OBJECTIVE
    if held is None or (held[0] is not problem and held[0].fingerprint() != problem.fingerprint()):
        held = _DASK_OBJECTIVE = (problem, Objective(problem))
    return held[1].evaluate(x, bound)


class DaskEvaluator(Evaluator):
    """Batch evaluation on the engine of ``arssmc robustness`` (:func:`arssmc.robust_engine.dask_client`):
    the running cluster at ``scheduler``, else a ``LocalCluster`` of ``workers`` processes
    (default one per core); ``workers=0``: in this process. A point's outcome depends only on
    the point and the bound, never on the worker that ran it, so a search gives the same
    result on any number of workers. ``batch``: the points evaluated at once (the cluster's
    worker threads). Use as a context."""

    def __init__(self, problem: TuneProblem, scheduler: str | None = None, workers: int | None = None):
        super().__init__(problem, 1)
        self.scheduler = scheduler
        self.workers = workers
        self._client: Any = None
        self._problem_future: Any = None
        self._context: Any = None

    def __enter__(self) -> "DaskEvaluator":
        if self.scheduler is None and self.workers == 0:
            return self
        from .robust_engine import dask_client

        self._context = dask_client(self.scheduler, self.workers)
        self._client = self._context.__enter__()
        try:
            self._problem_future = self._client.scatter(self.problem, broadcast=True)
            self.batch = max(1, sum(self._client.nthreads().values()))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._context is not None:
            self._context.__exit__(*exc)
            self._context = self._client = self._problem_future = None

    def __call__(self, points: list[tuple[float, ...]], bound: float) -> list[Outcome]:
        if self._client is None:
            return [self.local.evaluate(x, bound) for x in points]
        futures = [self._client.submit(_dask_work, self._problem_future, x, bound, pure=False)
                   for x in points]
        return self._client.gather(futures)


# ============================================================================ the output spec
def _plain(v) -> Any:
    """A gain value as TOML writes it: floats (``inf`` for an open bound), lists for vectors."""
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return float(v)


def _toml_table(doc: tomlkit.TOMLDocument, name: str):
    """The table ``name`` (dotted) of ``doc``; :class:`TuneError` when the file has none."""
    t: Any = doc
    for part in name.split("."):
        t = t.get(part) if hasattr(t, "get") else None
        if t is None or not hasattr(t, "item"):
            raise TuneError("--spec", f"table [{name}] is not in the spec file; cannot put the "
                                      "tuned values there")
    return t


def edit_toml_tables(text: str, values: dict[str, dict[str, Any]],
                     comment_out: dict[str, tuple[set[str], str]] | None = None) -> str:
    """Set ``values[table][key]`` in the text of a TOML file, keeping everything else
    (comments, layout, key order; tomlkit).

    An existing key keeps its place, indentation and trailing comment; a missing key is added
    at the end of its table. ``comment_out[table] = (keys, reason)`` replaces those keys by a
    comment ``# key = value  # reason`` at the end of the table. A table the file does not
    have is a :class:`TuneError`.
    """
    doc = tomlkit.parse(text)
    for name, kv in values.items():
        t = _toml_table(doc, name)
        for key, v in kv.items():
            new = tomlkit.item(_plain(v))
            if key in t:
                old = t.item(key).trivia
                new.trivia.indent, new.trivia.comment_ws, new.trivia.comment = old.indent, old.comment_ws, old.comment
            t[key] = new
    for name, (keys, reason) in (comment_out or {}).items():
        t = _toml_table(doc, name)
        for key in [k for k in t if k in keys]:
            old = " ".join(t.item(key).as_string().split())
            t.remove(key)
            t.add(tomlkit.comment(f"{key} = {old}  # {reason}"))
    return tomlkit.dumps(doc)


def tuned_spec_text(problem: TuneProblem, source_text: str, x: Sequence[float],
                    header: Sequence[str] = ()) -> str:
    """The input spec's text with the gains of ``x`` and the tuning rate, and ``header`` on top.

    Where the gains go: one trajectory with an override table -> that table; otherwise the
    base table ``[controller.<kind>]``, and the tuned keys of the chosen trajectories'
    override tables are commented out so that those trajectories run the tuned set. The text
    is checked by loading it: every chosen trajectory must get exactly the evaluated gains.
    """
    p = problem
    c = p.spec.controller
    kind = p.kind
    ov = c.overrides.get(kind, {})
    names = tuple(dict.fromkeys(f for f, _ in p.fields))
    tnames = [p.name(t) for t in p.trajectories]
    if len(tnames) == 1 and tnames[0] in ov:
        target = f"controller.{kind}.overrides.{tnames[0]}"
        comment = {}
    else:
        target = f"controller.{kind}"
        comment = {f"controller.{kind}.overrides.{t}": (set(names), f"tuned: superseded by [{target}]")
                   for t in tnames if t in ov}
    g = p.gains(x, p.trajectories[0])
    values = {target: {f: getattr(g, f) for f in names},
              "controller": {"rate_hz": c.rate_hz, "plant_rate_hz": c.plant_rate_hz}}
    body = [ln for ln in source_text.split("\n")]
    while body and body[0].startswith(HEADER_PREFIX):  # an earlier tune's header
        body.pop(0)
    text = edit_toml_tables("\n".join(body), values, comment)
    text = "".join(f"{HEADER_PREFIX} {h}\n" for h in header) + text
    check = parse_spec(tomllib.loads(text), source="<tuned>")
    for t in p.trajectories:
        got = check.controller.gains_for(kind, p.name(t))
        want = p.gains(x, t)
        if got != want:
            raise RuntimeError(f"tuned spec text does not reproduce the gains of trajectory {t}: "
                               f"{got} != {want}")
    if (check.controller.rate_hz, check.controller.plant_rate_hz) != (c.rate_hz, c.plant_rate_hz):
        raise RuntimeError("tuned spec text does not reproduce the tuning rate")
    return text


# ============================================================================ command line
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
            ("--disturbance", args.disturbance), ("--monte-carlo", args.monte_carlo),
            ("--mc-spread", args.mc_spread if args.monte_carlo else None),
            ("--seed", args.seed if args.monte_carlo else None), ("--duration", args.duration),
            ("--step", args.step), ("--min-step", args.min_step), ("--backend", args.backend),
            ("--reference", args.reference), ("--output-delay", args.output_delay),
            ("--pwm", "" if args.pwm else None),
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

    from .core.profiles import resolve_spec_path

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
        stress=_split(args.stress))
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
            print(f"  {f:<6} = {tomlkit.item(_plain(vals)).as_string()}")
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


def confirm(path: str | Path, problem: TuneProblem, how: str = "model",
            tuned: list[dict] | None = None) -> list[dict]:
    """Run the written spec on each tuned trajectory (nominal robot, the spec's disturbance)
    independently of the tuner's evaluator and print the IAE per axis beside the tuner's.

    ``how``: ``"model"`` (:func:`arssmc.core.sim.simulate`, float32) or ``"sil"`` (the generated
    control core built for the host, :func:`arssmc.sil.closed_loop`). Returns one dict per run.
    """
    import tempfile

    from .core.metrics import compute_metrics
    from .core.sim import simulate

    spec = load_spec(path)
    rows = []
    for t in problem.trajectories:
        dur = next(s.duration_s for s in problem.scenarios if s.trajectory == t)
        if how == "sil":
            from .sil import SilBuildError, SilController, closed_loop

            try:
                from arssmc_codegen.generate import generate

                with tempfile.TemporaryDirectory(prefix="arssmc-tune-") as tmp:
                    generate(spec, Path(tmp) / "project", trajectory=t)
                    ctl = SilController(Path(tmp) / "project", build_dir=Path(tmp) / "build")
                    run = closed_loop(spec, t, ctl, duration_s=dur)
            except (ImportError, SilBuildError) as exc:
                print(f"confirm on SIL skipped: {str(exc).splitlines()[0]}")
                return rows
        else:
            run = simulate(spec, t, dtype=np.float32, duration_s=dur)
        m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
        rows.append({"trajectory": t, "status": run.status.state, "iae": m.iae,
                     "max_abs_u_v": max(m.max_abs_u_v), "energy_v2s": sum(m.energy_v2s)})
    label = "SIL core (host build)" if how == "sil" else "reference model (float32)"
    print(f"confirmed on the {label}, {spec.controller.rate_hz:g} Hz, the spec's disturbance:")
    mine = {d["label"]: d for d in (tuned or [])}
    for r in rows:
        d = next((v for k, v in mine.items() if k.startswith(f"{r['trajectory']}/spec/nominal")), None)
        tun = ""
        if d and d["status_name"] != "ok":
            tun = f"  (tuner: {d['status_name']} at t = {d['t_bad']:.4g} s)"
        elif d:
            tun = f"  (tuner: {d['iae_x']:.4g}, {d['iae_y']:.4g}, {d['iae_phi']:.4g})"
        print(f"  {r['trajectory']}: {r['status']}, IAE (x, y, phi) = ({r['iae'][0]:.4g}, "
              f"{r['iae'][1]:.4g}, {r['iae'][2]:.4g}){tun}, max |u| {r['max_abs_u_v']:.4g} V, "
              f"energy {r['energy_v2s']:.4g} V^2 s")
    return rows


# ---------------------------------------------------------------------------- helpers
def _jnum(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _num_text(v: float) -> str:
    """Shortest text that reads back as ``v`` (``200`` for 200.0)."""
    r = repr(float(v))
    return r[:-2] if r.endswith(".0") else r


def _coef(v: float) -> str:
    return "" if v == 1.0 else f"{v:g} "
