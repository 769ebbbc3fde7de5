"""Compiled closed loop of the ARSMC and PID baselines, the counterpart of :mod:`arssmc.tune_eval`.

:func:`run` performs what :func:`arssmc.core.sim.simulate` performs for an ARSMC or a PID
controller in float32 (sensor -> estimator -> controller -> clip -> plant, the same order,
the same divergence rules), on a :class:`arssmc.tune_eval.Prepared` scenario, with the
stepping of the tuner's loop (``tune_eval._sense``, ``_law_inputs``, ``_record``, ``_advance``:
sensor and estimator, board-like actuation (output delay, 8-bit PWM), the on-the-fly metrics
and the plant kernel), so a run's result vector has the layout of
:data:`arssmc.tune_eval.RESULT_FIELDS` (``mu_peak``: ARSMC's mu, 0 for PID).

The laws are the float32 paths of :class:`arssmc.core.controllers.Arsmc` and
:class:`arssmc.core.controllers.Pid` themselves: the functions of :mod:`arssmc.core.law32`
(``arsmc_step32``, ``pid_step32``, the allocation included) compiled into the loop, with the
folded constants and bound flags of a float32 reference controller built for the same robot
(:func:`fold_gains`), so the constants are the reference's by construction, and so are the
bounds of the laws (ARSMC's ``error_max``, ``integral_max`` and ``leakage`` of mu; PID's
``integral_error_max`` and ``integral_max``) and whether they apply (``tests/test_robustness.py``
checks the runs against the reference model bit for bit, with and without bounds reached).
"""

from __future__ import annotations

import numpy as np

from .core.controllers import make_controller
from .core.law32 import (ARSMC_ROWS, PID_ROWS, arsmc_initial32, arsmc_outputs32, arsmc_step32,
                         pid_initial32, pid_step32)
from .core.spec import Spec
from .tune_eval import (N_RESULT, Prepared, _advance, _buffers, _law_inputs, _record, _sense, _write_result,
                        call_quiet, jit_cached)

LAW_CODES = {"arsmc": 1, "pid": 2}
_ROWS = {"arsmc": ARSMC_ROWS, "pid": PID_ROWS}


def fold_gains(spec: Spec, kind: str, gains, psi_rad: float = 0.0, lever_m: float = 0.0) -> tuple:
    """``(G, flags)`` of ``kind`` with ``gains`` for ``spec.robot`` (the controller's robot): the
    law's constants per axis (3 tuples of float32, ``law32.ARSMC_ROWS`` or ``law32.PID_ROWS``)
    and its bound flags, taken from a float32 :func:`arssmc.core.controllers.make_controller`."""
    if kind not in LAW_CODES:
        raise ValueError(f"kind: expected arsmc or pid, got {kind!r}")
    c = spec.controller
    ctl = make_controller(kind, gains, spec.robot, spec.supply, c.anti_windup, c.period_s, np.float32,
                          psi_rad, lever_m)
    return ctl.folded32()


def _unused(kind: str) -> tuple:
    """``(G, flags)`` of the law a run does not use (zeros; the compiled loop takes both)."""
    zero = np.float32(0.0)
    row = tuple(zero for _ in _ROWS[kind])
    return (row, row, row), ((False, False, False) if kind == "arsmc" else (False, False))


def run(prep: Prepared, kind: str, table: tuple) -> np.ndarray:
    """One closed-loop run of ``kind`` ('arsmc' or 'pid') with the constants ``table``
    (:func:`fold_gains`) on ``prep``; returns the ``tune_eval.RESULT_FIELDS`` vector (cost =
    IAE_x + IAE_y + IAE_phi; no pruning, no sampled-data check)."""
    if kind not in LAW_CODES:
        raise ValueError(f"kind: expected arsmc or pid, got {kind!r}")
    (ga, fa), (gp, fp) = (table, _unused("pid")) if kind == "arsmc" else (_unused("arsmc"), table)
    out = np.empty(N_RESULT)
    call_quiet(closed_loop, LAW_CODES[kind], ga, fa, gp, fp, prep.consts, prep.iflags, prep.scal, prep.quant,
               prep.ref, prep.cref, prep.fex, prep.noise, prep.x0, prep.p, prep.terms, out)
    return out


def _closed_loop(law, GA, flags_a, GP, flags_p, consts, iflags, scal, quant, ref, cref, fexs, noise, x0, p, terms,
                 out):
    """The compiled loop (module docstring); ``law`` 1 = ARSMC (``GA``, ``flags_a``), 2 = PID
    (``GP``, ``flags_p``); writes ``out``."""
    pid = law == 2
    h = 1.0 / scal[0]
    m32 = (consts[0], consts[1], consts[2], consts[3], consts[4], consts[5])
    SA = (arsmc_initial32(GA[0]), arsmc_initial32(GA[1]), arsmc_initial32(GA[2]))  # the laws' states
    SP = (pid_initial32(GP[0]), pid_initial32(GP[1]), pid_initial32(GP[2]))
    x, y, phi, xd, yd, phid = x0[0], x0[1], x0[2], x0[3], x0[4], x0[5]
    first = True
    hist, est, meas, u_hist, acc, u_prev, mu_peak = _buffers(iflags, scal)
    adapt = True
    status = 0
    zero = np.float32(0.0)
    for k in range(iflags[3] + 1):
        status = _sense(k, x, y, phi, xd, yd, phid, noise, quant, iflags, consts, hist, est, meas)
        if status != 0:  # non-finite plant state: not recorded
            break
        pose, vel, fex, pos, rvel, racc = _law_inputs(k, meas, cref, fexs)
        if pid:
            pa, pb, pc, u = pid_step32(GP, SP, pose, vel, fex, pos, rvel, racc, first, flags_p, m32)
            SP = (pa[:2], pb[:2], pc[:2])
            mu3 = (zero, zero, zero)
            sq = np.float64(zero)
        else:
            a, b, c, u = arsmc_step32(GA, SA, pose, vel, fex, pos, rvel, racc, first, adapt, flags_a, m32)
            SA = (a[:5], b[:5], c[:5])
            oa = arsmc_outputs32(GA[0], a)
            ob = arsmc_outputs32(GA[1], b)
            oc = arsmc_outputs32(GA[2], c)
            mu3 = (oa[2], ob[2], oc[2])
            sq = np.float64(oa[0] + ob[0] + oc[0] + oa[1] + ob[1] + oc[1] + oa[2] + ob[2] + oc[2])
        first = False
        ex = ref[k, 0] - x
        ey = ref[k, 1] - y
        ep = ref[k, 2] - phi
        a1_, a2_, a3_, a4_, adapt, recorded, bad = _record(k, h, u, sq, ex, ey, ep, iflags, scal, consts,
                                                           u_hist, acc, u_prev)
        if not recorded:  # non-finite controller output
            status = 1
            break
        for j in range(3):
            m64 = np.float64(mu3[j])
            if m64 > mu_peak[j]:
                mu_peak[j] = m64
        if bad:
            status = 1
            break
        x, y, phi, xd, yd, phid = _advance(k, h, x, y, phi, xd, yd, phid, a1_, a2_, a3_, a4_, iflags,
                                           scal, u_hist, p, terms)
    _write_result(out, status, k, scal, acc, mu_peak, acc[0] + acc[1] + acc[2])


closed_loop = jit_cached(_closed_loop)
