"""The float32 control laws (the firmware's arithmetic), written once for the reference and the compiled evaluators.

The float32 paths of :class:`arssmc.core.controllers.Arssmc`, :class:`~arssmc.core.controllers.Arsmc`
and :class:`~arssmc.core.controllers.Pid` (the arithmetic of the generated firmware core, operation
for operation; the laws are written out in the docstring of :mod:`arssmc.core.controllers`, dtype)
are the functions of this module, and so are the laws of the compiled closed loops of the tuner
and of the robustness study (:mod:`arssmc.tune_eval`, :mod:`arssmc.baseline_eval`): the
controllers call them as plain Python over ``numpy.float32`` scalars, the compiled loops compile
the very same functions with numba (:data:`JITABLE`, registered by ``numba.extending.register_jitable``
in :mod:`arssmc.tune_eval`, those of :data:`INLINE` inlined into the loops; no fast-math, so no
re-association and no FMA contraction). This module itself does not import numba. Both
evaluate every operation in IEEE binary32, round to nearest even, in the order written, so the two
agree to the last bit, and with the firmware core (``tests/test_sil.py``, ``tests/test_tune.py``,
``tests/test_robustness.py``). The folded constants come from here too (:func:`arssmc_table`,
:func:`arsmc_table`, :func:`pid_table`: float64 expressions, each rounded once to float32), for
the controllers and for the evaluators' ``fold_gains`` alike. The float64 path of the controllers
is not here: it is the independent reference the float32 path is checked against.

Rules that keep the two interpretations one: every value is a ``numpy.float32`` (numba's
``float32``), every constant a ``numpy.float32`` (a module constant, or an entry of a folded gain
table), never a Python float in an arithmetic operation with a float32 (numba would widen it to
float64); ``math.copysign`` (float64, exact for a float32) is rounded back by ``numpy.float32``.

Data (the same in both interpretations):

- ``g``, the folded constants of one axis: a tuple of ``numpy.float32`` (a row of the
  controller's table; a ``UniTuple(float32, n)`` in the compiled loops) in the order of
  :data:`ARSSMC_ROWS`, :data:`ARSMC_ROWS` or :data:`PID_ROWS`; ``G``: the three axes' rows;
- ``st``, the float32 states of one axis (a tuple; ``S``: the three axes' states), as
  :func:`arssmc_initial32` / :func:`arsmc_initial32` / :func:`pid_initial32` build them;
- ``m32 = (kfx_u, kfy_u, kfz_r, kcx_u, ksy_u, kpsi_r)``: the drift constants times their row's g+
  scale (``controllers._Controller``);
- ``pose``, ``vel``, ``pos``, ``rvel``, ``racc``: 3-tuples of float32; ``fex`` a float32;
- ``flags``: the law's bound flags (:func:`arssmc_flags`, :func:`arsmc_flags`, :func:`pid_flags`).
"""

from __future__ import annotations

import math

import numpy as np

from .heading import wrap32

_f32 = np.float32
_ZERO = _f32(0.0)
_HALF, _ONE = _f32(0.5), _f32(1.0)

