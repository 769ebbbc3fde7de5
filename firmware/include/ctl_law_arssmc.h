/*
 * ctl_law_arssmc.h -- the ARSSMC law (paper eq. 33, corrected per docs/paper.md):
 * law_reset, law_heun, law_output and law_diag of the control core.
 *
 * ARSSMC (paper eq. 33 with sat(sigmadot/delta), corrected per docs/paper.md), per axis j:
 *   sigmadot = kp e + ki z + kd edot - kappa sigma,  lamdot = rho sigma sigmadot,
 *   mudot = gamma |sigmadot|,  z = int e;
 *   w = (kp/kd) edot + (ki/kd) e + acc_ref - (kappa/kd) sigmadot + lam sigma + mu sat(sigmadot/delta)
 * then u = g+(phi) (w - f) in ctl_phases.h (ctl_law). One Heun step per sample from the previous
 * sample (sd = F(s_prev, m_prev), stored) and the current one; no step at sample 0.
 *
 * Arithmetic of the float32 path of controllers.Arssmc (its docstring derives it). c is the
 * g+ scale of the axis (ku, ku, kr): w comes out as c w, so the allocation multiplies by no
 * scale. The sliding quantities are kept over kd; no explicit integral: with
 * Y = (ki z - kappa sigma) / kd the state keeps A = Y + (ki h e1 - kappa h sd1) / kd and
 * B = Y + (ki h/2 e1 - kappa h/2 sd1) / kd; sigma as sigma / (h kd), lambda as c kd lambda h
 * (their product is c lambda sigma) and mu as c kd mu / delta:
 *   P = (kp/kd) e + edot, ke = (ki h/2 / kd) e; sd2 = P + A, T = sd1 + sd2,
 *   Y = (B + ke) - (kappa h/2) sd2,
 *   lams += (c h/2 rho h^2 kd^3) (sigs T + sd1 sd2), mus += (c h/2 gamma/delta kd^2) (|sd1| + |sd2|),
 *   sigs += T/2; sd = P + Y, Dn = ke - (kappa h/2) sd, B = Y + Dn, A = B + Dn;
 *   w = ((kv edot + (c / (h/2)) Dn [+ c acc_ref] + lams sigs) + M) [+ kf_j vel_j],
 *   M = mus sd if |sd| <= delta/kd else +-mus delta/kd   (ctl_add_acc: no term when acc_ref is +0);
 *   the drag term kf_j vel_j of w - f that the allocation does not rotate (phi's; x's and y's
 *   too when the drag is isotropic) is added (ctl_add_drag) unless the axis's
 *   reference stands still (acceleration and velocity +0): then it is folded into
 *   kv = c kp/kd - kf_j (ctl_drag_folded); else kv = c kp/kd.
 * Bounds (controllers module docstring, "Bounded adaptation and anti-windup"): e clipped to
 * +-error_max before it enters the surface (CTL_LAW_ERROR_CLIPPED); the leakage terms
 * -(h l) (lams - lams0), -(h l) (mus - mus0) (CTL_LAW_LEAKS); lams projected onto
 * [lams_min, lams_max], mus capped, sigs projected onto +-sigma_max / (h kd)
 * (CTL_LAW_SIGMA_BOUNDED), all by integer compares of the bit patterns.
 * Fields of ctl_axis_law: ed, sd (sigmadot / kd), dn, a (A), b (B), sig, lam, mu (as above).
 *
 * Part of the control core's translation unit, included by the generated control_law.h
 * (after ctl_law_terms.h). Needs from the generated code CTL_LAW_GAINS, the initializer of
 * law_gains kGains[3] (rows x, y, phi), and CTL_LAW_DIAG, that of kDiag[3][4],
 * defined by control_law.h from config.h's per-axis constants; from config.h the CTL_LAW_*
 * switches (bounds, leakage).
 */
#ifndef ARSSMC_CTL_LAW_ARSSMC_H
#define ARSSMC_CTL_LAW_ARSSMC_H

#include <stdint.h>

#include "ctl_law_terms.h"

#define CTL_LAW_USES_MODEL 1 /* w - f: drift model feed-forward */
#define CTL_LAW_ADAPTS 1     /* lambda, mu adapt: anti-windup applies */

typedef struct {
    float kp_over_kd, kih2_over_kd, kaph2, c_kp_over_kd, c_kp_over_kd_drag, c_over_h2, c_h2_rho_h2_kd3,
        c_h2_gamma_over_delta_kd2, delta_over_kd, c_kd_lambda_max_h, c_kd_mu_max_over_delta,
        c_kd_lambda0_h, c_kd_mu0_over_delta, c_scale;
    uint32_t delta_bits;
    float c_kd_lambda_min_h, sigma_max_over_h_kd, error_max, h_leakage;
    uint32_t sigma_max_bits, error_max_bits;
} law_gains; /* one axis (the per-axis bodies read it with a constant index: immediates) */

