"""Stress cases for bounded control: steps, an over-speed path and single pose glitches.

Each case is a reference (a :class:`arssmc.core.trajectory.PiecewiseLinear` or trajectory I) plus
an optional one-sample pose glitch, run on the model (:func:`arssmc.core.sim.simulate`) with the
divergence limits opened wide (``|e| <= 1000``, ``|u_cmd| <= 1e30 V``: in effect, non-finite values only) so that what is
measured is the law's own behaviour, not the run's stop rule:

- ``step_x_1m``, ``step_y_0.5m``, ``step_phi_90deg``, ``step_phi_180deg``: the robot at rest at
  the origin, the reference holds for 1 s, then steps within one control period and holds
  (10 s in all);
- ``path_2x_3s``: from rest, the reference moves along x at twice the robot's top speed (from
  :func:`arssmc.core.trajcheck.top_speeds`) for 3 s, then holds;
- ``glitch_5m``, ``glitch_100m``: trajectory I, one measured pose at t = 5 s off by 5 m (100 m)
  in x.

:func:`measure` reports per case: ``diverged`` (the run's status, non-finite states or a
commanded voltage beyond 1e4 V), ``peak_error`` (largest |e| of the case's axis after the event,
m or rad; trajectory I's own error included for a glitch), ``t_back_s`` (time from the moment the reference is feasible again -- the end of the
step's period, of the path, the glitch sample -- until the errors enter the nominal band
``|e_x|, |e_y| <= band_m`` and ``|e_phi| <= band_rad`` -- for a glitch, widened to 1.5 times the
largest error of the same run between 1 s and the glitch (:func:`own_band`) -- for the rest of
the run; ``inf``
if they are out of it at the end), ``lam_abs_max`` (max |lambda hat|), ``mu_max`` (max mu hat),
``integral_max`` (the largest integral state: for ARSSMC the integral of the surface, sigma;
for ARSMC and PID the integral of the error, z), ``slope`` fits are in :func:`drift_slope`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .core.sim import simulate
from .core.spec import Spec
from .core.trajectory import PiecewiseLinear, load_trajectory

CASES = ("step_x_1m", "step_y_0.5m", "step_phi_90deg", "step_phi_180deg", "path_2x_3s",
         "glitch_5m", "glitch_100m")
STEP_T_S = 1.0
GLITCH_T_S = 5.0


@dataclass(frozen=True)
class Case:
    name: str
    trajectory: object
    axis: int  # 0 x, 1 y, 2 phi: the axis whose peak error is reported
    t_feasible_s: float  # the reference is feasible from here on
    duration_s: float
    glitch: tuple | None = None  # (t_s, offset3) for simulate(pose_glitch=...)


def make_case(spec: Spec, name: str) -> Case:
    """The case ``name`` (one of :data:`CASES`) for the robot of ``spec``."""
    from .core.trajcheck import top_speeds

    h = spec.controller.period_s
    t1 = STEP_T_S + h
    steps = {"step_x_1m": (0, 1.0), "step_y_0.5m": (1, 0.5), "step_phi_90deg": (2, math.pi / 2),
             "step_phi_180deg": (2, math.pi)}
    if name in steps:
        axis, size = steps[name]
        end = [0.0, 0.0, 0.0]
        end[axis] = size
        wp = [[0.0, 0.0, 0.0, 0.0], [STEP_T_S, 0.0, 0.0, 0.0], [t1, *end]]
        return Case(name, PiecewiseLinear(name, wp, duration_s=10.0), axis, t1, 10.0)
    if name == "path_2x_3s":
        v = 2.0 * top_speeds(spec)[0]
        wp = [[0.0, 0.0, 0.0, 0.0], [3.0, 3.0 * v, 0.0, 0.0]]
        return Case(name, PiecewiseLinear(name, wp, duration_s=15.0), 0, 3.0, 15.0)
    if name in ("glitch_5m", "glitch_100m"):
        size = 5.0 if name == "glitch_5m" else 100.0
        t = round(GLITCH_T_S / h) * h
        return Case(name, load_trajectory("I"), 0, t, 15.0, (t, (size, 0.0, 0.0)))
    raise ValueError(f"case: expected one of {', '.join(CASES)}, got {name!r}")


class _Recorder:
    """Wraps a reference controller; keeps the largest integral state after each step."""

    def __init__(self, ctl):
        self.ctl = ctl
        self.float32 = ctl.float32
        self.integral_max = 0.0

    def reset(self):
        self.ctl.reset()
        self.integral_max = 0.0

    def step(self, meas, ref):
        out = self.ctl.step(meas, ref)
        z = self.ctl.integral_states()
        m = max(abs(float(v)) for v in z)
        if m > self.integral_max or not math.isfinite(m):
            self.integral_max = m
        return out


def wide_limits(spec: Spec) -> Spec:
    """``spec`` with the run's divergence limits opened (|e| 1000 m, |u_cmd| 1e30 V)."""
    return replace(spec, experiment=replace(spec.experiment, divergence_error_m=1000.0,
                                            divergence_voltage_v=1.0e30))


