"""Compiled closed loop of the ARSMC and PID baselines, the counterpart of :mod:`arssmc.tune_eval`.

:func:`run` performs what :func:`arssmc.core.sim.simulate` performs for an ARSMC or a PID
controller in float32 (sensor -> estimator -> controller -> clip -> plant, the same order,
the same divergence rules), on a :class:`arssmc.tune_eval.Prepared` scenario: the same plant
kernel (``tune_eval._KERNEL``), the same ``sincos32``, the same board-like actuation (output
delay, 8-bit PWM) and the same on-the-fly metrics, so a run's result vector has the layout
of :data:`arssmc.tune_eval.RESULT_FIELDS` (``mu_peak``: ARSMC's mu, 0 for PID).

The laws are the float32 paths of :class:`arssmc.core.controllers.Arsmc` and
:class:`arssmc.core.controllers.Pid` operation for operation; their folded constants are read
from a float32 reference controller built for the same robot (:func:`fold_gains`), so the
constants are the reference's by construction, and so are the bounds of the laws (ARSMC's
``error_max``, ``integral_max`` and ``leakage`` of mu; PID's ``integral_error_max`` and
``integral_max``, the clips of ``controllers.clip_mag32``) and whether they apply
(``tests/test_robustness.py`` checks the runs against the reference model bit for bit, with
and without bounds reached).
"""

from __future__ import annotations

import math

import numpy as np

from .core.controllers import make_controller
from .core.spec import Spec
from .tune_eval import (_KERNEL, _SINCOS, N_RESULT, Prepared, _clip_mag32, _pwm_volts, _sincos32,
                        _wrap32, _wrap_pi)

LAW_CODES = {"arsmc": 1, "pid": 2}
# rows of the folded table (float32, (18, 3)): the Arsmc float32 path's constants, its bounds
# (ROW_EMAX: the error's clip, ROW_ZMAX: Z's projection, ROW_HLEAK: h leakage) and ROW_FLAGS =
# (Z bounded, error clipped, leaks) as 1/0 (the reference's ``_bounded32`` and ``_leaks``: an
# infinite bound still clips a NaN once any axis has a finite one); PID uses rows 0-2 for its
# gains (kp ku, kd ku, h/2 ki ku), ROW_EMAX for the clip of the error its integral integrates,
# ROW_ZMAX for its Z's bound, ROW_FLAGS, and leaves the rest 0
ARSMC_ROWS = ("_kpd", "_kih2d", "_kpdc", "_kpdcf", "_kidc", "_lamc", "_kmsc", "_dl", "_mu0c", "_mmaxc",
              "_cs", "_kd32", "_dlc", "_lamf", "_emax", "_zmaxc", "_hleak")
PID_ROWS = ("_kpu", "_kdu", "_kih2u")
ROW_EMAX, ROW_ZMAX, ROW_HLEAK, ROW_FLAGS = 14, 15, 16, 17
PID_BOUND_ROWS = {ROW_EMAX: "_emax", ROW_ZMAX: "_zmaxu"}


def fold_gains(spec: Spec, kind: str, gains, psi_rad: float = 0.0, lever_m: float = 0.0) -> np.ndarray:
    """The (18, 3) float32 constant table of ``kind`` with ``gains`` for ``spec.robot`` (the
    controller's robot), taken from a float32 :func:`arssmc.core.controllers.make_controller`."""
    if kind not in LAW_CODES:
        raise ValueError(f"kind: expected arsmc or pid, got {kind!r}")
    c = spec.controller
    ctl = make_controller(kind, gains, spec.robot, spec.supply, c.anti_windup, c.period_s, np.float32,
                          psi_rad, lever_m)
    rows = dict(enumerate(ARSMC_ROWS)) if kind == "arsmc" else {**dict(enumerate(PID_ROWS)), **PID_BOUND_ROWS}
    table = np.zeros((ROW_FLAGS + 1, 3), dtype=np.float32)
    for i, name in rows.items():
        table[i] = np.array(getattr(ctl, name), dtype=np.float32)
    z_bounded, e_clipped = ctl._bounded32
    table[ROW_FLAGS] = (z_bounded, e_clipped, getattr(ctl, "_leaks", False))
    return table


