/*
 * ctl_phases.h -- the control core's phases up to the wheel voltages: ctl_reset, ctl_restart,
 * ctl_seek, ctl_hold; ctl_input (the pose gate and the velocity estimator), ctl_reference (and
 * the shaper), ctl_heun, and ctl_law with the allocation u = g+(phi) (w - f) (contract in
 * ctl_core.h).
 *
 * Part of the control core's translation unit, after the law (control_law.h). Needs from the
 * generated code: the reference's reference_reset, reference_seek, reference_eval and
 * reference_advance (reference.h); the law's law_reset, law_heun, law_output,
 * CTL_LAW_USES_MODEL and CTL_LAW_ADAPTS (control_law.h); ctl_shape with CTL_CORE_SHAPER
 * (ctl_shaper.h); from config.h CTL_H, CTL_FREEZE, CTL_FEEDBACK_POSE, CTL_EST_A, CTL_EST_B,
 * CTL_GATE_XY_HI, CTL_GATE_PHI_HI and the drift model's CTL_KF*, CTL_KC*, CTL_KS*, CTL_KPSI*.
 */
#ifndef ARSSMC_CTL_PHASES_H
#define ARSSMC_CTL_PHASES_H

#include <stdint.h>
#include <string.h>

#include "ctl_float32.h"
#include "ctl_sincos.h"
#include "ctl_law_terms.h"

#if !defined(CTL_LAW_USES_MODEL) || !defined(CTL_LAW_ADAPTS)
#error "ctl_phases.h: include it after the law (control_law.h)"
#endif

CTL_NOINLINE void ctl_reset(ctl_state *st)
{
    memset(st, 0, sizeof *st);
    st->first = 1;
    st->gate_xy = CTL_GATE_OPEN;
    st->gate_phi = CTL_GATE_OPEN;
    law_reset(st);
    reference_reset(st);
}

void ctl_restart(ctl_state *st, uint32_t tick)
{
    ctl_reset(st);
    st->tick = tick;
    reference_seek(st);
}

void ctl_seek(ctl_state *st, uint32_t tick)
{
    st->tick = tick;
    reference_seek(st);
}

void ctl_hold(ctl_state *st, ctl_out *out)
{
#if CTL_CORE_SHAPER
    reference_eval(st); /* the shaper steps every period */
    ctl_shape(st);
#endif
    for (uint8_t j = 0; j < 3; ++j) {
        ctl_axis_in *a = &st->in[j];
        a->pose = ctl_mul_add(CTL_H, a->vel, a->pose);
    }
    out->tick = st->tick;
    ++st->tick;
    reference_advance(st);
}

/* 1 when |d| is beyond the gate's limit: its top 16 bits without the sign above lim. The
 * constant one-period limit (CTL_GATE_*_HI, never above lim while the gate is on) is tested
 * first: lim is read only for a jump beyond it. */
CTL_AXIS_INLINE uint8_t ctl_gate_refuses(float d, uint16_t nominal, const uint16_t *lim)
{
    const uint16_t top = (uint16_t)(ctl_bits(d) >> 16 & 0x7FFFu);
    return (uint8_t)(top > nominal && top > *lim);
}

/* The gate's first pass over axis j: d = p - (last pose used) into est_p (scratch; the
 * heading's modulo 2 pi), and 1 if the gate refuses it. */
CTL_AXIS_INLINE uint8_t ctl_gate_axis(ctl_state *st, const ctl_meas *meas, uint8_t j, uint16_t nominal,
                                      const uint16_t *lim)
{
    ctl_axis_in *a = &st->in[j];
    const float d = j == 2 ? ctl_wrap_pi(meas->pose[j] - a->pose) : meas->pose[j] - a->pose;
    a->est_p = d;
    return ctl_gate_refuses(d, nominal, lim);
}

/* The commit of axis j, d = p - (last pose used) in est_p. */
CTL_AXIS_INLINE void ctl_input_axis(ctl_state *st, const ctl_meas *meas, uint8_t j)
{
    ctl_axis_in *a = &st->in[j];
#if CTL_FEEDBACK_POSE
    /* v_k = a v_{k-1} + b (p_k - p_{k-1}) (estimator.py) */
    a->vel = ctl_mul_add(CTL_EST_A, a->vel, CTL_EST_B * a->est_p);
#else
    a->vel = meas->vel[j];
#endif
    a->pose = meas->pose[j];
}

