/*
 * ctl_law_arsmc.h -- the ARSMC baseline law (first-order adaptive sliding mode):
 * law_reset, law_heun, law_output and law_diag of the control core.
 *
 * ARSMC baseline (our choice, docs/design.md): first-order adaptive sliding mode on the
 * PID-type surface, per axis j:
 *   s = kp e + ki z + kd edot,  mudot = gamma |s|,  lam fixed;
 *   w = (kp/kd) edot + (ki/kd) e + acc_ref + lam s + mu sat(s/delta)
 * then u = g+(phi) (w - f) in ctl_phases.h (ctl_law). One Heun step per sample (s1 = previous s);
 * no step at sample 0.
 *
 * Arithmetic of the float32 path of controllers.Arsmc (c = the g+ scale of the axis, the
 * surface kept over kd): Z = ki z / kd through E = Z + (ki h/2 / kd) e1 and
 * Zp = Z + (ki h / kd) e1, mu kept as c kd mu / delta:
 *   P = (kp/kd) e + edot, ke = (ki h/2 / kd) e; Z = E + ke, s2 = P + Zp,
 *   mus += (c h/2 gamma/delta kd^2) (|s1| + |s2|); s = P + Z, E = Z + ke, Zp = E + ke;
 *   w = (((kv edot + (c ki/kd) e) [+ c acc_ref] + (c kd lam) s) + M) [+ kf_j vel_j],
 *   M = mus s if |s| <= delta/kd else +-mus delta/kd;
 *   the drag term kf_j vel_j of w - f that the allocation does not rotate (phi's; x's and y's
 *   too when the drag is isotropic) is added (ctl_add_drag) unless the axis's
 *   reference stands still (acceleration and velocity +0): then it is folded into
 *   kv = c kp/kd - kf_j (ctl_drag_folded); else kv = c kp/kd.
 * Bounds (controllers module docstring, "Bounded adaptation and anti-windup"): e clipped to
 * +-error_max before it enters the surface (CTL_LAW_ERROR_CLIPPED), Z projected onto
 * +-ki integral_max / kd (CTL_LAW_INTEGRAL_BOUNDED), the leakage term -(h l) (mus - mus0)
 * (CTL_LAW_LEAKS); bounds by integer compares of the bit patterns.
 * Fields of ctl_axis_law: e, ed, sd (s / kd), dn (Z), a (Zp), b (E), mu (c kd mu / delta).
 *
 * Part of the control core's translation unit, included by the generated control_law.h
 * (after ctl_law_terms.h). Needs from the generated code CTL_LAW_GAINS, the initializer of
 * law_gains kGains[3] (rows x, y, phi), defined by control_law.h from config.h's per-axis
 * constants; from config.h the CTL_LAW_* switches (bounds, leakage).
 */
#ifndef ARSSMC_CTL_LAW_ARSMC_H
#define ARSSMC_CTL_LAW_ARSMC_H

#include <stdint.h>

#include "ctl_law_terms.h"

#define CTL_LAW_USES_MODEL 1 /* w - f: drift model feed-forward */
#define CTL_LAW_ADAPTS 1     /* mu adapts: anti-windup applies */

typedef struct {
    float kp_over_kd, kih2_over_kd, c_kp_over_kd, c_kp_over_kd_drag, c_ki_over_kd, c_kd_lam, c_h2_gamma_over_delta_kd2,
        delta_over_kd, c_kd_mu_max_over_delta, c_kd_mu0_over_delta, c_scale, lam, kd, delta_over_c_kd, kd_over_ki;
    uint32_t delta_bits;
    float error_max, ki_integral_max_over_kd, h_leakage;
    uint32_t error_max_bits, ki_integral_max_over_kd_bits;
} law_gains; /* one axis (the per-axis bodies read it with a constant index: immediates) */

static const law_gains kGains[3] = CTL_LAW_GAINS;

static void law_reset(ctl_state *st)
{
    for (uint8_t j = 0; j < 3; ++j) {
        st->lx[j].mu = kGains[j].c_kd_mu0_over_delta;
    }
}

