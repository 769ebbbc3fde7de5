"""The objective of a :class:`~arssmc.tune.problem.TuneProblem`, evaluated in this process.

:class:`Objective` prepares the problem's scenarios once and evaluates points: each scenario
gives a ``RESULT_FIELDS`` vector (:mod:`arssmc.tune_eval`), the point's
:class:`~arssmc.tune.search.Outcome` is the
mean cost over the scenarios, or infeasible with its violation (the mean over the scenarios
of ``1 - t_bad / T``: how early it failed). With a finite bound (a feasible incumbent's cost)
runs stop as soon as their partial cost reaches it (pruning).

Backends (``problem.backend``): ``"numba"`` (:mod:`arssmc.tune_eval`, the whole closed loop
compiled, no per-step Python; ARSSMC; Monte-Carlo plants, board-like actuation and stress
cases) and ``"python"`` (the reference model, :mod:`arssmc.core.sim`, float32; any controller
kind, slow). With ``reference="firmware"`` the compiled loop performs the core's float32
operations (the reference controllers' float32 path, its ``sincos32``), so its runs equal the
SIL runs of the core bit for bit (``tests/test_tune.py``, SIL tier).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from .problem import AXES, Scenario, TuneProblem
from .reference import GivenReference
from .search import Outcome


class Objective:
    """Evaluates points of a :class:`TuneProblem` in this process (scenarios prepared once)."""

    def __init__(self, problem: TuneProblem):
        from ..core.trajectory import load_trajectory

        self.problem = problem
        self._traj = {t: load_trajectory(t) for t in problem.trajectories}
        self._prep: dict[int, Any] = {}
        if problem.backend == "numba":
            from .. import tune_eval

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
                    from ..core.plant import plant_params
                    from ..core.scenario import Disturbances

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
        from .. import stress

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
        from ..tune_eval import CONDITION, DIVERGED, PRUNED, STATUS_NAMES

        p = self.problem
        n = len(p.scenarios)
        budget = n * bound
        acc = 0.0
        viol = 0.0
        notes = []
        iae: dict[str, dict[float, np.ndarray]] = {}  # per Scenario.group: output delay -> IAE
        for i, s in enumerate(p.scenarios):
            r = self.run_scenario(i, x, budget - acc if math.isfinite(budget) else math.inf)
            st = int(r[0])
            if st == PRUNED:
                return Outcome(True, bound, pruned=True, note=f"pruned in {s.label}")
            if st in (DIVERGED, CONDITION):
                what = p.condition_text() if st == CONDITION else STATUS_NAMES[st]
                note = f"{s.label}: {what} at t = {r[1]:.4g} s"
                if math.isfinite(bound):  # worse than the feasible incumbent: no need to go on
                    return Outcome(True, bound, pruned=True, note=note)
                viol += 1.0 - min(max(r[1] / s.duration_s, 0.0), 1.0) + 1e-9
                notes.append(note)
                continue
            acc += float(r[17])
            if acc >= budget:
                return Outcome(True, bound, pruned=True, note=f"pruned after {s.label}")
            iae.setdefault(s.group, {})[s.output_delay] = r[2:5].copy()
        if not notes and p.delay_iae_ratio is not None:
            notes, viol = self._delay_notes(iae)
        if not notes and p.stress:
            notes = self._stress_notes(x)
            viol = float(len(notes))
        if notes:
            more = " ..." if len(notes) > 2 else ""
            return Outcome(False, math.nan, viol / n, note="; ".join(notes[:2]) + more)
        return Outcome(True, acc / n)

    def _delay_notes(self, iae: dict[str, dict[float, np.ndarray]]) -> tuple[list[str], float]:
        """Where an axis's IAE at the largest output delay exceeds ``delay_iae_ratio`` times its
        IAE at the smallest, and the violation (the sum of the relative excesses)."""
        limit = self.problem.delay_iae_ratio
        notes, viol = [], 0.0
        for group, by_delay in iae.items():
            lo, hi = min(by_delay), max(by_delay)
            ratio = by_delay[hi] / np.maximum(by_delay[lo], 1e-300)
            for j in np.nonzero(ratio > limit)[0]:
                notes.append(f"{group}: IAE {AXES[j]} at {hi:g} periods {ratio[j]:.3g}x that at {lo:g} "
                             f"(limit {limit:g}x)")
                viol += float(ratio[j] / limit - 1.0)
        return notes, viol

    def _stress_notes(self, x: Sequence[float]) -> list[str]:
        """The stress cases ``x`` diverges on (or violates the sampled-data condition on)."""
        from ..tune_eval import CONDITION, DIVERGED, STATUS_NAMES

        p = self.problem
        gains = p.gains(x, p.trajectories[0])
        notes = []
        for name, (_, prep) in zip(p.stress, self._stress):
            r = self._te.run(prep, gains, p.limits(gains, headroom=False), p.weights.vector(), math.inf)
            if int(r[0]) in (DIVERGED, CONDITION):
                notes.append(f"stress {name}: {STATUS_NAMES[int(r[0])]} at t = {r[1]:.4g} s")
        return notes

    def details(self, x: Sequence[float]) -> list[dict]:
        """Full runs of ``x``: per scenario its label, status and metrics."""
        from ..tune_eval import RESULT_FIELDS, STATUS_NAMES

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
    from ..core.metrics import compute_metrics
    from ..core.scenario import Disturbances
    from ..tune_eval import CONDITION, DIVERGED, N_RESULT, OK

    spec = p.spec
    ctl = spec.controller
    ov = {k: dict(v) for k, v in ctl.overrides.items()}
    ov.setdefault(p.kind, {})[traj.name] = gains
    spec = dataclasses.replace(spec, controller=dataclasses.replace(ctl, overrides=ov))
    if s.disturbance == "none":
        d = dataclasses.replace(spec.experiment.disturbance, kind="none")
        spec = dataclasses.replace(spec, experiment=dataclasses.replace(spec.experiment, disturbance=d))
    from ..core.sim import simulate

    ctl = None
    cref = p.controller_reference(s.trajectory)
    if cref is not None:
        from ..core.controllers import make_controller

        c = spec.controller
        dist = Disturbances(spec.experiment.disturbance, traj.name)
        ctl = GivenReference(make_controller(p.kind, gains, spec.robot, spec.supply, c.anti_windup,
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
