"""The tuning problem of a spec: which gains, over which scenarios, under which objective.

:class:`TuneProblem` (built and checked by :func:`build_problem`): per-axis gains of one
controller kind over a set of scenarios (trajectories x disturbance scenarios x plants: the
nominal robot plus optional Monte-Carlo parameter errors of mass, inertia, friction and the
motor constants alpha, beta, from a fixed seed; optionally x output delays), controller in
float32 at the target rate. The cost of a candidate is the mean over the scenarios of
``sum_j w_j IAE_j + w_energy sum_i E_i + w_tv sum_i TV_i + w_saturation sat_fraction``
(:class:`Weights`; IAE per axis, the paper's tracking error norm, in m s and rad s; control
energy in V^2 s; total variation in V; the share of saturated samples). A candidate is
*infeasible* when a run diverges (the simulator's rules) or breaks the sampled-data condition
at the target rate (docs/paper.md): ``mu_j`` must stay below ``2 delta_j / (kd_j h) / margin``
on every axis over the whole run (:meth:`TuneProblem.limits`); optional stress cases
(:mod:`arssmc.stress`) must not diverge either; with ``mu_headroom`` F, ``mu_j`` must stay below
``F mu_max_j`` (an adaptive gain that settles inside its projection, not at its cap); with
``delay_iae_ratio`` R and several output delays, no axis's IAE at the largest delay may exceed R
times its IAE at the smallest (gains that keep their tracking when the link is slower).

``reference``: ``"model"`` gives the controller the float32 of the exact reference;
``"firmware"`` the reference the generated core computes itself (:mod:`arssmc.tune.reference`).
The problem is data; :mod:`arssmc.tune.objective` evaluates it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .. import __version__
from ..core.spec import Robot, Spec
from .reference import firmware_references
from .search import Param, TuneError, json_value

# the gains tuned by default (the paper's law), and those --params may name besides (the
# adaptation's starting values and its leakage)
DEFAULT_TUNED = {"arssmc": ("kp", "ki", "kd", "kappa", "rho", "gamma", "delta"),
                 "arsmc": ("kp", "ki", "kd", "lam", "gamma", "delta"),
                 "pid": ("kp", "ki", "kd")}
TUNABLE = {"arssmc": (*DEFAULT_TUNED["arssmc"], "lambda0", "mu0", "leakage"),
           "arsmc": (*DEFAULT_TUNED["arsmc"], "mu0", "leakage"),
           "pid": DEFAULT_TUNED["pid"]}
AXES = ("x", "y", "phi")
# bounds of a gain that starts at 0 (a log-scaled parameter needs a positive lower bound)
FALLBACK_BOUNDS = (1e-4, 1e2)
DEFAULT_SPAN = 100.0  # default bounds: start / 100 .. start * 100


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
    def group(self) -> str:
        """The label without the output delay: the scenarios that differ only in it."""
        plant = "nominal" if self.plant == 0 else f"mc{self.plant}"
        return f"{self.trajectory}/{self.disturbance}/{plant}"

    @property
    def label(self) -> str:
        return self.group + (f"/delay{self.output_delay:g}" if self.output_delay else "")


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
    mu_headroom: float | None = None  # infeasible once mu_j > mu_headroom mu_max_j (None: off)
    delay_iae_ratio: float | None = None  # infeasible if IAE(largest delay) > this x IAE(smallest)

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

    def limits(self, gains, headroom: bool = True) -> tuple[float, float, float]:
        """Largest admissible mu per axis: ``2 delta / (kd h) / margin`` (inf for PID), and with
        ``headroom`` below ``mu_headroom mu_max`` (a run crossing it is infeasible from then on,
        so the violation says how early)."""
        if self.kind == "pid":
            return (math.inf,) * 3
        h = self.period_s
        sd = [2.0 * d / (k * h) / self.margin for d, k in zip(gains.delta, gains.kd)]
        if headroom and self.mu_headroom is not None:
            sd = [min(v, self.mu_headroom * m) for v, m in zip(sd, gains.mu_max)]
        return (sd[0], sd[1], sd[2])

    def condition_text(self) -> str:
        """What a run that leaves :meth:`limits` broke."""
        return ("sampled-data condition violated" if self.mu_headroom is None else
                f"sampled-data condition violated or mu hat over {self.mu_headroom:g} mu_max")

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
            **({"mu_headroom": self.mu_headroom} if self.mu_headroom is not None else {}),
            **({"delay_iae_ratio": self.delay_iae_ratio} if self.delay_iae_ratio is not None else {}),
        }

    def fingerprint(self) -> str:
        text = json.dumps(self.describe(), sort_keys=True, default=json_value)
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
                + (f", or max mu_j > {self.mu_headroom:g} mu_max_j on some axis (headroom of the "
                   "adaptive gain)" if self.mu_headroom is not None else "")
                + (f", or an axis's IAE at {max(self.output_delays):g} periods of output delay exceeds "
                   f"{self.delay_iae_ratio:g}x its IAE at {min(self.output_delays):g}"
                   if self.delay_iae_ratio is not None else "")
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
                  stress: Sequence[str] = (), mu_headroom: float | None = None,
                  delay_iae_ratio: float | None = None) -> TuneProblem:
    """A :class:`TuneProblem` for ``spec`` (see the module docstring).

    ``fields``: gain names to tune (default: the law's, :data:`DEFAULT_TUNED`; any of
    :data:`TUNABLE`), each on the
    three axes. ``bounds``: ``{"kp": (lo, hi), "kp.y": (lo, hi), ...}`` (default: start / 100 ..
    start * 100). ``linear``: fields searched on a linear scale (default: all log-scaled).
    ``disturbances``: "spec" and/or "none". ``monte_carlo``: number of perturbed plants added
    to the nominal one; each of mass, inertia, friction x/y/z, alpha, beta is scaled by a factor
    drawn uniformly from ``1 +- mc_spread`` (``numpy.random.default_rng(mc_seed)``).
    ``reference``: ``"model"`` gives the controller ``float32(trajectory.reference(t))``;
    ``"firmware"`` gives it the reference the generated firmware core computes itself (float32,
    from its tick count), recorded once from the core's host build (needs a C++ compiler, see
    :func:`~arssmc.tune.reference.firmware_references`), so candidates see the float32 reference noise the board sees.
    ``output_delay`` (periods; several values: each is a scenario, for gains that stand an
    uncertain latency) and ``pwm``: board-like actuation, see :func:`arssmc.tune_eval.prepare`
    (numba backend only).
    """
    from ..core.trajectory import load_trajectory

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
    if mu_headroom is not None and not 0.0 < mu_headroom <= 1.0:
        raise TuneError("--mu-headroom", f"expected a fraction in (0, 1], got {mu_headroom:g}")
    if mu_headroom is not None and kind == "pid":
        raise TuneError("--mu-headroom", "PID has no adaptive gain")
    if not margin >= 1.0:
        raise TuneError("--margin", f"expected a factor >= 1, got {margin:g}")
    trajs = tuple(dict.fromkeys(trajectories))
    if not trajs:
        raise TuneError("--trajectory", "expected at least one trajectory")
    names = tuple(fields) if fields else DEFAULT_TUNED[kind]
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
    if delay_iae_ratio is not None and (len(delays) < 2 or not delay_iae_ratio >= 1.0):
        raise TuneError("--delay-iae-ratio", f"expected a factor >= 1 and two or more --output-delay "
                                             f"values, got {delay_iae_ratio:g} with delays "
                                             f"{', '.join(f'{d:g}' for d in delays)}")
    if (any(delays) or pwm) and backend != "numba":
        raise TuneError("--output-delay" if any(delays) else "--pwm",
                        "board-like actuation needs the numba backend")
    if monte_carlo and backend != "numba":
        raise TuneError("--monte-carlo", "Monte-Carlo plants need the numba backend (the reference "
                                         "model's plant always simulates the spec's robot)")
    if monte_carlo:
        if not 0 <= mc_spread < 1:
            raise TuneError("--mc-spread", f"expected a fraction in [0, 1), got {mc_spread:g}")
        from ..robust_sample import perturbed_robots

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
    from ..stress import CASES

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
                          output_delays=delays, pwm=bool(pwm), stress=stress,
                          mu_headroom=None if mu_headroom is None else float(mu_headroom),
                          delay_iae_ratio=None if delay_iae_ratio is None else float(delay_iae_ratio))
    return problem


def _coef(v: float) -> str:
    return "" if v == 1.0 else f"{v:g} "