def run(prep: Prepared, kind: str, table: np.ndarray) -> np.ndarray:
    """One closed-loop run of ``kind`` ('arsmc' or 'pid') with the constants ``table``
    (:func:`fold_gains`) on ``prep``; returns the ``tune_eval.RESULT_FIELDS`` vector (cost =
    IAE_x + IAE_y + IAE_phi; no pruning, no sampled-data check)."""
    out = np.empty(N_RESULT)
    closed_loop(LAW_CODES[kind], table, _SINCOS, prep.consts, prep.iflags, prep.scal, prep.quant,
                prep.ref, prep.cref, prep.fex, prep.noise, prep.x0, prep.p, prep.terms, out)
    return out


def _closed_loop(law, cg, sc, consts, iflags, scal, quant, ref, cref, fexs, noise, x0, p, terms, out):
    """The compiled loop (module docstring); ``law`` 1 = ARSMC, 2 = PID; writes ``out``."""
    kernel = _KERNEL
    f32 = np.float32
    zero = f32(0.0)
    pid = law == 2
    kfx, kfy, kfz, kcx, ksy, kpsi = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    vmax32, est_a, est_b = consts[10], consts[11], consts[12]
    freeze = iflags[0] != 0
    use_est = iflags[1] != 0
    lat = iflags[2]
    n_steps = iflags[3]
    n_sub = iflags[4]
    clip = iflags[5] != 0
    pwm = iflags[6] != 0
    rate = scal[0]
    e_max = scal[1]
    u_max = scal[2]
    vsup = scal[3]
    fex_n, fex_t0, fex_t1 = scal[4], scal[5], scal[6]
    h = 1.0 / rate
    delay = scal[8]
    dq = int(delay)
    dr = delay - dq
    n_a = 0
    if dr > 0.0:
        n_a = int(round(n_sub * dr))
        n_a = 1 if n_a < 1 else (n_sub - 1 if n_a > n_sub - 1 and n_sub > 1 else n_a)
    n_b = n_sub - n_a if n_sub - n_a >= 1 else 1
    u_hist = np.zeros((dq + 2, 4))
    pwm_scale = f32(255.0 / vsup)
    # controller states (float32): Arsmc's Z, E, Zp, previous s, c kd mu / delta; Pid's E
    Es = np.zeros(3, dtype=np.float32)
    Zps = np.zeros(3, dtype=np.float32)
    s1v = np.zeros(3, dtype=np.float32)
    mus = np.zeros(3, dtype=np.float32)
    so = np.zeros(3, dtype=np.float32)
    mo = np.zeros(3, dtype=np.float32)
    w = np.zeros(3, dtype=np.float32)
    if not pid:
        for j in range(3):
            mus[j] = cg[8, j]
    z_bounded = cg[17, 0] != zero
    e_clipped = cg[17, 1] != zero
    leaks = cg[17, 2] != zero
    iso = kfx == kfy
    est_p = np.zeros(3, dtype=np.float32)
    est_v = np.zeros(3, dtype=np.float32)
    hist = np.empty((lat + 1, 6))
    first = True
    sat_prev = False
    x, y, phi, xd, yd, phid = x0[0], x0[1], x0[2], x0[3], x0[4], x0[5]
    iae = np.zeros(3)
    energy = np.zeros(4)
    tv = np.zeros(4)
    mu_peak = np.full(3, -np.inf)
    u_prev = np.zeros(4)
    sat_count = 0
    status = 0
    t_bad = np.nan
    covered = 0
    n_int = 0
    for k in range(n_steps + 1):
        t = k / rate
        s = x + y + phi + xd + yd + phid
        if s - s != 0.0:
            status = 1
            t_bad = t
            break
        # --- sensor: noise, quantisation, latency
        mx = x + noise[k, 0]
        my = y + noise[k, 1]
        mp = phi + noise[k, 2]
        if quant[0] > 0.0:
            mx = quant[0] * math.floor(mx / quant[0] + 0.5)
        if quant[1] > 0.0:
            my = quant[1] * math.floor(my / quant[1] + 0.5)
        if quant[2] > 0.0:
            mp = quant[2] * math.floor(mp / quant[2] + 0.5)
        mp = _wrap_pi(mp)
        slot = k % (lat + 1)
        hist[slot, 0] = mx
        hist[slot, 1] = my
        hist[slot, 2] = mp
        hist[slot, 3] = xd
        hist[slot, 4] = yd
        hist[slot, 5] = phid
        src = (k - lat) % (lat + 1) if k >= lat else 0
        p0 = f32(hist[src, 0])
        p1 = f32(hist[src, 1])
        p2 = f32(hist[src, 2])
        if use_est:
            if k == 0:
                est_p[0] = p0
                est_p[1] = p1
                est_p[2] = p2
            else:
                est_v[0] = est_a * est_v[0] + est_b * (p0 - est_p[0])
                est_v[1] = est_a * est_v[1] + est_b * (p1 - est_p[1])
                est_v[2] = est_a * est_v[2] + est_b * _wrap32(p2 - est_p[2])
                est_p[0] = p0
                est_p[1] = p1
                est_p[2] = p2
            v0, v1, v2 = est_v[0], est_v[1], est_v[2]
        else:
            v0 = f32(hist[src, 3])
            v1 = f32(hist[src, 4])
            v2 = f32(hist[src, 5])
        fex = f32(fexs[k])
        adapt = not (freeze and sat_prev)
        for j in range(3):
            if j == 0:
                pj, vj = p0, v0
            elif j == 1:
                pj, vj = p1, v1
            else:
                pj, vj = p2, v2
            rp = f32(cref[k, j])
            rv = f32(cref[k, 3 + j])
            ra = f32(cref[k, 6 + j])
            e = -pj if (rp == zero and math.copysign(1.0, rp) > 0.0) else rp - pj
            if j == 2:
                e = _wrap32(e)
            ed = -vj if (rv == zero and math.copysign(1.0, rv) > 0.0) else rv - vj
            if pid:  # controllers.Pid._step32
                P = cg[0, j] * e + cg[1, j] * ed
                ke = cg[2, j] * (_clip_mag32(e, cg[14, j]) if e_clipped else e)
                Z = zero if first else Es[j] + ke
                if z_bounded and not first:
                    Z = _clip_mag32(Z, cg[15, j])
                w[j] = P + Z
                Es[j] = Z + ke
                continue
            # controllers.Arsmc._step32
            if e_clipped:
                e = _clip_mag32(e, cg[14, j])
            P = cg[0, j] * e + ed
            ke = cg[1, j] * e
            if first:
                Z = zero
            else:
                Z = Es[j] + ke
                if z_bounded:
                    Z = _clip_mag32(Z, cg[15, j])
                s2 = P + Zps[j]
                if adapt:
                    m = mus[j] + cg[6, j] * (abs(s1v[j]) + abs(s2))
                    if leaks:
                        m = m - cg[16, j] * (mus[j] - cg[8, j])
                    mus[j] = m if not m > cg[9, j] else cg[9, j]
            sv = P + Z
            E = Z + ke
            Es[j] = E
            Zps[j] = E + ke
            s1v[j] = sv
            acc0 = ra == zero and math.copysign(1.0, ra) > 0.0
            in_law = j == 2 or iso
            fold = in_law and acc0 and rv == zero and math.copysign(1.0, rv) > 0.0
            v = (cg[3, j] if fold else cg[2, j]) * ed + cg[4, j] * e
            if not acc0:
                v = v + cg[10, j] * ra
            dl = cg[7, j]
            if abs(sv) <= dl:
                mt = mus[j] * sv
            else:
                mt = mus[j] * dl
                if sv < zero:
                    mt = -mt
            w[j] = (v + cg[5, j] * sv) + mt
            if in_law and not fold:
                w[j] = w[j] + (kfx if j == 0 else (kfy if j == 1 else kfz)) * vj
            so[j] = sv * cg[11, j]
            mo[j] = mus[j] * cg[12, j]
        sn, c = _sincos32(p2, sc)
        arx = c * w[0] + sn * w[1]
        ary = c * w[1] - sn * w[0]
        aph = w[2]
        if not pid:  # the drift model (controllers._allocate32 with model)
            if iso:
                if kcx != zero:
                    arx = arx + fex * kcx
                if ksy != zero:
                    ary = ary - fex * ksy
            else:
                vxr = c * v0 + sn * v1
                vyr = c * v1 - sn * v0
                arx = arx + (kfx * vxr + fex * kcx)
                ary = ary + (kfy * vyr - fex * ksy)
            if kpsi != zero:
                aph = aph - fex * kpsi
        pp = arx + ary
        mm = ary - arx
        uc0 = mm + aph
        uc1 = pp - aph
        uc2 = mm - aph
        uc3 = pp + aph
        first = False
        sat_prev = abs(uc0) > vmax32 or abs(uc1) > vmax32 or abs(uc2) > vmax32 or abs(uc3) > vmax32
        u1 = np.float64(uc0)
        u2 = np.float64(uc1)
        u3 = np.float64(uc2)
        u4 = np.float64(uc3)
        su = u1 + u2 + u3 + u4
        sq = np.float64(so[0] + so[1] + so[2] + cg[13, 0] + cg[13, 1] + cg[13, 2] + mo[0] + mo[1]
                        + mo[2])
        if su - su != 0.0 or sq - sq != 0.0:
            status = 1
            t_bad = t
            break
        ex = ref[k, 0] - x
        ey = ref[k, 1] - y
        ep = ref[k, 2] - phi
        bad = (abs(ex) > e_max or abs(ey) > e_max or abs(ep) > e_max or abs(u1) > u_max
               or abs(u2) > u_max or abs(u3) > u_max or abs(u4) > u_max)
        a1_ = u1
        a2_ = u2
        a3_ = u3
        a4_ = u4
        if clip or pwm:
            a1_ = -vsup if a1_ < -vsup else (vsup if a1_ > vsup else a1_)
            a2_ = -vsup if a2_ < -vsup else (vsup if a2_ > vsup else a2_)
            a3_ = -vsup if a3_ < -vsup else (vsup if a3_ > vsup else a3_)
            a4_ = -vsup if a4_ < -vsup else (vsup if a4_ > vsup else a4_)
        if pwm:
            a1_ = _pwm_volts(a1_, vsup, pwm_scale)
            a2_ = _pwm_volts(a2_, vsup, pwm_scale)
            a3_ = _pwm_volts(a3_, vsup, pwm_scale)
            a4_ = _pwm_volts(a4_, vsup, pwm_scale)
        us = k % (dq + 2)
        u_hist[us, 0] = a1_
        u_hist[us, 1] = a2_
        u_hist[us, 2] = a3_
        u_hist[us, 3] = a4_
        covered += 1
        if not (abs(u1) <= vsup and abs(u2) <= vsup and abs(u3) <= vsup and abs(u4) <= vsup):
            sat_count += 1
        if k > 0:
            tv[0] += abs(a1_ - u_prev[0])
            tv[1] += abs(a2_ - u_prev[1])
            tv[2] += abs(a3_ - u_prev[2])
            tv[3] += abs(a4_ - u_prev[3])
        u_prev[0] = a1_
        u_prev[1] = a2_
        u_prev[2] = a3_
        u_prev[3] = a4_
        for j in range(3):
            m64 = np.float64(mo[j])
            if m64 > mu_peak[j]:
                mu_peak[j] = m64
        if k < n_steps:
            n_int += 1
            iae[0] += abs(ex) * h
            iae[1] += abs(ey) * h
            iae[2] += abs(ep) * h
            energy[0] += a1_ * a1_ * h
            energy[1] += a2_ * a2_ * h
            energy[2] += a3_ * a3_ * h
            energy[3] += a4_ * a4_ * h
        if bad:
            status = 1
            t_bad = t
            break
        if k < n_steps:
            if delay == 0.0:
                x, y, phi, xd, yd, phid = kernel(x, y, phi, xd, yd, phid, a1_, a2_, a3_, a4_, t, h,
                                                 n_sub, p, terms, fex_n, fex_t0, fex_t1)
            else:
                if dr > 0.0:
                    i = k - dq - 1
                    b1 = b2 = b3 = b4 = 0.0
                    if i >= 0:
                        r_ = i % (dq + 2)
                        b1, b2, b3, b4 = u_hist[r_, 0], u_hist[r_, 1], u_hist[r_, 2], u_hist[r_, 3]
                    x, y, phi, xd, yd, phid = kernel(x, y, phi, xd, yd, phid, b1, b2, b3, b4, t,
                                                     dr * h, n_a, p, terms, fex_n, fex_t0, fex_t1)
                i = k - dq
                b1 = b2 = b3 = b4 = 0.0
                if i >= 0:
                    r_ = i % (dq + 2)
                    b1, b2, b3, b4 = u_hist[r_, 0], u_hist[r_, 1], u_hist[r_, 2], u_hist[r_, 3]
                x, y, phi, xd, yd, phid = kernel(x, y, phi, xd, yd, phid, b1, b2, b3, b4, t + dr * h,
                                                 h - dr * h, n_b, p, terms, fex_n, fex_t0, fex_t1)
    out[0] = status
    out[1] = t_bad
    out[2] = iae[0]
    out[3] = iae[1]
    out[4] = iae[2]
    for i in range(4):
        out[5 + i] = energy[i]
        out[9 + i] = tv[i]
    out[13] = sat_count / covered if covered > 0 else np.nan
    for j in range(3):
        out[14 + j] = mu_peak[j] if covered > 0 else np.nan
    out[17] = iae[0] + iae[1] + iae[2]
    out[18] = n_int


import numba  # noqa: E402  (a dependency of the compiled evaluators)

closed_loop = numba.njit(cache=True)(_closed_loop)