static const law_gains kGains[3] = CTL_LAW_GAINS;
static const float kDiag[3][4] = CTL_LAW_DIAG; /* kd h, kd, 1 / (c kd h), delta / (c kd) */

static void law_reset(ctl_state *st)
{
    for (uint8_t j = 0; j < 3; ++j) {
        st->lx[j].lam = kGains[j].c_kd_lambda0_h;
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
    a->ed = ed;
    const float p = ctl_mul_add(g->kp_over_kd, e, ed);
    const float ke = g->kih2_over_kd * e;
    /* The linear part first, then the adaptive states, and the new sd stored last: until then
     * the previous one (s1) is read from a->sd where it is needed instead of being kept (or
     * spilled) across the calls; at most three computed values are live across any call. */
    float y = 0.0f;
    float sd2 = 0.0f;
    if (!first) {
        sd2 = p + a->a;
        y = ctl_mul_add(-g->kaph2, sd2, a->b + ke);
    }
    const float sd = p + y;
    const float dn = ctl_mul_add(-g->kaph2, sd, ke);
    a->dn = dn;
    const float b = y + dn;
    a->b = b;
    a->a = b + dn;
    if (!first) {
        const float tt = a->sd + sd2;
        if (adapt) {
            /* lam read after q's call (a reload), not before it and kept across it */
            const float q = ctl_mul_add(a->sig, tt, a->sd * sd2);
            float l = ctl_mul_add(g->c_h2_rho_h2_kd3, q, a->lam);
#if CTL_LAW_LEAKS
            l = ctl_mul_add(-g->h_leakage, a->lam - g->c_kd_lambda0_h, l);
#endif
#if CTL_LAW_LAMBDA_CAPPED
            if (ctl_gt_nonneg(l, g->c_kd_lambda_max_h)) {
                l = g->c_kd_lambda_max_h;
            }
#endif
            /* projection onto lambda >= lambda_min >= +0: -0 and every negative value are
             * below it as int32 bit patterns */
            if ((int32_t)ctl_bits(l) < (int32_t)ctl_bits(g->c_kd_lambda_min_h)) {
                l = g->c_kd_lambda_min_h;
            }
            a->lam = l;
            /* |s1| + |sd2| is |tt| when s1 and sd2 have the same sign (round to nearest is
             * symmetric): the add is made only when the signs differ; the same bits either way */
            const float s1 = a->sd;
            const float sum_abs = ((ctl_bits(s1) ^ ctl_bits(sd2)) & CTL_SIGN_BIT) ? ctl_abs(s1) + ctl_abs(sd2)
                                                                                 : ctl_abs(tt);
            float m = ctl_mul_add(g->c_h2_gamma_over_delta_kd2, sum_abs, a->mu);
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
#if CTL_LAW_SIGMA_BOUNDED
        a->sig = ctl_clip_mag(a->sig + ctl_half(tt), g->sigma_max_over_h_kd, g->sigma_max_bits);
#else
        a->sig = a->sig + ctl_half(tt);
#endif
    }
    a->sd = sd;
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
    const float sd = a->sd;
    /* mu sat(sd / delta) = mus sd inside the layer, +-mus delta outside */
    const float f = ctl_layer_sat(sd, g->delta_bits, g->delta_over_kd);
    const uint8_t acc_zero = ctl_acc_zero(st->in[j].ref_acc, j);
    const uint8_t folded = ctl_drag_folded(st, j, acc_zero);
    const float kv = folded ? g->c_kp_over_kd_drag : g->c_kp_over_kd;
    /* acc_ref read after this call (not kept across it from the test above: a reload, not a spill) */
    const float v0 = ctl_mul_add(kv, a->ed, g->c_over_h2 * a->dn);
    const float v = ctl_add_acc(v0, st->in[j].ref_acc, g->c_scale, acc_zero);
    w[j] = ctl_add_drag(ctl_mul_add(a->mu, f, ctl_mul_add(a->lam, a->sig, v)), st, j, folded);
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
        out->sigma[j] = a->sig * kDiag[j][0];
        out->integral[j] = out->sigma[j]; /* sigma: the integral of the surface */
        out->lam[j] = a->lam * kDiag[j][2];
        out->mu[j] = a->mu * kDiag[j][3];
        out->sigmadot[j] = a->sd * kDiag[j][1];
    }
}

#endif /* ARSSMC_CTL_LAW_ARSSMC_H */