# ----------------------------------------------------------------------------- float32 sin/cos
# The firmware's sin/cos (one reduction, both functions): avr-libc's sinf + cosf cost ~3,500
# cycles on the ATmega2560; this costs 9 multiplies and 7 adds (plus 2 adds to reduce), 6 and 6
# on the short path, 3 and 2 on the tiny path (both below).
# Reduction: |x| in ((n - 1/2) pi/2, (n + 1/2) pi/2] for n = 0 .. SINCOS_N_TABLE - 1 by comparison
# with SINCOS_LIMITS, then y = (|x| - n P1) - n P2 (Cody-Waite: P1 = pi/2 to 20 bits, so n P1
# is exact and, by Sterbenz's lemma, so is |x| - n P1; P2 = pi/2 - P1). Beyond the table:
# n = rint(|x| 2/pi) by the 1.5 2^23 trick, y = (|x| - n P1) - n P2 with rounded products.
# On [-pi/4, pi/4] (z = y^2): sin y = y + (y z) ((S3 z + S2) z + S1) (Cephes sinf's minimax
# coefficients), cos y = 1 + z (((C3 z + C2) z + C1) z - 1/2) (Cephes cosf's); within 1.1 ulp of
# the exact values. Then the quadrant n mod 4 and the sign of x.
# Short path for |x| <= pi/8 (a heading that stays near 0), tested after the tiny path (below)
# and before the reduction: no reduction, and two terms less of each polynomial, sin y = y + (y z) (T2 z + T1),
# cos y = 1 + z ((D2 z + D1) z - 1/2) with minimax coefficients for [-pi/8, pi/8] (fitted by
# Lawson iterations in float64, relative error of sin, absolute of cos): within 0.9 ulp when
# evaluated in float32; 6 multiplies and 6 adds.
# Tiny path for |x| <= 2^-6 (the heading of a robot that holds it: phi of trajectory I stays
# below 1 mrad), tested before the short one: sin x = x + (x z) U1 with U1 = -1/6 (rounded once),
# cos x = 1 - z/2 (z/2 exact), z = x^2; 3 multiplies and 2 adds. Accuracy (an ulp is float32's at
# the exact value: > |v| 2^-24, and 2^-24 for cos x in [1 - 2^-13, 1)), with x^2 <= 2^-12:
# - sin: the series left out, x^5/120 - ..., is below 2^-24 x / 120; the roundings of z, x z,
#   (x z) U1 and of U1 itself change x^3/6 by at most 4.01 2^-24 x^3/6 <= 0.00017 2^-24 x; so
#   x + (x z) U1 is within 0.0085 ulp of sin x, and its rounding within 0.51 ulp;
# - cos: x^4/24 - ... is below 2^-24 / 24, the rounding of z moves z/2 by at most 2^-24 x^2/2
#   <= 2^-37; so 1 - z/2 is within 0.042 ulp of cos x, and its rounding within 0.55 ulp
# (tests/test_controllers.py measures both against float64 over the tier). The bound is set by
# cos: its dropped x^4/24 must stay well below half an ulp of 1 (2^-25), i.e. z^2/24 < 2^-25,
# z < 0.87 2^-10, |x| < 0.029; 2^-6 keeps it 12 times smaller, 2^-5 would break it.
SINCOS_S = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)  # S1, S2, S3
SINCOS_C = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)  # C1, C2, C3
SINCOS_SHORT_LIMIT = math.pi / 8  # float64; rounded once (the C compares bit patterns)
SINCOS_SHORT_S = (-0.16666463036136786, 0.008290754909119747)  # T1, T2
SINCOS_SHORT_C = (0.04166632687127489, -0.0013829393658398035)  # D1, D2
SINCOS_TINY_LIMIT = 2.0 ** -6  # exact in float32
SINCOS_TINY_S = -1.0 / 6.0  # U1; float64, rounded once
SINCOS_N_TABLE = 9
SINCOS_P1 = round(math.pi / 2 * 2 ** 19) / 2 ** 19  # 1.5707969665527344: 20 significant bits
SINCOS_P2 = math.pi / 2 - SINCOS_P1
SINCOS_TWO_OVER_PI = 2.0 / math.pi
SINCOS_MAGIC = 1.5 * 2.0 ** 23  # x + MAGIC rounds x (|x| < 2^22) to an integer, in the low bits
SINCOS_LIMITS = tuple((n + 0.5) * math.pi / 2 for n in range(SINCOS_N_TABLE))  # float64; rounded once
SINCOS_NP1 = tuple(n * SINCOS_P1 for n in range(SINCOS_N_TABLE))  # exact in float32
SINCOS_NP2 = tuple(n * SINCOS_P2 for n in range(SINCOS_N_TABLE))  # float64; rounded once

