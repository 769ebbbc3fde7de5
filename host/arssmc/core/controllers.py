"""Reference controllers: ARSSMC (the paper's law), ARSMC and PID baselines; float64 or float32.

These are the reference the firmware is checked against, so the arithmetic is spelled out.

Interface
---------
``make_controller(kind, gains, robot, supply, anti_windup, period_s, dtype, f_ex_angle_rad=0.0,
f_ex_lever_m=0.0)`` returns a controller with ``reset()`` and
``step(meas, ref) -> ControlOutput(u_v, sigma, lam, mu, sigmadot)``:

- ``meas = (pose3, vel3, f_ex_n)``: measured pose ``(x, y, phi)``, measured (or estimated)
  world velocity ``(xd, yd, phid)``, measured external-force magnitude (Remark 4); its angle
  ``psi`` and lever ``h`` are the constructor's ``f_ex_angle_rad`` / ``f_ex_lever_m``;
- ``ref = (pos3, vel3, acc3)``: the reference at the same sample time;
- ``u_v``: the 4 wheel voltages as *commanded* (before any clip), ``sigma``, ``lam``, ``mu``,
  ``sigmadot``: 3-tuples (see each law for their meaning; zeros where a law has none).

``step`` must be called once per control sample ``t_k = k h`` (``h = period_s``) after ``reset()``.
Errors are ``e = ref - measured``, ``edot = ref_vel - measured_vel`` (world frame); the heading's
error is taken modulo 2 pi (:mod:`arssmc.core.heading`; the sensor reports phi in [-pi, pi]).

Internal states advance by one Heun (explicit trapezoid) step per sample using the
measurements of the previous and the current sample: with ``F(s, m)`` the state derivative,
``s_pred = s_prev + h F(s_prev, m_prev)``, ``s = s_prev + h/2 (F(s_prev, m_prev) + F(s_pred, m_now))``;
then the output uses ``s`` and ``m_now``. On the first ``step`` after ``reset`` no Heun step
is made (states are their initial values: integral 0, sigma 0, ``lambda0``, ``mu0``).
``F(s_prev, m_prev)`` is exactly the derivative computed for the previous output, so the
implementation stores it instead of recomputing it (the firmware does the same).

Laws (per axis j; ``h2 = h / 2``)
---------------------------------
**ARSSMC** (paper eq. 33 with the boundary layer of eq. 37, corrected per docs/paper.md).
States ``z = int e``, ``sigma``, ``lam``, ``mu``.
``sigmadot = kp e + ki z + kd edot - kappa sigma`` (eq. 22); ``lamdot = rho sigma sigmadot``
(eq. 31); ``mudot = gamma |sigmadot|`` (eq. 32). Heun, with ``sd1`` the previous output's
sigmadot and ``e1`` the previous error::

    z_p   = z + h e1;   sig_p = sigma + h sd1
    sd2   = kp e + ki z_p + kd edot - kappa sig_p
    z     = z + h2 (e1 + e)
    lam   = lam + (h2 rho) (sigma sd1 + sig_p sd2)        # not while frozen
    mu    = mu + (h2 gamma) (|sd1| + |sd2|)               # not while frozen
    sigma = sigma + h2 (sd1 + sd2)
    lam   = min(lam, lambda_max);  mu = min(mu, mu_max)
    sd    = kp e + ki z + kd edot - kappa sigma           # output sigmadot
    w     = (kp/kd) edot + (ki/kd) e + acc_ref - (kappa/kd) sd + lam sigma + mu sat(sd (1/delta))

and ``u = g+(phi) (w - f)``, ``sat(s) = clip(s, -1, 1)``. The ``g+ xi`` term of eq. 27 is
dropped (xi is unknown). With plant = model and xi = 0 this gives eq. 30,
``sigmadd = -kd (lam sigma + mu sat(sigmadot/delta))``. Outputs: sigma, lam, mu, sigmadot.

**ARSMC** (baseline; the paper gives no details, this is our choice, design.md): a first-order
adaptive sliding-mode law on the same PID-type surface. States ``z``, ``mu``;
``s = kp e + ki z + kd edot``, ``mudot = gamma |s|``, ``lam`` fixed (``gains.lam``)::

    z_p = z + h e1;  s2 = kp e + ki z_p + kd edot;  z = z + h2 (e1 + e)
    mu  = min(mu + (h2 gamma) (|s1| + |s2|), mu_max)      # s1 = previous s; not while frozen
    s   = kp e + ki z + kd edot
    w   = (kp/kd) edot + (ki/kd) e + acc_ref + lam s + mu sat(s (1/delta))

``u = g+(phi) (w - f)``; closed loop ``sdot = -kd (lam s + mu sat(s/delta)) - kd xi``.
Outputs: ``sigma`` = s, ``lam`` = the fixed lam, ``mu``; ``sigmadot`` = 0.

**PID** (baseline, our choice): ``z = z + h2 (e1 + e)``, ``w = kp e + ki z + kd edot`` (a world
acceleration), ``u = g+(phi) w`` (model-based allocation, no f and no acc_ref feed-forward).
Outputs sigma, lam, mu, sigmadot = 0. Anti-windup does not apply (no adaptation).

Anti-windup ``"freeze"``: when any ``|u_i|`` of the *previous* output exceeded
``supply.voltage_v`` (whether or not the supply clips), lam and mu keep their values for this
step (both Heun stages have zero derivative). ``"none"``: always adapt. Caps ``lambda_max`` /
``mu_max`` (upper bounds, applied after the Heun step) hold in both modes.

Bounded adaptation and anti-windup
----------------------------------
Spec fields of each gain table (defaults in brackets; all per axis). With the defaults the laws
are the ones above, except the floor of lambda hat (below), which the paper's law satisfies in
continuous time anyway.

- ``error_max`` (ARSSMC, ARSMC) [inf]: the surface sees ``e`` clipped to ``+-error_max`` (its
  proportional part, its integral and the ``ki e`` feed-forward alike): for a large error the
  surface then asks for a bounded approach speed, ``(kp / kd) error_max``, instead of an
  acceleration that grows with the error, and one corrupted pose moves the integral by at most
  ``h error_max``. PID: ``integral_error_max`` clips only the error its integral integrates
  (its proportional term stays linear). Conditional integration with a bounded integrand,
  Astrom & Hagglund, *Advanced PID Control* (ISA 2006), chapter 3 (integrator windup).
- ``sigma_max`` (ARSSMC) [inf]: projection of sigma, the integral of the surface, onto
  ``[-sigma_max, sigma_max]``; the combination ``ki z - kappa sigma`` (what the float32 path
  keeps) is kept, so z moves by ``kappa / ki`` of sigma's change (back-calculation of the
  integrator to the bounded state; Astrom & Hagglund, ibid.). Needs ``ki > 0`` for the float64 path
  to follow the float32 one.
- ``integral_max`` (ARSMC, PID) [inf]: projection of z onto ``[-integral_max, integral_max]``
  (integrator clamping, ibid.).
- ``lambda_min`` (ARSSMC) [0], with ``lambda_min <= lambda0 <= lambda_max``: projection of
  lambda hat onto ``[lambda_min, lambda_max]`` after the cap. In continuous time
  ``lamdot = rho sigma sigmadot = (rho/2) d(sigma^2)/dt``, so ``lam = lambda0 + rho sigma^2 / 2 >=
  lambda0``; the Heun step loses ``(rho h^2 / 8) (sd1 - sd2)^2`` a sample, so in discrete time lambda
  hat drifts down with chattering and goes negative after a large error jump (a destabilising
  negative gain). Parameter projection onto a convex set (Ioannou & Sun, *Robust Adaptive
  Control*, Prentice Hall 1996, ch. 8, robust adaptive laws) keeps it in the set.
- ``lambda_max`` / ``mu_max`` [inf]: the upper ends of the projections (caps, as above).
- ``leakage`` (ARSSMC: lambda and mu; ARSMC: mu) [0], ``l`` in 1/s: sigma-modification (fixed leakage; Ioannou &
  Sun, ibid., ch. 8): ``lamdot = rho sigma sigmadot - l (lam - lambda0)``, ``mudot =
  gamma |sigmadot| - l (mu - mu0)``, so the estimates return towards their initial values once
  the excitation ends. Discretised by one explicit Euler step from the sample's starting value,
  added to the Heun step: ``lam += ... - (h l) (lam_prev - lambda0)`` (same for mu), before the
  projection. Not while adaptation is frozen.

The float32 path applies them as the firmware does: ``e`` clipped right after it is formed
(:func:`~arssmc.core.law32.clip_mag32`: the firmware compares the bit patterns' magnitudes as
integers, so a NaN becomes ``+-bound``), the leakage as ``lams_new - (h l) (lams - lams0)`` (scaled states, the same rate),
lambda hat floored by :func:`~arssmc.core.law32.floor32` after the cap (``-0`` becomes the floor), sigs projected
onto ``+-sigma_max / (h kd)`` after its Heun step, ARSMC's Z onto ``+-ki integral_max / kd`` and
PID's Z onto ``+-c ki integral_max`` after their steps. A clip or a projection is made on every
axis once one axis has a finite bound (an infinite bound clips only a NaN).

Model terms ``g+(phi)(w - f)`` (f with the measured velocity and F_ex), computed without
forming f in the world frame::

    c = cos(phi); s = sin(phi)
    vxr = c xd + s yd;  vyr = c yd - s xd                      # measured body velocity
    arx = (c w_x + s w_y) + (kfx vxr + fex kcx)                # = Rot^T (w_xy - f_xy), x
    ary = (c w_y - s w_x) + (kfy vyr - fex ksy)                #   ... y
    aph = w_phi + (kfz phid - fex kpsi)                        # = w_phi - f_phi
    p = ku (arx + ary);  m = ku (ary - arx);  r = kr aph
    u = (m + r, p - r, m - r, p + r)

with ``kfx = (beta_x + 2 beta)/M``, ``kfy = (beta_y + 2 beta)/M``, ``kfz = (beta_z + 2 beta L^2)/I``,
``kcx = cos(psi)/M``, ``ksy = sin(psi)/M``, ``kpsi = (a cos psi - (b - h) sin psi)/I``,
``ku = M/(2 alpha)``, ``kr = I/(2 alpha L)``. PID uses the same lines with ``w`` and no f terms.

dtype
-----
``float64`` (or ``float``): plain Python floats, the arithmetic written above, ``math.sin``/``cos``.

``float32``: the *firmware's* arithmetic, operation for operation, so that the generated
control core (``codegen/arssmc_codegen/templates``) agrees with it to the last bit on the host
and on the AVR. Its code is :mod:`arssmc.core.law32` (``arssmc_step32``, ``arsmc_step32``,
``pid_step32`` and their helpers, plain Python over ``numpy.float32``), which the compiled closed
loops of the tuner and of the robustness study (:mod:`arssmc.tune_eval`,
:mod:`arssmc.baseline_eval`) compile with numba: one implementation, so their runs are this
path's runs to the last bit. The float64 path (``step`` below) is written out separately, the
independent reference both are checked against. It is the same law, rearranged so that the ATmega2560 (soft float: ~97 cycles
per multiply, ~90 per add with the call) does fewer operations; every rearrangement is exact in
real arithmetic, so float32 and float64 differ by rounding only. Every constant is computed in
float64 and rounded once to float32 (``controller.constants`` lists them, float64, by name), the
inputs are rounded to float32, every arithmetic result is a ``numpy.float32`` (IEEE binary32,
round to nearest even, as avr-libc), evaluated left to right with the parentheses shown; a
comparison of floats is exact (the firmware compares their bit patterns).

Four rules shared by the laws:

- *Zero reference* (:func:`~arssmc.core.law32.sub_ref32`): ``e = pos_ref - pose`` and ``edot = vel_ref - vel``,
  except that a reference that is +0 gives ``-pose`` (``-vel``); and the ``acc_ref`` term is left
  out when ``acc_ref`` is +0 (:func:`~arssmc.core.law32.is_pos_zero`). Exact in real arithmetic; it only fixes the
  sign of a zero. The firmware drops those operations at compile time on the axes whose
  reference is identically +0 (phi on trajectory I; every acceleration of a piecewise
  trajectory) and tests for +0 on the others.
- *g+ scale folded*: ``c_j`` = the g+ scale of axis j (``ku`` for x and y, ``kr`` for phi). The
  laws compute ``c_j w_j`` directly (their gains, adaptive states and caps carry ``c_j``, and
  ``c_j acc_ref`` is one multiply), the drift constants carry it too (``kfx_u = ku kfx``,
  ``kfy_u = ku kfy``, ``kfz_r = kr kfz``, ``kcx_u = ku kcx``, ``ksy_u = ku ksy``,
  ``kpsi_r = kr kpsi``), so the allocation multiplies by no scale.
- *Surface over kd* (ARSSMC, ARSMC): the sliding quantities are kept divided by ``kd``, so
  ``P / kd = (kp/kd) e + edot`` costs one multiply; the adaptive states are kept times
  ``c kd`` so that their products with the sliding quantities need no other factor.
- *Drag in the law, folded at a zero velocity reference* (ARSSMC, ARSMC;
  :func:`~arssmc.core.law32.drag_term32`): the drag terms of ``w - f`` that the allocation does not
  rotate -- the heading's ``kfz_r phid`` always, and ``kfx_u xd``, ``kfx_u yd`` when the drag is
  isotropic (``kfx_u == kfy_u``: then they are added in the world frame) -- are added by the
  law to its output ``w_j`` (last, one multiply and one add each; ``kf_j`` = ``kfx_u``,
  ``kfy_u``, ``kfz_r``). Where the reference of axis j stands still (its velocity and its
  acceleration are +0) the zero-reference rule makes ``edot_j = -vel_j`` exactly, so the term is
  ``-kf_j edot_j``: the law then multiplies ``edot_j`` by ``kv = c kp/kd - kf_j``
  (``c_kp_over_kd_drag``) instead of ``c kp/kd`` and adds nothing (one multiply and one add
  fewer). Exact in real arithmetic, not in float32 (the float32 path's definition, not a
  rounding-free identity). The firmware decides it at compile time where it can (phi on
  trajectory I; every acceleration of a piecewise trajectory is +0, and two of its three axes
  stand still at every sample) and otherwise tests the acceleration, which the ``acc_ref``
  rule tests anyway, before the velocity.

Per axis j (``P``, the surface's proportional part over kd, is shared by the predictor and
the output):

ARSSMC (:func:`~arssmc.core.law32.arssmc_axis32`). No explicit integral: the states are ``sigs = sigma / (h kd)``, ``lams = c kd lam h``,
``mus = c kd mu / delta`` (so ``c lam sigma = lams sigs`` and the Heun steps of sigma and lambda
lose a multiply each) and the linear combinations ``A``, ``B`` of the integral and sigma that the
next predictor needs (with ``Y = (ki z - kappa sigma) / kd``: ``A = Y + (ki h e1 - kappa h sd1) / kd``,
``B = Y + (ki h/2 e1 - kappa h/2 sd1) / kd``), plus ``sd1``, the previous output's sigmadot / kd
(= F of the previous sample, over kd)::

    P    = (kp/kd) e + edot;  ke = (ki h/2 / kd) e
    sd2  = P + A;  T = sd1 + sd2                          # not at sample 0
    Y    = (B + ke) - (kappa h/2) sd2                     # Y = 0 at sample 0
    lams = lams + (c h/2 rho h^2 kd^3) (sigs T + sd1 sd2) # not while frozen; then the cap (c kd lambda_max h)
    mus  = mus + (c h/2 gamma / delta kd^2) (|sd1| + |sd2|)   # not while frozen; then the cap (c kd mu_max / delta)
    sigs = sigs + T 0.5                                   # (exact halving)
    sd   = P + Y;  Dn = ke - (kappa h/2) sd;  B = Y + Dn;  A = B + Dn;  sd1 = sd
    M    = mus sd  if |sd| <= delta/kd  else  copysign(mus (delta/kd), sd)   # = c mu sat(sigmadot / delta)
    v    = kv edot + (c / (h/2)) Dn  [+ c acc_ref]        # kv = c kp/kd, or c kp/kd - kf_j (drag folded)
    w    = (v + lams sigs) + M  [+ kf_j vel_j]            # = c w_j; [...] drag in the law, not folded

(``(ki e - kappa sigmadot) / kd = Dn / (h/2)``; ``h (sigma T + h sd1 sd2)`` in the unscaled
states.) Outputs ``sigma = sigs (kd h)``, ``lam = lams (1 / (c kd h))``,
``mu = mus (delta / (c kd))``, ``sigmadot = sd kd``.

ARSMC (:func:`~arssmc.core.law32.arsmc_axis32`). States ``Z = ki z / kd`` through ``E = Z + (ki h/2 / kd) e1`` and ``Zp = Z + (ki h / kd) e1``,
``s1`` (the previous s / kd), ``mus = c kd mu / delta``::

    P = (kp/kd) e + edot;  ke = (ki h/2 / kd) e
    Z = E + ke;  s2 = P + Zp                              # not at sample 0 (Z = 0 there)
    mus = mus + (c h/2 gamma / delta kd^2) (|s1| + |s2|)  # not while frozen; then the cap
    s = P + Z;  E = Z + ke;  Zp = E + ke;  s1 = s
    v = kv edot + (c ki/kd) e  [+ c acc_ref]             # kv as for ARSSMC
    w = (v + (c kd lam) s) + M(s)  [+ kf_j vel_j],  M with delta/kd as for ARSSMC

Outputs ``sigma = s kd``, ``lam``, ``mu = mus (delta / (c kd))``.

PID (:func:`~arssmc.core.law32.pid_axis32`), with the g+ scale ``c_j`` folded into its gains::

    P = (c kp) e + (c kd) edot;  ke = (c ki h/2) e
    Z = E + ke                                            # not at sample 0 (Z = 0 there)
    w = P + Z;  E = Z + ke

Allocation (:func:`~arssmc.core.law32.allocate32`): ``s, c = sincos32(phi)``
(:func:`~arssmc.core.law32.sincos32`, the firmware's polynomial, not ``numpy.sin``). When
``kfx_u == kfy_u`` (float32; isotropic drag, e.g. friction_x = friction_y; the law has added
``kfx_u xd``, ``kfx_u yd`` to ``w_x``, ``w_y``, or folded them)::

    arx = c w_x + s w_y [+ fex kcx_u];  ary = c w_y - s w_x [- fex ksy_u]   # [...] only if the constant is not 0

else ``arx = (c w_x + s w_y) + (kfx_u vxr + fex kcx_u)``, ``ary = (c w_y - s w_x) + (kfy_u vyr -
fex ksy_u)`` (``vxr``, ``vyr`` as in float64). In both cases ``aph = w_phi [- fex kpsi_r]`` (the
law has added the heading's drag to ``w_phi``, or folded it). PID: no
f terms. Then ``p = arx + ary``, ``m = ary - arx``, ``r = aph`` and
``u = (m + r, p - r, m - r, p + r)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .heading import wrap_pi
from .law32 import (SINCOS_C, SINCOS_LIMITS, SINCOS_MAGIC, SINCOS_N_TABLE, SINCOS_NP1,  # noqa: F401 (the firmware's sin/cos)
                    SINCOS_NP2, SINCOS_P1, SINCOS_P2, SINCOS_S, SINCOS_SHORT_C, SINCOS_SHORT_LIMIT,
                    SINCOS_SHORT_S, SINCOS_TINY_LIMIT, SINCOS_TINY_S, SINCOS_TWO_OVER_PI, ARSMC_ROWS,
                    ARSSMC_ROWS, PID_ROWS, allocate32, arsmc_flags, arsmc_initial32, arsmc_outputs32,
                    arsmc_step32, arsmc_table, arssmc_flags, arssmc_initial32, arssmc_outputs32,
                    arssmc_step32, arssmc_table, clip_mag32, drag_term32, floor32, is_pos_zero,
                    mu_term32, pid_flags, pid_initial32, pid_step32, pid_table, saturated32, sincos32, sub_ref32)
from .spec import ArsmcGains, ArssmcGains, PidGains, Robot, Supply


INF_F = math.inf


class ControlOutput(NamedTuple):
    u_v: tuple  # 4 commanded wheel voltages (before any clip)
    sigma: tuple  # 3
    lam: tuple  # 3
    mu: tuple  # 3
    sigmadot: tuple  # 3


def _dtype_tools(dtype):
    """(cast, sin, cos) for the dtype."""
    if dtype in (np.float32, "float32") or (isinstance(dtype, np.dtype) and dtype == np.float32):
        f32 = np.float32
        return f32, np.sin, np.cos, True
    if dtype in (float, np.float64, "float64", None) or (isinstance(dtype, np.dtype) and dtype == np.float64):
        return float, math.sin, math.cos, False
    raise ValueError(f"dtype: expected float64 or float32, got {dtype!r}")


def model_constants(robot: Robot, f_ex_angle_rad: float = 0.0, f_ex_lever_m: float = 0.0) -> dict:
    """The folded model constants of ``g+(phi)(w - f)`` (float64), by the docstring's names."""
    M, I = robot.mass_kg, robot.inertia_kgm2
    a, b, L = robot.half_length_m, robot.half_width_m, robot.lever_m
    alpha, beta = robot.alpha_n_per_v, robot.beta_kg_per_s
    psi, h = f_ex_angle_rad, f_ex_lever_m
    return {
        "kfx": (robot.friction_x + 2.0 * beta) / M,
        "kfy": (robot.friction_y + 2.0 * beta) / M,
        "kfz": (robot.friction_z + 2.0 * beta * L * L) / I,
        "kcx": math.cos(psi) / M,
        "ksy": math.sin(psi) / M,
        "kpsi": (a * math.cos(psi) - (b - h) * math.sin(psi)) / I,
        "ku": M / (2.0 * alpha),
        "kr": I / (2.0 * alpha * L),
    }


