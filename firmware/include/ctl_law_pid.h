/*
 * ctl_law_pid.h -- the PID baseline law:
 * law_reset, law_heun, law_output and law_diag of the control core.
 *
 * PID baseline (our choice, docs/design.md): w = kp e + ki z + kd edot per axis (a world-frame
 * acceleration), u = g+(phi) w in ctl_phases.h (ctl_law) (model-based allocation; no f and no
 * acc_ref feed-forward). z advances by the trapezoid (Heun of zdot = e); no step at sample 0.
 *
 * Arithmetic of the float32 path of controllers.Pid: the g+ scale c (ku for x and y, kr for
 * phi) is folded into the gains, and Z = c ki z advances through E = Z + (c ki h/2) e1:
 *   P = (c kp) e + (c kd) edot, ke = (c ki h/2) e; Z = E + ke; w = P + Z; E = Z + ke.
 * Bounds (controllers module docstring, "Bounded adaptation and anti-windup"): the error z
 * integrates clipped to +-integral_error_max (CTL_LAW_ERROR_CLIPPED), Z projected onto
 * +-c ki integral_max (CTL_LAW_INTEGRAL_BOUNDED); integer compares of the bit patterns.
 * Fields of ctl_axis_law: e (P), dn (Z), b (E).
 *
 * Part of the control core's translation unit, included by the generated control_law.h
 * (after ctl_law_terms.h). Needs from the generated code CTL_LAW_GAINS, the initializer of
 * law_gains kGains[3] (rows x, y, phi), defined by control_law.h from config.h's per-axis
 * constants; from config.h the CTL_LAW_* switches (bounds).
 */
#ifndef ARSSMC_CTL_LAW_PID_H
#define ARSSMC_CTL_LAW_PID_H

#include <stdint.h>

#include "ctl_law_terms.h"

#define CTL_LAW_USES_MODEL 0 /* no drift-model feed-forward */
#define CTL_LAW_ADAPTS 0     /* no adaptive gains: anti-windup does not apply */

typedef struct {
    float kp_scaled, kd_scaled, kih2_scaled, integral_error_max, ki_integral_max_scaled, inv_c_ki;
    uint32_t integral_error_max_bits, ki_integral_max_scaled_bits;
} law_gains; /* one axis; every field within 63 bytes of the row pointer */

static const law_gains kGains[3] = CTL_LAW_GAINS;

static void law_reset(ctl_state *st)
{
    (void)st;
}

CTL_AXIS_INLINE void law_heun_axis(ctl_state *st, uint8_t first, uint8_t j)
{
    const ctl_axis_in *in = &st->in[j];
    ctl_axis_law *a = &st->lx[j];
    const law_gains *g = &kGains[j];
    const float e = ctl_pos_error(in->ref_pos, in->pose, j);
    const float ed = ctl_error(in->ref_vel, in->vel, j);
    /* P first: then only e is live across a call, and after it only ke */
    a->e = ctl_mul_add(g->kp_scaled, e, g->kd_scaled * ed);
#if CTL_LAW_ERROR_CLIPPED
    const float ke = g->kih2_scaled * ctl_clip_mag(e, g->integral_error_max, g->integral_error_max_bits);
#else
    const float ke = g->kih2_scaled * e;
#endif
#if CTL_LAW_INTEGRAL_BOUNDED
    const float z = first ? 0.0f : ctl_clip_mag(a->b + ke, g->ki_integral_max_scaled, g->ki_integral_max_scaled_bits);
#else
    const float z = first ? 0.0f : a->b + ke;
#endif
    a->dn = z;
    a->b = z + ke;
}

CTL_AXIS_INLINE void law_heun(ctl_state *st, uint8_t first, uint8_t adapt)
{
    (void)adapt;
    law_heun_axis(st, first, 0);
    law_heun_axis(st, first, 1);
    law_heun_axis(st, first, 2);
}

static void law_output(ctl_state *st, float w[3])
{
    for (uint8_t j = 0; j < 3; ++j) {
        const ctl_axis_law *a = &st->lx[j];
        w[j] = a->e + a->dn;
    }
}

static void law_diag(const ctl_state *st, ctl_out *out)
{
    for (uint8_t j = 0; j < 3; ++j) {
        out->sigma[j] = 0.0f;
        out->lam[j] = 0.0f;
        out->mu[j] = 0.0f;
        out->sigmadot[j] = 0.0f;
        out->integral[j] = st->lx[j].dn * kGains[j].inv_c_ki; /* z = Z / (c ki) */
    }
}

#endif /* ARSSMC_CTL_LAW_PID_H */