_S = tuple(_f32(v) for v in SINCOS_S)
_C = tuple(_f32(v) for v in SINCOS_C)
_LIM = tuple(_f32(v) for v in SINCOS_LIMITS)
_NP1 = tuple(_f32(v) for v in SINCOS_NP1)
_NP2 = tuple(_f32(v) for v in SINCOS_NP2)
_P1, _P2 = _f32(SINCOS_P1), _f32(SINCOS_P2)
_TWO_OVER_PI, _MAGIC = _f32(SINCOS_TWO_OVER_PI), _f32(SINCOS_MAGIC)
_SHORT_LIM = _f32(SINCOS_SHORT_LIMIT)
_T = tuple(_f32(v) for v in SINCOS_SHORT_S)
_D = tuple(_f32(v) for v in SINCOS_SHORT_C)
_TINY_LIM = _f32(SINCOS_TINY_LIMIT)
_U1 = _f32(SINCOS_TINY_S)


def bits32(x) -> int:
    """The bit pattern of the float32 ``x`` as an integer (the firmware's ``ctl_bits``)."""
    return int(np.full(1, x, dtype=np.float32).view(np.uint32)[0])


def sincos32(x) -> tuple:
    """``(sin x, cos x)`` as the firmware computes them in float32 (see the comment above)."""
    x = _f32(x)
    neg = math.copysign(1.0, x) < 0.0
    ax = abs(x)
    if ax <= _TINY_LIM:
        z = ax * ax
        s = ax + (ax * z) * _U1
        c = _ONE - z * _HALF  # the firmware halves by the exponent (ctl_half): the same bits
        return (-s if neg else s), c
    if ax <= _SHORT_LIM:
        T1, T2 = _T
        D1, D2 = _D
        z = ax * ax
        s = ax + (ax * z) * (T2 * z + T1)
        c = _ONE + z * ((D2 * z + D1) * z - _HALF)
        return (-s if neg else s), c
    n = 0
    while n < SINCOS_N_TABLE and not ax <= _LIM[n]:  # NaN runs off the table, as in the C
        n += 1
    if n == 0:
        y = ax
        q = 0
    elif n < SINCOS_N_TABLE:
        y = (ax - _NP1[n]) - _NP2[n]
        q = n & 3
    else:
        m = ax * _TWO_OVER_PI + _MAGIC
        fn = m - _MAGIC
        q = bits32(m) & 3
        y = (ax - fn * _P1) - fn * _P2
    S1, S2, S3 = _S
    C1, C2, C3 = _C
    z = y * y
    s = y + (y * z) * ((S3 * z + S2) * z + S1)
    c = _ONE + z * (((C3 * z + C2) * z + C1) * z - _HALF)
    if q == 1:
        s, c = c, -s
    elif q == 2:
        s, c = -s, -c
    elif q == 3:
        s, c = -c, s
    if neg:
        s = -s
    return s, c


# ----------------------------------------------------------------------------- shared rules
def mu_term32(mus, sd, delta):
    """``mu sat(sd / delta)`` of the float32 path, with ``mus = mu / delta``."""
    if abs(sd) <= delta:
        return mus * sd
    return _f32(math.copysign(mus * delta, sd))


def clip_mag32(x, t):
    """``x`` with its magnitude bounded by ``t >= 0``, ``copysign(t, x)`` beyond it; a NaN becomes
    ``+-t``. The firmware compares the bit patterns' magnitudes as integers; for ``t >= 0`` that
    is ``not |x| <= t``, which is what is evaluated here."""
    if not abs(x) <= t:
        return _f32(math.copysign(t, x))
    return x


def floor32(x, t):
    """``max(x, t)`` for ``t >= +0``: ``t`` when ``x < t`` or the sign bit of ``x`` is set (``-0``,
    a negative NaN), else ``x``. The firmware compares the bit patterns as int32, which is the
    same for ``t >= +0``."""
    if x < t or math.copysign(1.0, x) < 0.0:
        return t
    return x


def is_pos_zero(x) -> bool:
    """``x`` is +0 (bit pattern 0): the float32 path's test for a reference that is zero."""
    return x == 0 and math.copysign(1.0, x) > 0


def sub_ref32(r, x):
    """``r - x`` of the float32 path, but ``-x`` when ``r`` is +0 (an axis whose reference is
    identically zero costs no subtraction on the board; ``-x`` and ``0 - x`` differ only in the
    sign of a zero result, and this rule fixes which one)."""
    return -x if is_pos_zero(r) else r - x


