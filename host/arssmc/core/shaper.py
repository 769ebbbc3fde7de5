"""Reference shaper: the reference the controller is given, bounded in speed and acceleration.

A reference the motors cannot follow (a step of the pose, a corner where the velocity steps, a
path faster than the robot) makes any controller wind up: the error grows while the output is
saturated, the integral states and the adaptive estimates take it in, and the robot overshoots
once the reference is reachable again. With ``[controller.shaper] enabled = true`` the board
(and the model) pass the reference through this stage after evaluating it: per axis j, a double
integrator with a piecewise-constant acceleration ``|a| <= accel_max_j`` and a speed
``|v| <= speed_max_j`` that follows the reference exactly while the reference keeps inside those
limits, and otherwise approaches it as fast as the limits allow. The controller then tracks a
reference the motors can follow, and so the error, the integral of the surface and the
adaptation stay small. The errors the tools report stay those against the reference itself.

Per axis, with the raw reference ``(pr, vr, ar)`` of sample k, the shaper's last output
``(p, v, a)``, ``h`` the period, ``V = speed_max``, ``A = accel_max``, ``K = A / V``:

    first sample after a reset:  p = pr; v = clip(vr, V); a = clip(ar, A)
    otherwise:
        pp = p + h v [+ (h^2/2) a];  vp = v [+ h a]     # [..]: only when a is not +0
        dp = pr - pp (the heading's modulo 2 pi);  dv = vr - vp
        if |vr| <= V and |ar| <= A and |dp| <= A h^2 and |dv| <= A h:
            p, v, a = pr, vr, ar                          # follow the reference
        else:
            vd = clip(vr + K dp, V)                       # the velocity to be at
            a  = clip(vd - vp, A h) (1/h)                 # the acceleration over the next period
            p, v = pp, vp

and the output of the sample is ``(p, v, a)``. ``clip(x, t)`` bounds the magnitude by t. The
acceleration is the one the reference has over the next period, so the controller's
feed-forward and the next prediction agree. In the approach ``vd = vr + K dp`` the speed
towards a standing target, ``K |dp|``, needs a deceleration ``K |v| <= K V = A`` as the error
shrinks, so a step is followed by an acceleration at ``A``, a cruise at ``V`` and an
exponential approach at the rate ``K`` without overshoot; once the shaped reference is within
one period's worth of the limits of the reference (``A h^2`` in position, ``A h`` in velocity)
it takes the reference again. The shaper is a function of the reference's samples alone (not
of the robot's state), so it can be computed ahead of a run (the tuner does).

Default limits (:func:`shaper_limits`): a third of each axis's top speed on the supply and a
third of its acceleration from rest on the full supply (at phi = 0), so that a single axis at
its speed limit while accelerating at its limit needs two thirds of the supply, leaving a third
for the feedback; trajectory II's corners (one axis stopping while another starts) fit in.

dtype ``float32`` is the firmware's arithmetic (``ctl_shape``, the runtime's
ctl_shaper.h) operation for operation: every constant computed in float64 and rounded
once (``constants``), ``clip`` and ``|x| <= t`` on the bit patterns' magnitudes
(:func:`arssmc.core.controllers.clip_mag32`: a NaN compares above every bound), ``x <= t`` for
``t >= 0`` as an integer compare, ``a`` tested for +0 by its bits. An axis whose reference is
identically +0 stays +0 (the firmware skips it at compile time).
"""

from __future__ import annotations

import math

import numpy as np

from .controllers import clip_mag32, is_pos_zero
from .heading import wrap32, wrap_pi
from .kinematics import body_from_world, f_vector, g_pinv_apply, wheel_rim_speeds
from .spec import Spec

SPEED_FRACTION = 1.0 / 3.0  # default speed limit: this share of the axis's top speed
ACCEL_FRACTION = 1.0 / 3.0  # default acceleration limit: this share of its acceleration from rest

Vec3 = tuple[float, float, float]
Ref = tuple[Vec3, Vec3, Vec3]


def _unit_needs(spec: Spec, j: int) -> tuple[float, float]:
    """(supply share per unit speed, supply share per unit acceleration) of axis j at phi = 0:
    the largest wheel voltage over the supply (and, for a speed, the wheel speed over the
    free-running one, whichever is larger)."""
    r = spec.robot
    vsup = spec.supply.voltage_v
    free = r.alpha_n_per_v * vsup / (r.beta_kg_per_s * r.wheel_radius_m)
    unit = [0.0, 0.0, 0.0]
    unit[j] = 1.0
    fx, fy, fp = f_vector((0.0, 0.0, 0.0), unit, r)
    u_v = g_pinv_apply(0.0, (-fx, -fy, -fp), r)
    vxr, vyr = body_from_world(0.0, unit[0], unit[1])
    rim = wheel_rim_speeds((vxr, vyr, unit[2]), r.lever_m)
    per_speed = max(max(abs(v) for v in u_v) / vsup, max(abs(v) for v in rim) / r.wheel_radius_m / free)
    u_a = g_pinv_apply(0.0, unit, r)
    per_accel = max(abs(v) for v in u_a) / vsup
    return per_speed, per_accel


def motor_limits(spec: Spec) -> tuple[Vec3, Vec3]:
    """``(top speeds, accelerations from rest)`` per axis (m/s, m/s, rad/s; m/s^2, m/s^2,
    rad/s^2) on the full supply at phi = 0."""
    needs = [_unit_needs(spec, j) for j in range(3)]
    speeds = tuple(1.0 / s if s > 0 else math.inf for s, _a in needs)
    accels = tuple(1.0 / a if a > 0 else math.inf for _s, a in needs)
    return (speeds[0], speeds[1], speeds[2]), (accels[0], accels[1], accels[2])