CTL_AXIS_INLINE void law_heun_axis(ctl_state *st, uint8_t first, uint8_t adapt, uint8_t j)
{
    const ctl_axis_in *in = &st->in[j];
    ctl_axis_law *a = &st->lx[j];
    const law_gains *g = &kGains[j];
#if CTL_LAW_ERROR_CLIPPED
    const float e = ctl_clip_mag(ctl_pos_error(in->ref_pos, in->pose, j), g->error_max, g->error_max_bits);
#else
    const float e = ctl_pos_error(in->ref_pos, in->pose, j);
#endif
    const float ed = ctl_error(in->ref_vel, in->vel, j);
    /* e and ed stored as they come: not kept across the calls below */
    a->e = e;
    a->ed = ed;
    const float p = ctl_mul_add(g->kp_over_kd, e, ed);
    const float ke = g->kih2_over_kd * e;
    float z = 0.0f;
    if (!first) {
        /* s2 and mu before z: two computed values (p, ke) live across these calls, not three */
        const float s2 = p + a->a;
        if (adapt) {
            float m = ctl_mul_add(g->c_h2_gamma_over_delta_kd2, ctl_abs(a->sd) + ctl_abs(s2), a->mu);
#if CTL_LAW_LEAKS
            m = ctl_mul_add(-g->h_leakage, a->mu - g->c_kd_mu0_over_delta, m);
#endif
#if CTL_LAW_MU_CAPPED
            if (ctl_gt_nonneg(m, g->c_kd_mu_max_over_delta)) {
                m = g->c_kd_mu_max_over_delta;
            }
#endif
            a->mu = m;
        }
        z = a->b + ke;
#if CTL_LAW_INTEGRAL_BOUNDED
        z = ctl_clip_mag(z, g->ki_integral_max_over_kd, g->ki_integral_max_over_kd_bits);
#endif
    }
    const float b = z + ke;
    a->dn = z;
    a->sd = p + z;
    a->b = b;
    a->a = b + ke;
}

CTL_AXIS_INLINE void law_heun(ctl_state *st, uint8_t first, uint8_t adapt)
{
    law_heun_axis(st, first, adapt, 0);
    law_heun_axis(st, first, adapt, 1);
    law_heun_axis(st, first, adapt, 2);
}

CTL_AXIS_INLINE void law_output_axis(ctl_state *st, float w[3], uint8_t j)
{
    const ctl_axis_law *a = &st->lx[j];
    const law_gains *g = &kGains[j];
    const float sv = a->sd;
    /* mu sat(s / delta) = mus s inside the layer, +-mus delta outside */
    const float f = ctl_layer_sat(sv, g->delta_bits, g->delta_over_kd);
    const uint8_t acc_zero = ctl_acc_zero(st->in[j].ref_acc, j);
    const uint8_t folded = ctl_drag_folded(st, j, acc_zero);
    const float kv = folded ? g->c_kp_over_kd_drag : g->c_kp_over_kd;
    /* acc_ref read after this call (not kept across it from the test above: a reload, not a spill) */
    const float v0 = ctl_mul_add(kv, a->ed, g->c_ki_over_kd * a->e);
    const float v = ctl_add_acc(v0, st->in[j].ref_acc, g->c_scale, acc_zero);
    w[j] = ctl_add_drag(ctl_mul_add(a->mu, f, ctl_mul_add(g->c_kd_lam, sv, v)), st, j, folded);
}

static void law_output(ctl_state *st, float w[3])
{
    law_output_axis(st, w, 0);
    law_output_axis(st, w, 1);
    law_output_axis(st, w, 2);
}

static void law_diag(const ctl_state *st, ctl_out *out)
{
    for (uint8_t j = 0; j < 3; ++j) {
        const ctl_axis_law *a = &st->lx[j];
        out->sigma[j] = a->sd * kGains[j].kd;
        out->lam[j] = kGains[j].lam;
        out->mu[j] = a->mu * kGains[j].delta_over_c_kd;
        out->sigmadot[j] = 0.0f;
        out->integral[j] = a->dn * kGains[j].kd_over_ki; /* z = Z kd / ki */
    }
}

#endif /* ARSSMC_CTL_LAW_ARSMC_H */