def errors32(rp, rv, pj, vj, heading):
    """``(e, edot)`` of one axis: reference ``rp``, ``rv`` minus measurement ``pj``, ``vj``
    (:func:`sub_ref32`), the heading's error reduced by ``heading.wrap32``."""
    e = sub_ref32(rp, pj)
    if heading:
        e = wrap32(e)
    return e, sub_ref32(rv, vj)


def drag_term32(in_law, rv, ra):
    """``(folds, add)`` for an axis (module docstring of ``controllers``, dtype): whether the law
    takes the axis's drag into its edot gain (``in_law``: the law handles the axis's drag, and
    its velocity and acceleration references are +0), and whether it adds the term instead."""
    if not in_law:
        return False, False
    folds = is_pos_zero(ra) and is_pos_zero(rv)
    return folds, not folds


def allocate32(phi, vx, vy, fex, wx, wy, wp, model, m32):
    """The float32 path's ``g+(phi) (w - f)`` (``model``) or ``g+(phi) w`` as the four wheel
    voltages (module docstring of :mod:`arssmc.core.controllers`, dtype): ``w`` carries the g+
    scales, and with the drift model the drag terms the law adds (:func:`drag_term32`)."""
    kfx, kfy, _kfz, kcx, ksy, kpsi = m32  # (kfz: in wp)
    s, c = sincos32(phi)
    arx = c * wx + s * wy
    ary = c * wy - s * wx
    if model:
        if kfx == kfy:
            if kcx != _ZERO:
                arx = arx + fex * kcx
            if ksy != _ZERO:
                ary = ary - fex * ksy
        else:
            vxr = c * vx + s * vy
            vyr = c * vy - s * vx
            arx = arx + (kfx * vxr + fex * kcx)
            ary = ary + (kfy * vyr - fex * ksy)
    aph = wp
    if model and kpsi != _ZERO:
        aph = aph - fex * kpsi
    p = arx + ary
    m = ary - arx
    return (m + aph, p - aph, m - aph, p + aph)


def saturated32(u, vmax) -> bool:
    """Whether some commanded voltage exceeds ``vmax`` (the anti-windup's test)."""
    return abs(u[0]) > vmax or abs(u[1]) > vmax or abs(u[2]) > vmax or abs(u[3]) > vmax


# ----------------------------------------------------------------------------- ARSSMC
# the folded constants of one axis, in this order (float64 expressions of arssmc_table, rounded
# once; c = the g+ scale of the axis, kf its drag constant)
ARSSMC_ROWS = ("kp_over_kd", "kih2_over_kd", "kaph2", "c_kp_over_kd", "c_kp_over_kd_drag", "c_over_h2",
               "c_h2_rho_h2_kd3", "c_h2_gamma_over_delta_kd2", "delta_over_kd", "c_kd_lambda_max_h",
               "c_kd_mu_max_over_delta", "c_scale", "kd_h", "kd", "inv_c_kd_h", "delta_over_c_kd",
               "c_kd_lambda_min_h", "sigma_max_over_h_kd", "error_max", "h_leakage", "c_kd_lambda0_h",
               "c_kd_mu0_over_delta")