def run_case(spec: Spec, kind: str, case: Case, dtype=np.float64):
    """``(RunResult, integral_max)`` of ``case`` for controller ``kind`` on the model."""
    from .core.controllers import make_controller
    from .core.scenario import Disturbances

    s = wide_limits(spec)
    if case.glitch is None:  # the paper's disturbance windows belong to trajectories I and II
        s = replace(s, experiment=replace(s.experiment, disturbance=replace(s.experiment.disturbance, kind="none")))
    if kind != s.controller.kind:
        s = s.with_controller(kind)
    dist = Disturbances(s.experiment.disturbance, case.trajectory.name)
    ctl = make_controller(kind, s.controller.gains_for(kind, case.trajectory.name), s.robot, s.supply,
                          s.controller.anti_windup, s.controller.period_s, dtype, dist.psi_rad,
                          dist.lever_m)
    rec = _Recorder(ctl)
    res = simulate(s, case.trajectory, kind=kind, dtype=dtype, duration_s=case.duration_s,
                   controller=rec, pose_glitch=case.glitch)
    return res, rec.integral_max


def measure(spec: Spec, kind: str, name: str, dtype=np.float64, band_m: float = 0.01,
            band_rad: float = 0.02) -> dict:
    """The figures of one case (module docstring); the nominal band of a glitch: :func:`own_band`."""
    case = make_case(spec, name)
    res, zmax = run_case(spec, kind, case, dtype)
    return summarize(res, case, zmax, own_band(res, case, band_m, band_rad))


def own_band(res, case: Case, band_m: float = 0.01, band_rad: float = 0.02) -> tuple[float, float, float]:
    """``(band_x, band_y, band_phi)`` of a run of ``case`` (see :func:`measure`): for a glitch,
    per axis at least 1.5 times the largest error of the same run on ``[1 s, t_glitch)``."""
    base = np.array([band_m, band_m, band_rad])
    if case.glitch is None:
        return tuple(float(v) for v in base)
    before = (res.t >= 1.0) & (res.t < case.glitch[0] - 1e-12)
    e = np.max(np.abs(res.ref - res.pose)[before], axis=0)
    return tuple(float(v) for v in np.maximum(base, 1.5 * e))


def summarize(res, case: Case, integral_max: float, band=(0.01, 0.01, 0.02)) -> dict:
    """The figures of a run of ``case`` (module docstring); ``res`` from the model or a board;
    ``band`` = the nominal band (m, m, rad)."""
    e = res.ref - res.pose
    t = res.t
    after = t >= case.t_feasible_s - 1e-12
    peak = float(np.max(np.abs(e[t >= (case.glitch[0] if case.glitch else STEP_T_S) - 1e-12, case.axis])))
    out_band = (np.abs(e[:, 0]) > band[0]) | (np.abs(e[:, 1]) > band[1]) | (np.abs(e[:, 2]) > band[2])
    idx = np.nonzero(out_band & after)[0]
    complete = res.status.state == "ok" and len(t) and t[-1] >= case.duration_s - 1e-9
    if not complete or (len(idx) and idx[-1] == len(t) - 1):
        t_back = math.inf
    elif len(idx) == 0:
        t_back = 0.0
    else:
        t_back = float(t[idx[-1] + 1] - case.t_feasible_s)
    # NaN: a period the board sent no DIAG for (not measured); an infinity is a diverged estimate
    finite = not (np.any(np.isinf(res.lam)) or np.any(np.isinf(res.mu)))
    measured = len(t) and not np.all(np.isnan(res.lam))
    return {
        "case": case.name, "controller": res.controller,
        # integral_max nan: not known (a board that sends no integral state)
        "diverged": res.status.state != "ok" or not finite or math.isinf(integral_max),
        "reason": res.status.reason if res.status.state != "ok" else "",
        "peak_error": peak, "t_back_s": t_back,
        "lam_abs_max": float(np.nanmax(np.abs(res.lam))) if measured else math.nan,
        "mu_max": float(np.nanmax(res.mu)) if measured else math.nan,
        "integral_max": float(integral_max),
    }


def drift_slope(t, values) -> float:
    """Least-squares slope (per second) of ``values`` against ``t`` (one axis)."""
    t = np.asarray(t, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    return float(np.polyfit(t, v, 1)[0])
