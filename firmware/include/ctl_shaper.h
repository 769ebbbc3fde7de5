/*
 * ctl_shaper.h -- the reference shaper (ctl_shape): the reference of each tick bounded in
 * speed and acceleration, the float32 path of arssmc.core.shaper.
 *
 * Part of the control core's translation unit, after reference.h (whose CTL_REF_ACC_ZERO it
 * overrides: the shaped reference accelerates) and before the law. Empty unless
 * CTL_CORE_SHAPER (control_core.h) is 1; then it needs from the generated code CTL_SHP_LIMITS,
 * the initializer of the per-axis limits (shp_limits, rows x, y, phi; defined by
 * control_core.cpp from config.h's CTL_SHP_*), and from config.h CTL_H, CTL_INV_H and
 * CTL_SHP_H2_HALF.
 */
#ifndef ARSSMC_CTL_SHAPER_H
#define ARSSMC_CTL_SHAPER_H

#include <stdint.h>

#include "ctl_float32.h"
#include "ctl_sincos.h"

#if CTL_CORE_SHAPER
#if !defined(CTL_REF_PHI_ZERO) || !defined(CTL_REF_ACC_ZERO) || !defined(CTL_SHP_LIMITS)
#error "ctl_shaper.h: include it after reference.h, with CTL_SHP_LIMITS defined"
#endif

/* ------------------------------------------------------------------ reference shaper
 * After the reference's evaluation, per axis, the shaper (arssmc.core.shaper, whose docstring
 * derives it; the float32 path operation for operation): the raw (pr, vr, ar) of this tick
 * and the last output (p, v, a) of ctl_axis_shp give
 *   pp = p + h v [+ (h^2/2) a], vp = v [+ h a] ([..]: a not +0); dp = pr - pp, dv = vr - vp;
 *   |vr| <= V, |ar| <= A, |dp| <= A h^2, |dv| <= A h: the raw reference, else
 *   (pp, vp, clip(clip(vr + K dp, V) - vp, A h) / h);
 * at the first sample (pr, clip(vr, V), clip(ar, A)). The shaped reference accelerates, so
 * the raw reference's compile-time zero acceleration no longer holds for the law. */
#if defined(CTL_REF_ACC_ZERO) && CTL_REF_ACC_ZERO
#define CTL_SHP_RAW_ACC_ZERO 1 /* the raw acceleration is identically +0: within any limit */
#else
#define CTL_SHP_RAW_ACC_ZERO 0
#endif
#undef CTL_REF_ACC_ZERO
#define CTL_REF_ACC_ZERO 0

typedef struct {
    float vmax, amax, gain, amax_h, amax_h2;
    uint32_t vmax_bits, amax_bits, amax_h_bits, amax_h2_bits;
} shp_limits; /* one axis (read with a constant index: immediates) */

static const shp_limits kShp[3] = CTL_SHP_LIMITS;

CTL_AXIS_INLINE void ctl_shape_axis(ctl_state *st, uint8_t j)
{
    ctl_axis_in *in = &st->in[j];
    ctl_axis_shp *s = &st->shp[j];
    const shp_limits *k = &kShp[j];
    const float pr = in->ref_pos;
    const float vr = in->ref_vel;
    const float ar = in->ref_acc;
    if (st->first) {
        s->pos = pr;
        s->vel = ctl_clip_mag(vr, k->vmax, k->vmax_bits);
        s->acc = CTL_SHP_RAW_ACC_ZERO ? ar : ctl_clip_mag(ar, k->amax, k->amax_bits);
    } else {
        float pp = ctl_mul_add(CTL_H, s->vel, s->pos);
        float vp = s->vel;
        if (ctl_bits(s->acc) != 0) {
            pp = ctl_mul_add(CTL_SHP_H2_HALF, s->acc, pp);
            vp = ctl_mul_add(CTL_H, s->acc, vp);
        }
        const float dp = j == 2 ? ctl_wrap_pi(pr - pp) : pr - pp; /* headings modulo 2 pi */
        const float dv = vr - vp;
        if (ctl_mag_le(vr, k->vmax_bits) && (CTL_SHP_RAW_ACC_ZERO || ctl_mag_le(ar, k->amax_bits))
            && ctl_mag_le(dp, k->amax_h2_bits) && ctl_mag_le(dv, k->amax_h_bits)) {
            s->pos = pr; /* the raw reference is within the limits: taken as it is */
            s->vel = vr;
            s->acc = ar;
            return; /* in->ref_* hold it already */
        }
        const float vd = ctl_clip_mag(ctl_mul_add(k->gain, dp, vr), k->vmax, k->vmax_bits);
        s->acc = ctl_clip_mag(vd - vp, k->amax_h, k->amax_h_bits) * CTL_INV_H;
        s->pos = pp;
        s->vel = vp;
    }
    in->ref_pos = s->pos;
    in->ref_vel = s->vel;
    in->ref_acc = s->acc;
}

/* The shaper's stage: every axis but one whose reference is identically +0 (it stays +0). */
CTL_NOINLINE void ctl_shape(ctl_state *st)
{
    ctl_shape_axis(st, 0);
    ctl_shape_axis(st, 1);
    if (!CTL_REF_PHI_ZERO) {
        ctl_shape_axis(st, 2);
    }
}
#endif /* CTL_CORE_SHAPER */

#endif /* ARSSMC_CTL_SHAPER_H */