def arssmc_table(g, period_s: float, gscale, drag) -> dict:
    """The float64 values of :data:`ARSSMC_ROWS` (name -> 3 values) for the gains ``g``
    (``spec.ArssmcGains``), ``gscale`` = the g+ scales ``(ku, ku, kr)`` and ``drag`` =
    ``(kfx_u, kfy_u, kfz_r)`` of the controller's robot (float64)."""
    h = period_s
    h2 = 0.5 * h
    c = gscale
    kd = g.kd
    ckd = [s * d for s, d in zip(c, kd)]
    return {
        "kp_over_kd": [p / d for p, d in zip(g.kp, kd)],
        "kih2_over_kd": [h2 * i / d for i, d in zip(g.ki, kd)],
        "kaph2": [h2 * k for k in g.kappa],
        "c_kp_over_kd": [s * p / d for s, p, d in zip(c, g.kp, kd)],
        "c_kp_over_kd_drag": [s * p / d - f for s, p, d, f in zip(c, g.kp, kd, drag)],
        "c_over_h2": [s / h2 for s in c],
        "c_h2_rho_h2_kd3": [s * h2 * r * h * h * d ** 3 for s, r, d in zip(c, g.rho, kd)],
        "c_h2_gamma_over_delta_kd2": [s * h2 * y / dl * d * d for s, y, dl, d in zip(c, g.gamma, g.delta, kd)],
        "delta_over_kd": [dl / d for dl, d in zip(g.delta, kd)],
        "c_kd_lambda_max_h": [s * v * h for s, v in zip(ckd, g.lambda_max)],
        "c_kd_mu_max_over_delta": [s * m / dl for s, m, dl in zip(ckd, g.mu_max, g.delta)],
        "c_scale": list(c),
        "kd_h": [d * h for d in kd],
        "kd": list(kd),
        "inv_c_kd_h": [1.0 / (s * h) for s in ckd],
        "delta_over_c_kd": [dl / s for s, dl in zip(ckd, g.delta)],
        "c_kd_lambda_min_h": [s * v * h for s, v in zip(ckd, g.lambda_min)],
        "sigma_max_over_h_kd": [v / (h * d) for v, d in zip(g.sigma_max, kd)],
        "error_max": list(g.error_max),
        "h_leakage": [h * v for v in g.leakage],
        "c_kd_lambda0_h": [s * v * h for s, v in zip(ckd, g.lambda0)],
        "c_kd_mu0_over_delta": [s * m / dl for s, m, dl in zip(ckd, g.mu0, g.delta)],
    }


def rows32(table: dict, names) -> tuple:
    """The per-axis rows ``G`` (3 tuples of float32, in the order of ``names``) of ``table``."""
    return tuple(tuple(_f32(table[n][j]) for n in names) for j in range(3))


def arssmc_flags(g) -> tuple:
    """``(sigma bounded, error clipped, leaks)``: a clip is made on every axis once one axis has a
    finite bound (an infinite bound clips only a NaN); the leakage once one axis has one."""
    return (any(math.isfinite(v) for v in g.sigma_max), any(math.isfinite(v) for v in g.error_max),
            any(v > 0 for v in g.leakage))


def arssmc_initial32(g) -> tuple:
    """The states of an axis after ``reset``: ``(sigs, lams, mus, A, B, sd1)`` = ``(0, c kd lambda0 h,
    c kd mu0 / delta, 0, 0, 0)`` (``g``: the axis's row)."""
    return (_ZERO, g[20], g[21], _ZERO, _ZERO, _ZERO)


def arssmc_axis32(g, st, e, ed, ra, vj, fold, add_drag, kf, first, adapt, flags):
    """One axis of the ARSSMC law (``controllers`` module docstring, dtype, ARSSMC): the error
    ``e`` and its rate ``ed`` (:func:`errors32`), the acceleration reference ``ra``, the measured
    velocity ``vj``, the drag rule ``fold``/``add_drag`` (:func:`drag_term32`) with the axis's
    drag constant ``kf``; returns the new states and the output, ``(sigs, lams, mus, A, B, sd, w)``
    (``w`` = c w_j)."""
    (kpd, kih2d, kaph2, ckpd, ckpdf, kwd, kl, kms, dl, lmaxs, mmaxs, cs, _kdh, _kd, _ich, _dlc,
     lmins, smaxs, emax, hleak, lam0s, mu0s) = g
    sigs, lams, mus, A, B, s1 = st
    sig_bounded, e_clipped, leaks = flags
    if e_clipped:
        e = clip_mag32(e, emax)
    P = kpd * e + ed
    ke = kih2d * e
    if first:
        y = _ZERO
    else:
        sd2 = P + A
        T = s1 + sd2
        y = (B + ke) - kaph2 * sd2
        if adapt:
            lam_new = lams + kl * (sigs * T + s1 * sd2)
            mu_new = mus + kms * (abs(s1) + abs(sd2))
            if leaks:
                lam_new = lam_new - hleak * (lams - lam0s)
                mu_new = mu_new - hleak * (mus - mu0s)
            lams = lam_new
            mus = mu_new
            if lams > lmaxs:
                lams = lmaxs
            lams = floor32(lams, lmins)
            if mus > mmaxs:
                mus = mmaxs
        sigs = sigs + T * _HALF
        if sig_bounded:
            sigs = clip_mag32(sigs, smaxs)
    sd = P + y
    dn = ke - kaph2 * sd
    B = y + dn
    A = B + dn
    v = (ckpdf if fold else ckpd) * ed + kwd * dn
    if not is_pos_zero(ra):
        v = v + cs * ra
    w = (v + lams * sigs) + mu_term32(mus, sd, dl)
    if add_drag:
        w = w + kf * vj
    return sigs, lams, mus, A, B, sd, w


