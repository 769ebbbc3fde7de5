"""Compiled closed loop of the ARSMC and PID baselines, the counterpart of :mod:`arssmc.tune_eval`.

:func:`run` performs what :func:`arssmc.core.sim.simulate` performs for an ARSMC or a PID
controller in float32 (sensor -> estimator -> controller -> clip -> plant, the same order,
the same divergence rules), on a :class:`arssmc.tune_eval.Prepared` scenario, with the
stepping of the tuner's loop (``tune_eval._sense``, ``_allocate``, ``_record``, ``_advance``:
sensor and estimator, the allocation, board-like actuation (output delay, 8-bit PWM),
the on-the-fly metrics and the plant kernel), so a run's result vector has the layout of
:data:`arssmc.tune_eval.RESULT_FIELDS` (``mu_peak``: ARSMC's mu, 0 for PID).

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
from .tune_eval import (_SINCOS, N_RESULT, Prepared, _advance, _allocate, _buffers, _clip_mag32, _record,
                        _sense, _wrap32, _write_result)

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
    f32 = np.float32
    zero = f32(0.0)
    pid = law == 2
    kfx, kfy, kfz = consts[0], consts[1], consts[2]
    h = 1.0 / scal[0]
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
    x, y, phi, xd, yd, phid = x0[0], x0[1], x0[2], x0[3], x0[4], x0[5]
    first = True
    hist, est, meas, u_hist, acc, u_prev, mu_peak = _buffers(iflags, scal)
    adapt = True
    status = 0
    for k in range(iflags[3] + 1):
        status = _sense(k, x, y, phi, xd, yd, phid, noise, quant, iflags, consts, hist, est, meas)
        if status != 0:  # non-finite plant state: not recorded
            break
        for j in range(3):
            pj, vj = meas[j], meas[3 + j]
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
        arx, ary, aph = _allocate(k, w, meas, fexs, consts, sc, not pid)  # PID: no drift model
        first = False
        ex = ref[k, 0] - x
        ey = ref[k, 1] - y
        ep = ref[k, 2] - phi
        sq = np.float64(so[0] + so[1] + so[2] + cg[13, 0] + cg[13, 1] + cg[13, 2] + mo[0] + mo[1]
                        + mo[2])
        a1_, a2_, a3_, a4_, adapt, recorded, bad = _record(k, h, arx, ary, aph, sq, ex, ey, ep, iflags,
                                                           scal, consts, u_hist, acc, u_prev)
        if not recorded:  # non-finite controller output
            status = 1
            break
        for j in range(3):
            m64 = np.float64(mo[j])
            if m64 > mu_peak[j]:
                mu_peak[j] = m64
        if bad:
            status = 1
            break
        x, y, phi, xd, yd, phid = _advance(k, h, x, y, phi, xd, yd, phid, a1_, a2_, a3_, a4_, iflags,
                                           scal, u_hist, p, terms)
    _write_result(out, status, k, scal, acc, mu_peak, acc[0] + acc[1] + acc[2])


import numba  # noqa: E402  (a dependency of the compiled evaluators)

closed_loop = numba.njit(cache=True)(_closed_loop)
