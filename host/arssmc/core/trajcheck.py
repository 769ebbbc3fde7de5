"""Reference feasibility: the spec's robot run backwards along a reference (inverse dynamics).

For the nominal model ``qdd = f(q, qd) + g(phi) u`` (:mod:`arssmc.core.kinematics`; the measured
``F_ex`` of the spec's disturbance included -- none for a trajectory the paper's windows do not
cover -- the unknown ``xi`` not), the wheel voltages that make
the robot follow the reference exactly are ``u = g+(phi_r) (qdd_r - f(q_r, qd_r))`` and its
wheel speeds ``thetadot = W v_r / R`` (``v_r`` the reference's body velocity). At each control
sample ``t_k = k h`` of the spec's rate:

- ``qd_r``, ``q_r`` are the reference's; ``qdd_r`` is the reference's own acceleration for an
  analytic trajectory, and for a piecewise-linear one the change of its velocity over the
  period, ``(qd_r(t_{k+1}) - qd_r(t_k)) / h`` (a corner is a velocity step the robot has one
  period to make);
- with the reference shaper on (``controller.shaper.enabled``, :mod:`arssmc.core.shaper`) the
  reference judged is the shaped one the controller is given (float64): its pose and velocity,
  and as acceleration the shaper's own (the change of its velocity over the next period for a
  piecewise-linear reference, which also counts the shaper's return onto the reference);
- the reference is *infeasible* at ``t_k`` when some ``|u_i| > supply.voltage_v`` (the voltage
  includes the back-EMF of the wheel's speed, so a reference too fast for the supply fails
  here too) or some ``|thetadot_i|`` exceeds the free-running wheel speed on the supply,
  ``alpha V / (beta R)``.

:func:`check` returns a :class:`Feasibility`; :func:`top_speeds` the steady top speeds along
x, y and phi; :func:`warn_infeasible` is what ``generate``, ``hil`` and ``timing`` run first
(a warning on stderr; with ``--strict`` an infeasible reference is an error, exit 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kinematics import f_vector, g_pinv_apply, wheel_rim_speeds, body_from_world
from .scenario import Disturbances
from .errors import SpecError
from .shaper import ReferenceShaper
from .spec import Spec
from .trajectory import Trajectory, load_trajectory


@dataclass(frozen=True)
class Feasibility:
    trajectory: str
    supply_v: float
    free_speed_rad_s: float  # wheel speed at which the supply's voltage is all back-EMF
    t: np.ndarray  # (N + 1,) s
    u_v: np.ndarray  # (N + 1, 4) wheel voltages needed
    wheel_rad_s: np.ndarray  # (N + 1, 4) wheel speeds needed
    shaped: bool = False  # the reference judged is the shaper's output

    @property
    def max_voltage(self) -> tuple[float, float, int]:
        """(max |u| in V, its time in s, its wheel 1..4)."""
        k, i = np.unravel_index(int(np.argmax(np.abs(self.u_v))), self.u_v.shape)
        return float(abs(self.u_v[k, i])), float(self.t[k]), int(i) + 1

    @property
    def max_speed(self) -> tuple[float, float, int]:
        """(max |thetadot| in rad/s, its time in s, its wheel 1..4)."""
        k, i = np.unravel_index(int(np.argmax(np.abs(self.wheel_rad_s))), self.wheel_rad_s.shape)
        return float(abs(self.wheel_rad_s[k, i])), float(self.t[k]), int(i) + 1

    @property
    def failure(self) -> tuple[float, int, str] | None:
        """(time in s, wheel 1..4, what) of the first infeasible sample, or None."""
        bad_u = np.abs(self.u_v) > self.supply_v
        bad_w = np.abs(self.wheel_rad_s) > self.free_speed_rad_s
        bad = bad_u | bad_w
        rows = np.nonzero(bad.any(axis=1))[0]
        if len(rows) == 0:
            return None
        k = int(rows[0])
        i = int(np.argmax(bad[k]))
        if bad_u[k, i]:
            what = f"needs {abs(self.u_v[k, i]):.3g} V of a {self.supply_v:g} V supply"
        else:
            what = (f"needs {abs(self.wheel_rad_s[k, i]):.3g} rad/s, above the free-running "
                    f"{self.free_speed_rad_s:.3g} rad/s")
        return float(self.t[k]), i + 1, what

    @property
    def feasible(self) -> bool:
        return self.failure is None

    def report(self) -> str:
        """Lines for the terminal."""
        umax, ut, ui = self.max_voltage
        wmax, wt, wi = self.max_speed
        what = "shaped reference of trajectory" if self.shaped else "trajectory"
        lines = [f"{what} {self.trajectory}: max |u| = {umax:.3g} V (wheel {ui}, t = {ut:.4g} s) "
                 f"of {self.supply_v:g} V; max |wheel speed| = {wmax:.3g} rad/s (wheel {wi}, "
                 f"t = {wt:.4g} s) of {self.free_speed_rad_s:.3g} rad/s free-running"]
        f = self.failure
        if f is None:
            lines.append("feasible: the supply covers the reference at every sample")
        else:
            n = int(np.count_nonzero((np.abs(self.u_v) > self.supply_v).any(axis=1)
                                     | (np.abs(self.wheel_rad_s) > self.free_speed_rad_s).any(axis=1)))
            lines.append(f"INFEASIBLE: first at t = {f[0]:.4g} s, wheel {f[1]} {f[2]} "
                         f"({n} of {len(self.t)} samples infeasible)")
        return "\n".join(lines)


def free_speed_rad_s(spec: Spec) -> float:
    """Free-running wheel speed on the supply, ``alpha V / (beta R)`` (rad/s)."""
    r = spec.robot
    return r.alpha_n_per_v * spec.supply.voltage_v / (r.beta_kg_per_s * r.wheel_radius_m)


def _needs(spec: Spec, pos, vel, acc, fex: float, psi: float, lever: float):
    r = spec.robot
    fx, fy, fp = f_vector(pos, vel, r, fex, psi, lever)
    u = g_pinv_apply(pos[2], (acc[0] - fx, acc[1] - fy, acc[2] - fp), r)
    vxr, vyr = body_from_world(pos[2], vel[0], vel[1])
    rim = wheel_rim_speeds((vxr, vyr, vel[2]), r.lever_m)
    return u, tuple(v / r.wheel_radius_m for v in rim)


def check(spec: Spec, traj: Trajectory, duration_s: float | None = None) -> Feasibility:
    """Inverse dynamics of ``spec``'s robot along ``traj`` at the spec's control rate."""
    h = spec.controller.period_s
    duration = float(duration_s if duration_s is not None else (spec.experiment.duration_s or traj.duration_s))
    n = int(round(duration / h))
    try:
        dist = Disturbances(spec.experiment.disturbance, traj.name)
    except SpecError:  # the paper's windows belong to trajectories I and II: no measured F_ex
        dist = Disturbances.none()
    piecewise = traj.segments() is not None
    shaper = ReferenceShaper.from_spec(spec)
    reference = traj.reference if shaper is None else (lambda tk: shaper.step(traj.reference(tk)))
    t = np.arange(n + 1) * h
    u = np.empty((n + 1, 4))
    w = np.empty((n + 1, 4))
    nxt = reference(0.0)
    for k in range(n + 1):
        pos, vel, acc = nxt
        nxt = reference((k + 1) * h)
        if piecewise:
            acc = ((nxt[1][0] - vel[0]) / h, (nxt[1][1] - vel[1]) / h, (nxt[1][2] - vel[2]) / h)
        u[k], w[k] = _needs(spec, pos, vel, acc, dist.f_ex(k * h), dist.psi_rad, dist.lever_m)
    return Feasibility(traj.name, float(spec.supply.voltage_v), free_speed_rad_s(spec), t, u, w,
                       shaper is not None)


def top_speeds(spec: Spec) -> tuple[float, float, float]:
    """Steady top speeds (m/s, m/s, rad/s) along world x, y and phi at phi = 0 on the supply."""
    out = []
    for j in range(3):
        vel = [0.0, 0.0, 0.0]
        vel[j] = 1.0
        u, w = _needs(spec, (0.0, 0.0, 0.0), vel, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0)
        per_unit = max(max(abs(v) for v in u) / spec.supply.voltage_v,
                       max(abs(v) for v in w) / free_speed_rad_s(spec))
        out.append(1.0 / per_unit if per_unit > 0 else math.inf)
    return (out[0], out[1], out[2])


def warn_infeasible(spec: Spec, trajectories, strict: bool, stream=None) -> int:
    """Check each trajectory (a :class:`Trajectory` or a name/path); print a warning to
    ``stream`` (stderr) for each infeasible one; 2 if one is and ``strict``, else 0."""
    import sys

    stream = stream if stream is not None else sys.stderr
    bad = False
    for t in trajectories:
        traj = load_trajectory(t) if not isinstance(t, Trajectory) else t
        f = check(spec, traj)
        fail = f.failure
        if fail is not None:
            bad = True
            word = "error" if strict else "warning"
            print(f"{word}: trajectory {traj.name} is infeasible for spec {spec.name!r} on its "
                  f"{spec.supply.voltage_v:g} V supply: first at t = {fail[0]:.4g} s, wheel {fail[1]} "
                  f"{fail[2]} (arssmc trajectory check --spec ... --trajectory {traj.name})", file=stream)
    return 2 if bad and strict else 0