def shaper_limits(spec: Spec) -> tuple[Vec3, Vec3]:
    """``(speed_max, accel_max)`` of ``spec``'s shaper: the spec's values, or the defaults
    (module docstring) from :func:`motor_limits`."""
    sh = spec.controller.shaper
    speeds, accels = motor_limits(spec)
    v = sh.speed_max if sh.speed_max is not None else tuple(SPEED_FRACTION * s for s in speeds)
    a = sh.accel_max if sh.accel_max is not None else tuple(ACCEL_FRACTION * s for s in accels)
    return (v[0], v[1], v[2]), (a[0], a[1], a[2])


def shaper_constants(speed_max: Vec3, accel_max: Vec3, period_s: float) -> dict[str, tuple]:
    """The shaper's constants per axis (float64; the float32 path rounds each once)."""
    h = float(period_s)
    return {
        "speed_max": tuple(float(v) for v in speed_max),
        "accel_max": tuple(float(a) for a in accel_max),
        "gain": tuple(a / v for v, a in zip(speed_max, accel_max)),  # K = A / V, 1/s
        "accel_h": tuple(a * h for a in accel_max),  # A h: the velocity tolerance and change
        "accel_h2": tuple(a * h * h for a in accel_max),  # A h^2: the position tolerance
        "h": (h, h, h),
        "h2_half": (0.5 * h * h,) * 3,  # h^2 / 2
        "inv_h": (1.0 / h,) * 3,
    }


class ReferenceShaper:
    """The shaper of the module docstring: ``reset()``, then ``step(ref) -> ref`` once per
    control sample, ``ref = (pos3, vel3, acc3)``; ``dtype`` float64 or float32."""

    def __init__(self, speed_max: Vec3, accel_max: Vec3, period_s: float, dtype=np.float64):
        for name, vals in (("speed_max", speed_max), ("accel_max", accel_max)):
            if len(vals) != 3 or not all(v > 0 and math.isfinite(v) for v in vals):
                raise ValueError(f"{name}: expected 3 finite numbers > 0, got {vals!r}")
        if not period_s > 0:
            raise ValueError(f"period_s: expected > 0, got {period_s!r}")
        self.float32 = dtype in (np.float32, "float32")
        self.constants = shaper_constants(speed_max, accel_max, period_s)
        cast = np.float32 if self.float32 else float
        c = self.constants
        names = ("speed_max", "accel_max", "gain", "accel_h", "accel_h2", "h", "h2_half", "inv_h")
        self._ax = tuple(tuple(cast(c[n][j]) for n in names) for j in range(3))
        self.reset()

    @classmethod
    def from_spec(cls, spec: Spec, dtype=np.float64) -> "ReferenceShaper | None":
        """The shaper of ``spec`` (None when ``controller.shaper.enabled`` is false)."""
        if not spec.controller.shaper.enabled:
            return None
        v, a = shaper_limits(spec)
        return cls(v, a, spec.controller.period_s, dtype)

    def reset(self) -> None:
        self._state: list | None = None  # per axis (p, v, a) of the last output

    def step(self, ref: Ref) -> Ref:
        pos, vel, acc = ref
        cast = np.float32 if self.float32 else float
        raw = [(cast(pos[j]), cast(vel[j]), cast(acc[j])) for j in range(3)]
        step_axis = _axis32 if self.float32 else _axis64
        if self._state is None:
            st = [_first(r, k, self.float32) for r, k in zip(raw, self._ax)]
        else:
            st = [step_axis(r, s, k, j == 2) for j, (r, s, k) in enumerate(zip(raw, self._state, self._ax))]
        self._state = st
        return ((st[0][0], st[1][0], st[2][0]), (st[0][1], st[1][1], st[2][1]),
                (st[0][2], st[1][2], st[2][2]))


def _first(raw, k, float32: bool):
    pr, vr, ar = raw
    vmax, amax = k[0], k[1]
    if float32:
        return pr, clip_mag32(vr, vmax), clip_mag32(ar, amax)
    return pr, max(-vmax, min(vmax, vr)), max(-amax, min(amax, ar))


def _axis64(raw, state, k, heading: bool):
    pr, vr, ar = raw
    p, v, a = state
    vmax, amax, gain, amax_h, amax_h2, h, hh2, inv_h = k
    pp = p + h * v + hh2 * a
    vp = v + h * a
    dp = wrap_pi(pr - pp) if heading else pr - pp
    dv = vr - vp
    if abs(vr) <= vmax and abs(ar) <= amax and abs(dp) <= amax_h2 and abs(dv) <= amax_h:
        return pr, vr, ar
    vd = max(-vmax, min(vmax, vr + gain * dp))
    dvc = max(-amax_h, min(amax_h, vd - vp))
    return pp, vp, dvc * inv_h


def _mag_le32(x, t) -> bool:
    """``|x| <= t`` for ``t >= 0`` on the bit patterns (a NaN is above every bound)."""
    return (int(np.float32(x).view(np.uint32)) & 0x7FFFFFFF) <= int(np.float32(t).view(np.uint32))


def _axis32(raw, state, k, heading: bool):
    pr, vr, ar = raw
    p, v, a = state
    vmax, amax, gain, amax_h, amax_h2, h, hh2, inv_h = k
    pp = h * v + p
    vp = v
    if not is_pos_zero(a):
        pp = hh2 * a + pp
        vp = h * a + v
    dp = wrap32(pr - pp) if heading else pr - pp
    dv = vr - vp
    if _mag_le32(vr, vmax) and _mag_le32(ar, amax) and _mag_le32(dp, amax_h2) and _mag_le32(dv, amax_h):
        return pr, vr, ar
    vd = clip_mag32(gain * dp + vr, vmax)
    dvc = clip_mag32(vd - vp, amax_h)
    return pp, vp, dvc * inv_h