def arssmc_outputs32(g, a) -> tuple:
    """``(sigma, lam, mu, sigmadot)`` of an axis from its result ``a`` of :func:`arssmc_axis32`."""
    return a[0] * g[12], a[1] * g[14], a[2] * g[15], a[5] * g[13]


def arssmc_step32(G, S, pose, vel, fex, pos, rvel, racc, first, adapt, flags, m32):
    """One sample of the ARSSMC float32 law: the three axes (:func:`arssmc_axis32`, states ``S``)
    and the allocation with the drift model; returns ``(a, b, c, u)``, the axes' results and
    the four commanded voltages."""
    iso = m32[0] == m32[1]  # isotropic drag: x and y carry theirs in the law too
    e, ed = errors32(pos[0], rvel[0], pose[0], vel[0], False)
    fold, add = drag_term32(iso, rvel[0], racc[0])
    a = arssmc_axis32(G[0], S[0], e, ed, racc[0], vel[0], fold, add, m32[0], first, adapt, flags)
    e, ed = errors32(pos[1], rvel[1], pose[1], vel[1], False)
    fold, add = drag_term32(iso, rvel[1], racc[1])
    b = arssmc_axis32(G[1], S[1], e, ed, racc[1], vel[1], fold, add, m32[1], first, adapt, flags)
    e, ed = errors32(pos[2], rvel[2], pose[2], vel[2], True)
    fold, add = drag_term32(True, rvel[2], racc[2])
    c = arssmc_axis32(G[2], S[2], e, ed, racc[2], vel[2], fold, add, m32[2], first, adapt, flags)
    u = allocate32(pose[2], vel[0], vel[1], fex, a[6], b[6], c[6], True, m32)
    return a, b, c, u


# ----------------------------------------------------------------------------- ARSMC
ARSMC_ROWS = ("kp_over_kd", "kih2_over_kd", "c_kp_over_kd", "c_kp_over_kd_drag", "c_ki_over_kd", "c_kd_lam",
              "c_h2_gamma_over_delta_kd2", "delta_over_kd", "c_kd_mu0_over_delta", "c_kd_mu_max_over_delta",
              "c_scale", "kd", "delta_over_c_kd", "lam", "error_max", "ki_integral_max_over_kd", "h_leakage",
              "kd_over_ki")


