"""Closed-loop model run: sensor -> (estimator) -> controller -> clip -> Newton-Euler plant.

``simulate(spec, trajectory, kind=None, rate_hz=None, dtype=np.float64, duration_s=None)``
returns a :class:`RunResult`. With ``h = 1 / rate_hz`` and ``N = round(duration_s / h)``, at
each control sample ``k = 0 .. N`` (``t_k = k / rate_hz``, so ``t[-1] = N h``, which is
``duration_s`` when the duration is a whole number of periods):

1. the true state (x, y, phi, xd, yd, phid) is checked (non-finite -> diverged);
2. :class:`arssmc.core.sensor.PoseSensor` measures it (pose, plus the velocity with
   ``controller.feedback = "pose_velocity"``; with ``"pose"`` the velocity comes from
   :class:`arssmc.core.estimator.VelocityEstimator` at ``controller.estimator_cutoff_hz``);
3. the controller (:mod:`arssmc.core.controllers`, gains ``spec.controller.gains_for(kind,
   trajectory.name)``) gets ``(pose, vel, F_ex(t_k))`` and the reference at ``t_k`` (through
   the reference shaper, :mod:`arssmc.core.shaper`, when ``controller.shaper.enabled``: in
   the controller's arithmetic; the errors stay those against the reference itself);
4. the commanded voltages ``u_cmd`` are checked, clipped (``supply.saturate``) to ``u``;
5. the plant advances over ``[t_k, t_k + h)`` with ``controller.plant_substeps`` RK4 steps,
   ``u`` held (not after the last sample).

A sample in ``pose_drops`` (its pose lost on the link) is a stale one, as on the board: no law
step (integrators and adaptive gains untouched), the outputs hold (``u_cmd`` and the recorded
sigma, lambda, mu, sigmadot are those of the last sample stepped; all zero before the first),
the reference advances with the sample, and with ``feedback = "pose"`` the estimator keeps its
velocity and predicts the pose by it (:meth:`VelocityEstimator.hold`).

Every sample is recorded (arrays of length ``N + 1`` for a complete run). The initial state is
``trajectory.initial_pose`` at rest. Disturbances: :class:`arssmc.core.scenario.Disturbances` of
``spec.experiment.disturbance`` for the trajectory's name.

Divergence stops the run at the sample where it is detected (``status.state = "diverged"``,
``status.time_s = t_k``, ``status.reason`` names the bound, axis or wheel): a non-finite plant
state or controller output (that sample is not recorded), ``|e_j| = |ref_j - pose_j|`` beyond
``experiment.divergence_error_m`` on any axis (phi in rad against the same number), or
``|u_cmd_i|`` beyond ``experiment.divergence_voltage_v`` (these samples are recorded, then
the run stops). A diverging run never raises and its arrays hold finite numbers only.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from .controllers import ControlOutput, make_controller
from .estimator import VelocityEstimator
from .heading import wrap_pi
from .plant import Plant
from .scenario import Disturbances
from .sensor import PoseSensor
from .shaper import ReferenceShaper
from .spec import Spec
from .trajectory import Trajectory, load_trajectory

AXES = ("x", "y", "phi")
_COLUMNS = (("t", 1), ("pose", 3), ("vel", 3), ("ref", 3), ("ref_vel", 3), ("u_cmd", 4), ("u", 4),
            ("sigma", 3), ("lam", 3), ("mu", 3), ("sigmadot", 3), ("integral", 3), ("ref_ctl", 3))
_OFFSET = {}
_WIDTH = 0
for _name, _w in _COLUMNS:
    _OFFSET[_name] = _WIDTH
    _WIDTH += _w
del _name, _w


@dataclass(frozen=True)
class Status:
    state: str  # "ok" | "diverged"
    time_s: float | None = None  # when it diverged
    reason: str | None = None


@dataclass
class RunResult:
    """One closed-loop run of the model (``board = "model"``). Arrays have one row per sample."""

    spec_name: str
    spec_sha256: str
    board: str
    controller: str
    trajectory: str
    rate_hz: float
    duration_s: float  # requested duration (the arrays stop earlier when diverged)
    t: np.ndarray  # (N,) s
    pose: np.ndarray  # (N, 3) true pose x, y, phi
    vel: np.ndarray  # (N, 3) true world velocity
    ref: np.ndarray  # (N, 3) reference pose
    u_cmd: np.ndarray  # (N, 4) commanded voltages (before the clip)
    u: np.ndarray  # (N, 4) applied voltages
    sigma: np.ndarray  # (N, 3) sliding variable (ARSSMC sigma, ARSMC s, PID 0)
    lam: np.ndarray  # (N, 3) lambda (ARSSMC adapted, ARSMC fixed, PID 0)
    mu: np.ndarray  # (N, 3) mu (PID 0)
    sigmadot: np.ndarray  # (N, 3) ARSSMC sigmadot (others 0)
    status: Status = field(default_factory=lambda: Status("ok"))
    ref_vel: np.ndarray | None = None  # (N, 3) reference velocity
    dtype: str = "float64"
    # (N, 3) the law's integral state after each sample (ARSSMC sigma, ARSMC and PID z, the
    # integral of the error); NaN where not known (a controller without integral_states, a
    # board period without DIAG)
    integral: np.ndarray | None = None
    ref_ctl: np.ndarray | None = None  # (N, 3) the reference pose the controller was given (shaped)

    @property
    def error(self) -> np.ndarray:
        """``ref - pose`` (N, 3)."""
        return self.ref - self.pose

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def format_time_s(t: float) -> str:
    """A run time in seconds as every status text prints it, the table's and the reason's
    alike: up to 6 significant digits (a sample time k/rate is shown exactly, 10.005 not 10.01)."""
    return _fmt(float(t))


def simulate(spec: Spec, trajectory: Trajectory | str | None = None, kind: str | None = None,
             rate_hz: float | None = None, dtype=np.float64,
             duration_s: float | None = None, controller=None, progress=None,
             pose_glitch: tuple[float, tuple[float, float, float]] | None = None,
             pose_drops: Collection[int] = ()) -> RunResult:
    """Run the closed loop of ``spec`` on ``trajectory``; see the module docstring.

    ``controller``: an object with the reference controllers' ``reset()``/``step(meas, ref)``
    interface to use instead of the Python one (the SIL core of the generated firmware).

    ``trajectory``: a :class:`Trajectory`, ``"I"``, ``"II"``, a path, or None
    (``spec.experiment.trajectory``). ``kind`` overrides ``spec.controller.kind``, ``rate_hz``
    the control rate (the plant rate becomes the nearest whole multiple, :meth:`Spec.with_rate`),
    ``duration_s`` the duration (default ``spec.experiment.duration_s`` or the trajectory's).
    ``dtype`` is the controller/estimator arithmetic (float64 or float32); the plant is float64.
    ``progress``: called with the simulated seconds done, every ``PROGRESS_EVERY`` samples.
    ``pose_glitch = (t_s, (dx_m, dy_m, dphi_rad))`` adds the offset to the measured pose of the
    one sample ``k = round(t_s rate)`` (a corrupted sensor reading; the plant is untouched).
    ``pose_drops``: the samples ``k`` whose pose never reaches the controller (module docstring).
    """
    traj = load_trajectory(trajectory if trajectory is not None else spec.experiment.trajectory)
    if rate_hz is not None:
        spec = spec.with_rate(rate_hz)
    kind = kind or spec.controller.kind
    if kind != spec.controller.kind:
        spec = spec.with_controller(kind)
    ctl_spec = spec.controller
    gains = ctl_spec.gains_for(kind, traj.name)
    duration = float(duration_s if duration_s is not None
                     else (spec.experiment.duration_s or traj.duration_s))
    h = ctl_spec.period_s
    n_sub = ctl_spec.plant_substeps
    n_steps = int(round(duration / h))

    dist = Disturbances(spec.experiment.disturbance, traj.name)
    plant = Plant(spec.robot, spec.supply, dist, traj.initial_pose)
    ctl = controller if controller is not None else make_controller(
        kind, gains, spec.robot, spec.supply, ctl_spec.anti_windup, h, dtype, dist.psi_rad, dist.lever_m)
    float32 = bool(getattr(ctl, "float32", False))
    shaper = ReferenceShaper.from_spec(spec, np.float32 if float32 else np.float64)
    sensor: PoseSensor | _GlitchedSensor = PoseSensor(spec.sensor, ctl_spec.feedback)
    if pose_glitch is not None:
        sensor = _GlitchedSensor(sensor, round(pose_glitch[0] * ctl_spec.rate_hz) / ctl_spec.rate_hz,
                                 pose_glitch[1])
    estimator = (VelocityEstimator(ctl_spec.estimator_cutoff_hz, h, dtype)
                 if ctl_spec.feedback == "pose" else None)
    e_max = float(spec.experiment.divergence_error_m)
    u_max = float(spec.experiment.divergence_voltage_v)

    rec = array("d")  # one row of _COLUMNS per sample
    status = Status("ok")
    old = np.seterr(all="ignore") if float32 else None
    try:
        status = _loop(plant, ctl, sensor, estimator, traj, dist, float(ctl_spec.rate_hz), n_sub,
                       n_steps, e_max, u_max, rec, progress, shaper,
                       frozenset(int(k) for k in pose_drops))
    finally:
        if old is not None:
            np.seterr(**old)

    table = np.frombuffer(rec, dtype=np.float64).reshape(-1, _WIDTH)

    def arr(key: str, width: int) -> np.ndarray:
        i = _OFFSET[key]
        a = np.ascontiguousarray(table[:, i:i + width])
        return a if width > 1 else a[:, 0].copy()

    return RunResult(
        spec_name=spec.name, spec_sha256=spec.sha256, board="model", controller=kind,
        trajectory=traj.name, rate_hz=float(ctl_spec.rate_hz), duration_s=duration,
        t=arr("t", 1), pose=arr("pose", 3), vel=arr("vel", 3), ref=arr("ref", 3),
        u_cmd=arr("u_cmd", 4), u=arr("u", 4), sigma=arr("sigma", 3), lam=arr("lam", 3),
        mu=arr("mu", 3), sigmadot=arr("sigmadot", 3), status=status, ref_vel=arr("ref_vel", 3),
        dtype="float32" if float32 else "float64", integral=arr("integral", 3),
        ref_ctl=arr("ref_ctl", 3))


PROGRESS_EVERY = 1000  # samples between two progress calls


class _GlitchedSensor:
    """A sensor whose reading at exactly ``t_s`` is offset by ``offset`` (pose only)."""

    def __init__(self, sensor, t_s: float, offset):
        self._sensor, self._t, self._off = sensor, t_s, tuple(float(v) for v in offset)

    def measure(self, t: float, true_state):
        pose, vel = self._sensor.measure(t, true_state)
        if t == self._t:
            pose = tuple(p + d for p, d in zip(pose, self._off))
        return pose, vel


PI = math.pi


def _heading_reduced(ref):
    """The controller's copy of the reference, its heading reduced to [-pi, pi] (as the board's
    reference table holds it, :func:`arssmc.core.ppoly.reduce_heading`); the recorded reference
    stays continuous."""
    pos, vel, acc = ref
    return (pos[0], pos[1], wrap_pi(pos[2])), vel, acc


HELD_NOTHING = ControlOutput((0.0,) * 4, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
"""The output of a stale sample before any sample was stepped: no drive."""


def stale_output(estimator: VelocityEstimator | None, last: ControlOutput | None) -> ControlOutput:
    """A stale sample (no pose): the estimator holds, the last output holds (no law step)."""
    if estimator is not None:
        estimator.hold()
    return last if last is not None else HELD_NOTHING


def _loop(plant, ctl, sensor, estimator, traj, dist, rate, n_sub, n_steps, e_max, u_max, rec,
          progress=None, shaper=None, drops: frozenset = frozenset()) -> Status:
    """The hot loop (local names only; see the module docstring for the order)."""
    record = rec.extend
    measure = sensor.measure
    estimate = estimator.update if estimator is not None else None
    reference = traj.reference
    shape = shaper.step if shaper is not None else None
    f_ex = dist.f_ex
    step = ctl.step
    integral_states = getattr(ctl, "integral_states", None)
    unknown = (math.nan, math.nan, math.nan)
    advance = plant.advance
    clip = plant.clip
    isfinite = math.isfinite
    h = 1.0 / rate
    last = None
    for k in range(n_steps + 1):
        t = k / rate
        if progress is not None and k % PROGRESS_EVERY == 0:
            progress(t)
        st = plant.state
        x, y, phi, xd, yd, phid = st
        s = x + y + phi + xd + yd + phid
        if s - s != 0.0:
            bad = [n for n, v in zip(("x", "y", "phi", "xd", "yd", "phid"), st) if not isfinite(v)]
            what = ", ".join(bad) if bad else "sum of the state overflows"
            return Status("diverged", t, f"non-finite plant state ({what}) at t = {_fmt(t)} s")
        pose_m, vel_m = measure(t, st)
        ref = reference(t)
        pos = ref[0]
        cref = shape(ref) if shape is not None else ref  # the shaper steps on stale samples too
        cp = cref[0]
        if k in drops:
            out = stale_output(estimator, last)
        else:
            if estimate is not None:
                vel_m = estimate(pose_m)
            out = last = step((pose_m, vel_m, f_ex(t)),
                              cref if -PI <= cp[2] <= PI else _heading_reduced(cref))
        uc = out.u_v
        u1, u2, u3, u4 = float(uc[0]), float(uc[1]), float(uc[2]), float(uc[3])
        su = u1 + u2 + u3 + u4
        sg, lm, mu, sd = out.sigma, out.lam, out.mu, out.sigmadot
        sq = float(sg[0] + sg[1] + sg[2] + lm[0] + lm[1] + lm[2] + mu[0] + mu[1] + mu[2]
                   + sd[0] + sd[1] + sd[2])
        if su - su != 0.0 or sq - sq != 0.0:
            names = [f"u_{i + 1}" for i, v in enumerate((u1, u2, u3, u4)) if not isfinite(v)]
            names += [f"{n}_{a}" for n, vec in (("sigma", sg), ("lambda", lm), ("mu", mu),
                                                 ("sigmadot", sd))
                      for a, v in zip(AXES, vec) if not isfinite(float(v))]
            what = ", ".join(names) if names else "sum of u overflows"
            return Status("diverged", t, f"non-finite controller output ({what}) at t = {_fmt(t)} s")
        reason = None
        ex, ey, ep = pos[0] - x, pos[1] - y, pos[2] - phi
        if abs(ex) > e_max or abs(ey) > e_max or abs(ep) > e_max:
            j = max(range(3), key=lambda i: abs((ex, ey, ep)[i]))
            reason = (f"tracking error |e_{AXES[j]}| = {_fmt(abs((ex, ey, ep)[j]))} exceeds "
                      f"experiment.divergence_error_m = {_fmt(e_max)} at t = {_fmt(t)} s")
        elif abs(u1) > u_max or abs(u2) > u_max or abs(u3) > u_max or abs(u4) > u_max:
            uu = (u1, u2, u3, u4)
            i = max(range(4), key=lambda i: abs(uu[i]))
            reason = (f"commanded voltage |u_{i + 1}| = {_fmt(abs(uu[i]))} V exceeds "
                      f"experiment.divergence_voltage_v = {_fmt(u_max)} at t = {_fmt(t)} s")
        if reason is None and k < n_steps:
            try:
                ua = advance((u1, u2, u3, u4), t, h, n_sub)
            except (ValueError, OverflowError) as exc:  # math domain error on inf (pure Python)
                ua = clip((u1, u2, u3, u4))
                reason = f"plant integration failed ({exc}) on [{_fmt(t)}, {_fmt(t + h)}] s"
        else:
            ua = clip((u1, u2, u3, u4))
        rv = ref[1]
        record((t, x, y, phi, xd, yd, phid, pos[0], pos[1], pos[2], rv[0], rv[1], rv[2],
                u1, u2, u3, u4, *ua, *sg, *lm, *mu, *sd,
                *(integral_states() if integral_states is not None else unknown),
                float(cp[0]), float(cp[1]), float(cp[2])))
        if reason is not None:
            return Status("diverged", t, reason)
    return Status("ok")