def _body_accelerations(c, s, vel, fex, wx, wy, wp, model: bool, drift):
    """``w`` rotated into the body frame by ``(c, s) = (cos phi, sin phi)``, plus (``model``)
    the drift model's terms with ``drift = (kfx, kfy, kfz, kcx, ksy, kpsi)`` (the float64 path;
    the float32 path's general case, ``law32.allocate32``, makes the same operations for x and y)."""
    kfx, kfy, kfz, kcx, ksy, kpsi = drift
    arx = c * wx + s * wy
    ary = c * wy - s * wx
    aph = wp
    if model:
        xd, yd, phid = vel
        vxr = c * xd + s * yd
        vyr = c * yd - s * xd
        arx = arx + (kfx * vxr + fex * kcx)
        ary = ary + (kfy * vyr - fex * ksy)
        aph = aph + (kfz * phid - fex * kpsi)
    return arx, ary, aph


class _Controller:
    kind = ""
    _ax32: tuple  # float32 path: the law's folded constants per axis (law32's rows, set by _setup)
    _flags32: tuple  # float32 path: the law's bound flags

    def __init__(self, gains, robot: Robot, supply: Supply, anti_windup: str, period_s: float,
                 dtype=np.float64, f_ex_angle_rad: float = 0.0, f_ex_lever_m: float = 0.0):
        if anti_windup not in ("freeze", "none"):
            raise ValueError(f"anti_windup: expected 'freeze' or 'none', got {anti_windup!r}")
        if not period_s > 0:
            raise ValueError(f"period_s: expected > 0, got {period_s!r}")
        self.gains = gains
        self.robot = robot
        self.supply = supply
        self.anti_windup = anti_windup
        self.period_s = float(period_s)
        cast, self._sin, self._cos, self.float32 = _dtype_tools(dtype)
        self.dtype = np.float32 if self.float32 else np.float64
        self._cast = cast
        mc = model_constants(robot, f_ex_angle_rad, f_ex_lever_m)
        self.constants = dict(mc)
        self.constants.update(h=self.period_s, h2=0.5 * self.period_s,
                              vmax=float(supply.voltage_v))
        self._m = tuple(cast(mc[k]) for k in ("kfx", "kfy", "kfz", "kcx", "ksy", "kpsi", "ku", "kr"))
        # float32 path: the drift constants times the g+ scale of their row (ku, ku, kr)
        ku, kr = mc["ku"], mc["kr"]
        self._gscale = (ku, ku, kr)  # float64
        scaled = {"kfx_u": ku * mc["kfx"], "kfy_u": ku * mc["kfy"], "kfz_r": kr * mc["kfz"],
                  "kcx_u": ku * mc["kcx"], "ksy_u": ku * mc["ksy"], "kpsi_r": kr * mc["kpsi"]}
        self.constants.update(scaled)
        self._kf_axis = (scaled["kfx_u"], scaled["kfy_u"], scaled["kfz_r"])  # float64: each axis's drag
        # float32 path: law32's m32 (the law adds the drag of phi, and of x and y when it is
        # isotropic, kfx_u == kfy_u: law32.drag_term32)
        self._m32 = tuple(cast(scaled[k]) for k in ("kfx_u", "kfy_u", "kfz_r", "kcx_u", "ksy_u", "kpsi_r"))
        self._h = cast(self.period_s)
        self._h2 = cast(0.5 * self.period_s)
        self._vmax = cast(float(supply.voltage_v))
        self._freeze = anti_windup == "freeze"
        self._zero = cast(0.0)
        self._one = cast(1.0)
        self._setup()
        self.reset()

    def reset(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _setup(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _vec(self, name: str, values) -> tuple:
        self.constants[name] = tuple(float(v) for v in values)
        return tuple(self._cast(float(v)) for v in values)

    def _surface_gains(self, g, h2: float) -> None:
        """The PID-type surface gains ARSSMC and ARSMC share, and their folded ratios."""
        self._kp = self._vec("kp", g.kp)
        self._ki = self._vec("ki", g.ki)
        self._kd = self._vec("kd", g.kd)
        self._kpd = self._vec("kp_over_kd", [p / d for p, d in zip(g.kp, g.kd)])
        self._kid = self._vec("ki_over_kd", [i / d for i, d in zip(g.ki, g.kd)])
        self._km = self._vec("h2_gamma", [h2 * y for y in g.gamma])

    def _inputs(self, meas, ref):
        pose, vel, fex = meas
        pos, rvel, racc = ref
        if not self.float32:  # float64: used as given (Python floats or numpy float64)
            return pose, vel, fex, pos, rvel, racc
        c = self._cast
        return ((c(pose[0]), c(pose[1]), c(pose[2])), (c(vel[0]), c(vel[1]), c(vel[2])), c(fex),
                (c(pos[0]), c(pos[1]), c(pos[2])), (c(rvel[0]), c(rvel[1]), c(rvel[2])),
                (c(racc[0]), c(racc[1]), c(racc[2])))

    def _allocate(self, phi, vel, fex, wx, wy, wp, model: bool):
        """``g+(phi) (w - f)`` (``model``) or ``g+(phi) w``; see the module docstring."""
        *drift, ku, kr = self._m
        arx, ary, aph = _body_accelerations(self._cos(phi), self._sin(phi), vel, fex, wx, wy, wp, model, drift)
        p = ku * (arx + ary)
        m = ku * (ary - arx)
        r = kr * aph
        return (m + r, p - r, m - r, p + r)

    def folded32(self) -> tuple:
        """``(G, flags)`` of the float32 path: its folded constants per axis (3 tuples of float32
        in the order of the law's ``law32.*_ROWS``) and its bound flags, as
        :mod:`arssmc.core.law32`'s step takes them (float32 controllers only)."""
        return self._ax32, self._flags32

    def _saturated(self, u) -> bool:
        vm = self._vmax
        return abs(u[0]) > vm or abs(u[1]) > vm or abs(u[2]) > vm or abs(u[3]) > vm

    def _scaled(self, name: str, values, scale) -> tuple:
        """A float32-path constant: ``values[j] * scale[j]`` in float64, recorded, rounded once."""
        return self._vec(name, [float(v) * float(c) for v, c in zip(values, scale)])


class Arssmc(_Controller):
    """ARSSMC, paper eq. 33/37 corrected; see the module docstring."""

    kind = "arssmc"

    def _setup(self) -> None:
        g: ArssmcGains = self.gains
        h2 = 0.5 * self.period_s
        self._surface_gains(g, h2)
        self._kap = self._vec("kappa", g.kappa)
        self._kapd = self._vec("kappa_over_kd", [k / d for k, d in zip(g.kappa, g.kd)])
        self._kl = self._vec("h2_rho", [h2 * r for r in g.rho])
        self._idl = self._vec("inv_delta", [1.0 / d for d in g.delta])
        self._lam0 = self._vec("lambda0", g.lambda0)
        self._mu0 = self._vec("mu0", g.mu0)
        self._lmax = self._vec("lambda_max", g.lambda_max)
        self._mmax = self._vec("mu_max", g.mu_max)
        self._lmin = self._vec("lambda_min", g.lambda_min)
        self._smax = self._vec("sigma_max", g.sigma_max)
        self._emax = self._vec("error_max", g.error_max)
        self._hleak = self._vec("h_leakage", [self.period_s * v for v in g.leakage])
        # sigma's projection keeps ki z - kappa sigma: z moves by (kappa / ki) of sigma's change
        self._kapi = self._vec("kappa_over_ki", [k / i if i > 0 else 0.0 for k, i in zip(g.kappa, g.ki)])
        self._leaks = any(v > 0 for v in g.leakage)

        self._ax = tuple(zip(self._kp, self._ki, self._kd, self._kap, self._kpd, self._kid,
                             self._kapd, self._kl, self._km, self._idl, self._lmax, self._mmax,
                             self._lmin, self._smax, self._emax, self._hleak, self._kapi,
                             self._lam0, self._mu0))
        # float32 path (module docstring, dtype; law32.arssmc_step32): c = the g+ scale of the
        # axis (ku, ku, kr); the sliding quantities are kept divided by kd, the adaptive states
        # times c kd; per axis a row of law32.ARSSMC_ROWS
        table = arssmc_table(g, self.period_s, self._gscale, self._kf_axis)
        cols = {name: self._vec(name, table[name]) for name in ARSSMC_ROWS}
        self._ax32 = tuple(tuple(cols[name][j] for name in ARSSMC_ROWS) for j in range(3))
        self._kdh = cols["kd_h"]
        self._flags32 = arssmc_flags(g)

    def reset(self) -> None:
        zero = self._zero
        if self.float32:
            # per axis: (sigma / (h kd), c kd lam h, c kd mu / delta, A, B, previous sigmadot / kd)
            self._st = [arssmc_initial32(g) for g in self._ax32]
        else:
            # per axis: (z, sigma, lam, mu, previous e, previous sigmadot)
            self._st = [(zero, zero, self._lam0[j], self._mu0[j], zero, zero) for j in range(3)]
        self._first = True
        self._sat = False

    def _step32(self, meas, ref) -> ControlOutput:
        pose, vel, fex, pos, rvel, racc = self._inputs(meas, ref)
        adapt = not (self._freeze and self._sat)
        a, b, c, u = arssmc_step32(self._ax32, self._st, pose, vel, fex, pos, rvel, racc, self._first, adapt,
                                   self._flags32, self._m32)
        self._st = [a[:6], b[:6], c[:6]]
        self._first = False
        self._sat = saturated32(u, self._vmax)
        G = self._ax32
        oa, ob, oc = arssmc_outputs32(G[0], a), arssmc_outputs32(G[1], b), arssmc_outputs32(G[2], c)
        return ControlOutput(u, (oa[0], ob[0], oc[0]), (oa[1], ob[1], oc[1]), (oa[2], ob[2], oc[2]),
                             (oa[3], ob[3], oc[3]))

    def integral_states(self) -> tuple:
        """The integral of the surface, sigma, per axis (the law's integral state)."""
        if self.float32:
            return tuple(float(st[0] * k) for st, k in zip(self._st, self._kdh))
        return tuple(float(st[1]) for st in self._st)

    def step(self, meas, ref) -> ControlOutput:
        if self.float32:
            return self._step32(meas, ref)
        pose, vel, fex, pos, rvel, racc = self._inputs(meas, ref)
        h, h2, one = self._h, self._h2, self._one
        st = self._st
        first = self._first
        adapt = not (self._freeze and self._sat)
        w = [None, None, None]
        leaks = self._leaks
        for j, (kp, ki, kd, kap, kpd, kid, kapd, kl, km, idl, lmax, mmax, lmin, smax, emax, hleak, kapi,
                lam0, mu0) in enumerate(self._ax):
            z, sig, lam, mu, e1, s1 = st[j]
            e = pos[j] - pose[j] if j != 2 else wrap_pi(pos[j] - pose[j])
            ed = rvel[j] - vel[j]
            e = -emax if e < -emax else (emax if e > emax else e)  # the error the surface sees
            if not first:
                z_p = z + h * e1
                sig_p = sig + h * s1
                sd2 = kp * e + ki * z_p + kd * ed - kap * sig_p
                z = z + h2 * (e1 + e)
                if adapt:
                    lam_new = lam + kl * (sig * s1 + sig_p * sd2)
                    mu_new = mu + km * (abs(s1) + abs(sd2))
                    if leaks:
                        lam_new = lam_new - hleak * (lam - lam0)
                        mu_new = mu_new - hleak * (mu - mu0)
                    lam = max(min(lam_new, lmax), lmin)
                    mu = min(mu_new, mmax)
                sig = sig + h2 * (s1 + sd2)
                if sig > smax or sig < -smax:  # projection; ki z - kappa sigma is kept
                    bound = smax if sig > 0 else -smax
                    z = z + kapi * (bound - sig)
                    sig = bound
            sd = kp * e + ki * z + kd * ed - kap * sig
            r = sd * idl
            sat = -one if r < -one else (one if r > one else r)
            w[j] = kpd * ed + kid * e + racc[j] - kapd * sd + lam * sig + mu * sat
            st[j] = (z, sig, lam, mu, e, sd)
        u = self._allocate(pose[2], vel, fex, w[0], w[1], w[2], True)
        self._first = False
        self._sat = self._saturated(u)
        a, b, c = st
        return ControlOutput(u, (a[1], b[1], c[1]), (a[2], b[2], c[2]), (a[3], b[3], c[3]),
                             (a[5], b[5], c[5]))


class Arsmc(_Controller):
    """ARSMC baseline (first-order adaptive SMC on the PID-type surface); see the module docstring."""

    kind = "arsmc"

    def _setup(self) -> None:
        g: ArsmcGains = self.gains
        h2 = 0.5 * self.period_s
        self._surface_gains(g, h2)
        self._lamf = self._vec("lam", g.lam)
        self._idl = self._vec("inv_delta", [1.0 / d for d in g.delta])
        self._mu0 = self._vec("mu0", g.mu0)
        self._mmax = self._vec("mu_max", g.mu_max)
        self._zmax = self._vec("integral_max", g.integral_max)
        self._emax = self._vec("error_max", g.error_max)
        self._hleak = self._vec("h_leakage", [self.period_s * v for v in g.leakage])
        self._leaks = any(v > 0 for v in g.leakage)
        # float32 path (module docstring, dtype; law32.arsmc_step32): c = the g+ scale of the axis
        # (ku, ku, kr); the surface is kept divided by kd, mu times c kd; per axis a row of
        # law32.ARSMC_ROWS
        table = arsmc_table(g, self.period_s, self._gscale, self._kf_axis)
        cols = {name: self._vec(name, table[name]) for name in ARSMC_ROWS}
        self._ax32 = tuple(tuple(cols[name][j] for name in ARSMC_ROWS) for j in range(3))
        self._flags32 = arsmc_flags(g)

    def reset(self) -> None:
        zero = self._zero
        self._z = [zero, zero, zero]
        self._mu = list(self._mu0)
        self._e1 = [zero, zero, zero]
        self._s1 = [zero, zero, zero]
        if self.float32:  # per axis: (Z = ki z / kd, E, Zp, previous s / kd, c kd mu / delta)
            self._st = [arsmc_initial32(g) for g in self._ax32]
        self._first = True
        self._sat = False

    def _step32(self, meas, ref) -> ControlOutput:
        pose, vel, fex, pos, rvel, racc = self._inputs(meas, ref)
        adapt = not (self._freeze and self._sat)
        a, b, c, u = arsmc_step32(self._ax32, self._st, pose, vel, fex, pos, rvel, racc, self._first, adapt,
                                  self._flags32, self._m32)
        self._st = [a[:5], b[:5], c[:5]]
        self._first = False
        self._sat = saturated32(u, self._vmax)
        G = self._ax32
        oa, ob, oc = arsmc_outputs32(G[0], a), arsmc_outputs32(G[1], b), arsmc_outputs32(G[2], c)
        zero = self._zero
        return ControlOutput(u, (oa[0], ob[0], oc[0]), (oa[1], ob[1], oc[1]), (oa[2], ob[2], oc[2]),
                             (zero, zero, zero))

    def integral_states(self) -> tuple:
        """The integral of the error, z, per axis."""
        if self.float32:  # Z = ki z / kd: z = Z (kd / ki) in float32, as the firmware's DIAG
            return tuple(float(st[0] * g[17]) for st, g in zip(self._st, self._ax32))  # g[17]: kd_over_ki
        return tuple(float(v) for v in self._z)

    def step(self, meas, ref) -> ControlOutput:
        if self.float32:
            return self._step32(meas, ref)
        pose, vel, fex, pos, rvel, racc = self._inputs(meas, ref)
        h, h2, one = self._h, self._h2, self._one
        kp, ki, kd = self._kp, self._ki, self._kd
        z, mu, e1, s1v = self._z, self._mu, self._e1, self._s1
        first = self._first
        adapt = not (self._freeze and self._sat)
        so = [None, None, None]
        w = [None, None, None]
        for j in range(3):
            e = pos[j] - pose[j] if j != 2 else wrap_pi(pos[j] - pose[j])
            ed = rvel[j] - vel[j]
            emax, zmax = self._emax[j], self._zmax[j]
            e = -emax if e < -emax else (emax if e > emax else e)  # the error the surface sees
            if not first:
                a1 = e1[j]
                zj = z[j]
                z_p = zj + h * a1
                s2 = kp[j] * e + ki[j] * z_p + kd[j] * ed
                zn = zj + h2 * (a1 + e)
                z[j] = -zmax if zn < -zmax else (zmax if zn > zmax else zn)
                if adapt:
                    mj = mu[j] + self._km[j] * (abs(s1v[j]) + abs(s2))
                    if self._leaks:
                        mj = mj - self._hleak[j] * (mu[j] - self._mu0[j])
                    mu[j] = mj if mj < self._mmax[j] else self._mmax[j]
            sv = kp[j] * e + ki[j] * z[j] + kd[j] * ed
            r = sv * self._idl[j]
            sat = -one if r < -one else (one if r > one else r)
            w[j] = self._kpd[j] * ed + self._kid[j] * e + racc[j] + self._lamf[j] * sv + mu[j] * sat
            so[j] = sv
            e1[j] = e
            s1v[j] = sv
        u = self._allocate(pose[2], vel, fex, w[0], w[1], w[2], True)
        self._first = False
        self._sat = self._saturated(u)
        zero = self._zero
        return ControlOutput(u, tuple(so), self._lamf, tuple(mu), (zero, zero, zero))


class Pid(_Controller):
    """PID baseline in the world frame through the closed-form g+; see the module docstring."""

    kind = "pid"

    def _setup(self) -> None:
        g: PidGains = self.gains
        self._kp = self._vec("kp", g.kp)
        self._ki = self._vec("ki", g.ki)
        self._kd = self._vec("kd", g.kd)
        self._zmax = self._vec("integral_max", g.integral_max)
        self._emax = self._vec("integral_error_max", g.integral_error_max)
        # float32 path (module docstring, dtype; law32.pid_step32): the g+ scales folded into the
        # gains; per axis a row of law32.PID_ROWS
        table = pid_table(g, self.period_s, self._gscale)
        cols = {name: self._vec(name, table[name]) for name in PID_ROWS}
        self._ax32 = tuple(tuple(cols[name][j] for name in PID_ROWS) for j in range(3))
        self._flags32 = pid_flags(g)

    def reset(self) -> None:
        zero = self._zero
        self._z = [zero, zero, zero]
        self._e1 = [zero, zero, zero]
        if self.float32:  # per axis: (Z = c ki z, E)
            self._st = [pid_initial32(g) for g in self._ax32]
        self._first = True
        self._sat = False

    def _step32(self, meas, ref) -> ControlOutput:
        pose, vel, fex, pos, rvel, racc = self._inputs(meas, ref)
        a, b, c, u = pid_step32(self._ax32, self._st, pose, vel, fex, pos, rvel, racc, self._first,
                                self._flags32, self._m32)
        self._st = [a[:2], b[:2], c[:2]]
        self._first = False
        self._sat = saturated32(u, self._vmax)
        zero = self._zero
        z3 = (zero, zero, zero)
        return ControlOutput(u, z3, z3, z3, z3)

    def integral_states(self) -> tuple:
        """The integral of the error, z, per axis."""
        if self.float32:  # Z = c ki z: z = Z (1 / (c ki)) in float32, as the firmware's DIAG
            return tuple(float(st[0] * g[5]) for st, g in zip(self._st, self._ax32))  # g[5]: inv_c_ki
        return tuple(float(v) for v in self._z)

    def step(self, meas, ref) -> ControlOutput:
        if self.float32:
            return self._step32(meas, ref)
        pose, vel, fex, pos, rvel, racc = self._inputs(meas, ref)
        h2 = self._h2
        kp, ki, kd = self._kp, self._ki, self._kd
        z, e1 = self._z, self._e1
        first = self._first
        w = [None, None, None]
        for j in range(3):
            e = pos[j] - pose[j] if j != 2 else wrap_pi(pos[j] - pose[j])
            ed = rvel[j] - vel[j]
            emax, zmax = self._emax[j], self._zmax[j]
            ec = -emax if e < -emax else (emax if e > emax else e)  # the error z integrates
            if not first:
                zn = z[j] + h2 * (e1[j] + ec)
                z[j] = -zmax if zn < -zmax else (zmax if zn > zmax else zn)
            w[j] = kp[j] * e + ki[j] * z[j] + kd[j] * ed
            e1[j] = ec
        u = self._allocate(pose[2], vel, fex, w[0], w[1], w[2], False)
        self._first = False
        self._sat = self._saturated(u)
        zero = self._zero
        z3 = (zero, zero, zero)
        return ControlOutput(u, z3, z3, z3, z3)


CONTROLLERS = {"arssmc": Arssmc, "arsmc": Arsmc, "pid": Pid}
GAIN_CLASSES = {"arssmc": ArssmcGains, "arsmc": ArsmcGains, "pid": PidGains}


def make_controller(kind: str, gains, robot: Robot, supply: Supply, anti_windup: str,
                    period_s: float, dtype=np.float64, f_ex_angle_rad: float = 0.0,
                    f_ex_lever_m: float = 0.0) -> _Controller:
    """A fresh (reset) controller of ``kind`` ('arssmc', 'arsmc', 'pid'); see the module docstring.

    ``gains`` is the matching :mod:`arssmc.core.spec` gain set (``spec.controller.gains_for(kind,
    trajectory_name)``); ``f_ex_angle_rad``/``f_ex_lever_m`` are psi and h of the measured F_ex.
    """
    if kind not in CONTROLLERS:
        raise ValueError(f"kind: expected one of {', '.join(CONTROLLERS)}, got {kind!r}")
    if not isinstance(gains, GAIN_CLASSES[kind]):
        raise TypeError(f"gains: expected {GAIN_CLASSES[kind].__name__} for {kind}, "
                        f"got {type(gains).__name__}")
    return CONTROLLERS[kind](gains, robot, supply, anti_windup, period_s, dtype,
                             f_ex_angle_rad, f_ex_lever_m)