def arsmc_table(g, period_s: float, gscale, drag) -> dict:
    """The float64 values of :data:`ARSMC_ROWS` for the gains ``g`` (``spec.ArsmcGains``); ``gscale``
    and ``drag`` as for :func:`arssmc_table`."""
    h2 = 0.5 * period_s
    c = gscale
    kd = g.kd
    ckd = [s * d for s, d in zip(c, kd)]
    return {
        "kp_over_kd": [p / d for p, d in zip(g.kp, kd)],
        "kih2_over_kd": [h2 * i / d for i, d in zip(g.ki, kd)],
        "c_kp_over_kd": [s * p / d for s, p, d in zip(c, g.kp, kd)],
        "c_kp_over_kd_drag": [s * p / d - f for s, p, d, f in zip(c, g.kp, kd, drag)],
        "c_ki_over_kd": [s * i / d for s, i, d in zip(c, g.ki, kd)],
        "c_kd_lam": [s * v for s, v in zip(ckd, g.lam)],
        "c_h2_gamma_over_delta_kd2": [s * h2 * y / dl * d * d for s, y, dl, d in zip(c, g.gamma, g.delta, kd)],
        "delta_over_kd": [dl / d for dl, d in zip(g.delta, kd)],
        "c_kd_mu0_over_delta": [s * m / dl for s, m, dl in zip(ckd, g.mu0, g.delta)],
        "c_kd_mu_max_over_delta": [s * m / dl for s, m, dl in zip(ckd, g.mu_max, g.delta)],
        "c_scale": list(c),
        "kd": list(kd),
        "delta_over_c_kd": [dl / s for s, dl in zip(ckd, g.delta)],
        "lam": list(g.lam),
        "error_max": list(g.error_max),
        "ki_integral_max_over_kd": [i * v / d if i > 0 else math.inf for i, v, d in zip(g.ki, g.integral_max, kd)],
        "h_leakage": [period_s * v for v in g.leakage],
        "kd_over_ki": [d / i if i > 0 else 0.0 for d, i in zip(kd, g.ki)],
    }


def arsmc_flags(g) -> tuple:
    """``(Z bounded, error clipped, leaks)``, as :func:`arssmc_flags`."""
    return (any(math.isfinite(v) for v in g.integral_max), any(math.isfinite(v) for v in g.error_max),
            any(v > 0 for v in g.leakage))


def arsmc_initial32(g) -> tuple:
    """The states of an axis after ``reset``: ``(Z, E, Zp, s1, mus)`` = ``(0, 0, 0, 0, c kd mu0 / delta)``."""
    return (_ZERO, _ZERO, _ZERO, _ZERO, g[8])


def arsmc_axis32(g, st, e, ed, ra, vj, fold, add_drag, kf, first, adapt, flags):
    """One axis of the ARSMC law (``controllers`` module docstring, dtype, ARSMC), the arguments
    as for :func:`arssmc_axis32`; returns ``(Z, E, Zp, s, mus, w)``."""
    (kpd, kih2d, ckpd, ckpdf, kidc, lamc, kms, dl, mu0s, mmaxs, cs, _kd, _dlc, _lam, emax, zmaxs, hleak,
     _kdki) = g
    _Z, E, Zp, s1, mus = st
    z_bounded, e_clipped, leaks = flags
    if e_clipped:
        e = clip_mag32(e, emax)
    P = kpd * e + ed
    ke = kih2d * e
    if first:
        Z = _ZERO
    else:
        Z = E + ke
        if z_bounded:
            Z = clip_mag32(Z, zmaxs)
        s2 = P + Zp
        if adapt:
            m = mus + kms * (abs(s1) + abs(s2))
            if leaks:
                m = m - hleak * (mus - mu0s)
            mus = m if not m > mmaxs else mmaxs
    s = P + Z
    E = Z + ke
    v = (ckpdf if fold else ckpd) * ed + kidc * e
    if not is_pos_zero(ra):
        v = v + cs * ra
    w = (v + lamc * s) + mu_term32(mus, s, dl)
    if add_drag:
        w = w + kf * vj
    return Z, E, E + ke, s, mus, w


def arsmc_outputs32(g, a) -> tuple:
    """``(sigma, lam, mu)`` of an axis from its result ``a`` of :func:`arsmc_axis32`."""
    return a[3] * g[11], g[13], a[4] * g[12]