CTL_NOINLINE uint8_t ctl_input(ctl_state *st, const ctl_meas *meas)
{
    if (st->first) {
        /* sample 0: no estimator step (v_0 = 0), no previous pose to gate against */
        for (uint8_t j = 0; j < 3; ++j) {
            ctl_axis_in *a = &st->in[j];
            a->pose = meas->pose[j];
#if !CTL_FEEDBACK_POSE
            a->vel = meas->vel[j];
#endif
        }
        st->f_ex_n = meas->f_ex_n;
        return 0;
    }
    if (ctl_gate_axis(st, meas, 0, CTL_GATE_XY_HI, &st->gate_xy)
        || ctl_gate_axis(st, meas, 1, CTL_GATE_XY_HI, &st->gate_xy)
        || ctl_gate_axis(st, meas, 2, CTL_GATE_PHI_HI, &st->gate_phi)) {
        return 1; /* nothing taken (est_p is scratch) */
    }
    st->f_ex_n = meas->f_ex_n;
    ctl_input_axis(st, meas, 0);
    ctl_input_axis(st, meas, 1);
    ctl_input_axis(st, meas, 2);
    return 0;
}

CTL_NOINLINE void ctl_reference(ctl_state *st)
{
    reference_eval(st);
#if CTL_CORE_SHAPER
    ctl_shape(st);
#endif
}

/* The law's Heun step expanded twice, for sample 0 (no step) and for the others: `first` is
 * a constant in each, not a flag tested (and kept across the calls) per axis. */
CTL_NOINLINE void ctl_heun(ctl_state *st)
{
    if (st->first) {
        st->frozen = 0;
        law_heun(st, 1, 1);
    } else {
        st->frozen = (uint8_t)(CTL_FREEZE && CTL_LAW_ADAPTS && st->sat_prev);
        law_heun(st, 0, (uint8_t)!st->frozen);
    }
}

CTL_NOINLINE void ctl_law(ctl_state *st, ctl_out *out)
{
    float w[3];
    law_output(st, w);
    /* u = g+(phi) (w - f): one sin/cos of phi (controllers._allocate32) */
    const ctl_axis_in *ax = &st->in[0];
    const ctl_axis_in *ay = &st->in[1];
    const ctl_axis_in *ap = &st->in[2];
    const ctl_sc t = ctl_sincos(ap->pose);
    const float c = t.c;
    const float s = t.s;
    /* w and the drift constants carry the g+ scales (ku, ku, kr): no multiply below */
#if CTL_LAW_USES_MODEL && CTL_KF_ISOTROPIC
    /* kfx == kfy: the drag is in the world frame, and the law has added it to w (ctl_add_drag) */
    (void)ax;
    (void)ay;
    float arx = ctl_mul_add(c, w[0], s * w[1]);
    float ary = ctl_mul_add(c, w[1], (-s) * w[0]);
#if CTL_KCX_NONZERO
    arx = ctl_mul_add(st->f_ex_n, CTL_KCX_U, arx);
#endif
#if CTL_KSY_NONZERO
    ary = ctl_mul_add(-st->f_ex_n, CTL_KSY_U, ary);
#endif
#else
    float arx = ctl_mul_add(c, w[0], s * w[1]);
    float ary = ctl_mul_add(c, w[1], (-s) * w[0]);
#if CTL_LAW_USES_MODEL
    const float vxr = ctl_mul_add(c, ax->vel, s * ay->vel);
    const float vyr = ctl_mul_add(c, ay->vel, (-s) * ax->vel);
    arx = arx + ctl_mul_add(CTL_KFX_U, vxr, st->f_ex_n * CTL_KCX_U);
    ary = ary + ctl_mul_add(CTL_KFY_U, vyr, (-st->f_ex_n) * CTL_KSY_U);
#else
    (void)ax;
    (void)ay;
#endif
#endif
    float aph = w[2]; /* the law has added the heading's drag (ctl_add_drag) or folded it */
#if CTL_LAW_USES_MODEL && CTL_KPSI_NONZERO
    aph = ctl_mul_add(-st->f_ex_n, CTL_KPSI_R, aph);
#endif
    /* p = arx + ary (= ary + arx: the add commutes), m = ary - arx; u0, u2 = m +- r and
     * u3, u1 = p +- r; each wheel's voltage stored to both as it comes out (no copy loop after) */
    const ctl_pm pm = ctl_add_sub(ary, arx);
    const ctl_pm u02 = ctl_add_sub(pm.diff, aph);
    out->u_v[0] = st->u[0] = u02.sum;
    out->u_v[2] = st->u[2] = u02.diff;
    const ctl_pm u31 = ctl_add_sub(pm.sum, aph);
    out->u_v[1] = st->u[1] = u31.diff;
    out->u_v[3] = st->u[3] = u31.sum;
}

#endif /* ARSSMC_CTL_PHASES_H */
