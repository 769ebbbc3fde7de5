"""The tuner's generalised pattern search over a box, and its resumable checkpoint.

:func:`pattern_search` minimises over the box of its parameters. Every parameter
(:class:`Param`) is mapped to ``[0, 1]`` (linearly, or by its logarithm when ``log``: gains
that span decades); the poll set is the coordinate basis ``+-step e_i`` around the incumbent
(projected onto the box), polled *opportunistically* in a fixed order that puts the last
successful direction first. A poll that finds a better point moves there and doubles the mesh
size (``expand``, capped at ``max_step``); a poll that fails halves it (``contract``). One
poll = one iteration; the search stops after ``iterations`` polls or when the mesh size drops
below ``min_step``. Decoded points are rounded to ``digits`` significant digits, so what the
spec file records is exactly what was evaluated.

Points are compared by :meth:`Outcome.rank`: any feasible point beats any infeasible one;
infeasible points are ranked by their violation (so a search can start infeasible).
Candidates are evaluated in batches (``batch``, e.g. the number of processes) and the *first*
better point in poll order wins, so the path does not depend on the batch size. A
:class:`Checkpoint` (JSON lines: a header, then one line per finished evaluation) makes an
interrupted search resumable: the search restarts from its start, answering every point it
has already evaluated from the file, and so reaches the same result.

The search knows nothing of gains or specs: the evaluator it is given
(:data:`BatchEvaluate`) returns one :class:`Outcome` per point.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..core.errors import SpecError

CHECKPOINT_SCHEMA = "arssmc.tune-checkpoint/1"


class TuneError(SpecError):
    """An invalid tuning request (bounds, weights, checkpoint); names the option."""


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
        return {"feasible": self.feasible, "cost": json_value(self.cost), "violation": self.violation,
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


def json_value(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v