def arsmc_step32(G, S, pose, vel, fex, pos, rvel, racc, first, adapt, flags, m32):
    """One sample of the ARSMC float32 law, as :func:`arssmc_step32`."""
    iso = m32[0] == m32[1]
    e, ed = errors32(pos[0], rvel[0], pose[0], vel[0], False)
    fold, add = drag_term32(iso, rvel[0], racc[0])
    a = arsmc_axis32(G[0], S[0], e, ed, racc[0], vel[0], fold, add, m32[0], first, adapt, flags)
    e, ed = errors32(pos[1], rvel[1], pose[1], vel[1], False)
    fold, add = drag_term32(iso, rvel[1], racc[1])
    b = arsmc_axis32(G[1], S[1], e, ed, racc[1], vel[1], fold, add, m32[1], first, adapt, flags)
    e, ed = errors32(pos[2], rvel[2], pose[2], vel[2], True)
    fold, add = drag_term32(True, rvel[2], racc[2])
    c = arsmc_axis32(G[2], S[2], e, ed, racc[2], vel[2], fold, add, m32[2], first, adapt, flags)
    u = allocate32(pose[2], vel[0], vel[1], fex, a[5], b[5], c[5], True, m32)
    return a, b, c, u


# ----------------------------------------------------------------------------- PID
PID_ROWS = ("kp_scaled", "kd_scaled", "kih2_scaled", "integral_error_max", "ki_integral_max_scaled", "inv_c_ki")


def pid_table(g, period_s: float, gscale) -> dict:
    """The float64 values of :data:`PID_ROWS` for the gains ``g`` (``spec.PidGains``), the g+ scales
    ``gscale`` folded into them."""
    h2 = 0.5 * period_s
    c = gscale
    return {
        "kp_scaled": [p * s for p, s in zip(g.kp, c)],
        "kd_scaled": [d * s for d, s in zip(g.kd, c)],
        "kih2_scaled": [(h2 * i) * s for i, s in zip(g.ki, c)],
        "integral_error_max": list(g.integral_error_max),
        "ki_integral_max_scaled": [(i * v if i > 0 else math.inf) * s for i, v, s in zip(g.ki, g.integral_max, c)],
        "inv_c_ki": [1.0 / (i * s) if i > 0 else 0.0 for i, s in zip(g.ki, c)],
    }


def pid_flags(g) -> tuple:
    """``(Z bounded, integrated error clipped)``, as :func:`arssmc_flags`."""
    return (any(math.isfinite(v) for v in g.integral_max), any(math.isfinite(v) for v in g.integral_error_max))


def pid_initial32(g) -> tuple:
    """The states of an axis after ``reset``: ``(Z, E)`` = ``(0, 0)``."""
    return (_ZERO, _ZERO)


def pid_axis32(g, st, e, ed, first, flags):
    """One axis of the PID law (``controllers`` module docstring, dtype, PID); returns ``(Z, E, w)``."""
    kpu, kdu, kih2u, emax, zmaxu, _inv = g
    _Z, E = st
    z_bounded, e_clipped = flags
    P = kpu * e + kdu * ed
    ke = kih2u * (clip_mag32(e, emax) if e_clipped else e)
    Z = _ZERO if first else E + ke
    if z_bounded and not first:
        Z = clip_mag32(Z, zmaxu)
    return Z, Z + ke, P + Z


def pid_step32(G, S, pose, vel, fex, pos, rvel, racc, first, flags, m32):
    """One sample of the PID float32 law (no drift model in the allocation), as :func:`arssmc_step32`."""
    e, ed = errors32(pos[0], rvel[0], pose[0], vel[0], False)
    a = pid_axis32(G[0], S[0], e, ed, first, flags)
    e, ed = errors32(pos[1], rvel[1], pose[1], vel[1], False)
    b = pid_axis32(G[1], S[1], e, ed, first, flags)
    e, ed = errors32(pos[2], rvel[2], pose[2], vel[2], True)
    c = pid_axis32(G[2], S[2], e, ed, first, flags)
    u = allocate32(pose[2], vel[0], vel[1], fex, a[2], b[2], c[2], False, m32)
    return a, b, c, u


JITABLE = (wrap32, bits32, sincos32, mu_term32, clip_mag32, floor32, is_pos_zero, sub_ref32, errors32,
           drag_term32, allocate32, saturated32, arssmc_initial32, arssmc_axis32, arssmc_outputs32,
           arssmc_step32, arsmc_initial32, arsmc_axis32, arsmc_outputs32, arsmc_step32, pid_initial32,
           pid_axis32, pid_step32)
INLINE = (arssmc_step32, arsmc_step32, pid_step32)  # inlined by the compiled loops
