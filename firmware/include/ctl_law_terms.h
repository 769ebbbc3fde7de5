/*
 * ctl_law_terms.h -- the per-axis terms the laws share: the errors (the heading's modulo
 * 2 pi), the reference-is-zero tests, the acceleration feed-forward and the drag terms of
 * w - f that the allocation does not rotate.
 *
 * Part of the control core's translation unit, after reference.h (and ctl_shaper.h) and before
 * the law (control_law.h). Needs CTL_REF_PHI_ZERO and CTL_REF_ACC_ZERO (reference.h, the
 * latter 0 with the shaper), and from config.h CTL_KF_ISOTROPIC, CTL_KFX_U, CTL_KFY_U,
 * CTL_KFZ_R.
 */
#ifndef ARSSMC_CTL_LAW_TERMS_H
#define ARSSMC_CTL_LAW_TERMS_H

#include <stdint.h>

#include "ctl_float32.h"
#include "ctl_sincos.h"

#if !defined(CTL_REF_PHI_ZERO) || !defined(CTL_REF_ACC_ZERO)
#error "ctl_law_terms.h: include it after reference.h"
#endif

/* r is +0 (controllers.is_pos_zero), at compile time on the axes whose reference is
 * identically +0 (CTL_REF_PHI_ZERO: phi) */
CTL_AXIS_INLINE uint8_t ctl_ref_zero(float r, uint8_t j)
{
    return (uint8_t)((CTL_REF_PHI_ZERO && j == 2) || ctl_bits(r) == 0);
}

/* e = r - x of axis j, or -x when r is +0 (controllers.sub_ref32): the axes whose reference
 * is identically +0 (CTL_REF_PHI_ZERO: phi) are -x at compile time, the others test r. */
CTL_AXIS_INLINE float ctl_error(float r, float x, uint8_t j)
{
    return ctl_ref_zero(r, j) ? -x : r - x;
}

/* The position error of axis j: ctl_error, the heading's taken modulo 2 pi. */
CTL_AXIS_INLINE float ctl_pos_error(float r, float x, uint8_t j)
{
    const float e = ctl_error(r, x, j);
    return j == 2 ? ctl_wrap_pi(e) : e;
}

/* s inside the boundary layer (|s| <= delta / kd, the magnitude's bits against delta_bits),
 * else +-delta / kd with the sign of s: mu sat(s / delta) in the laws' scaled states */
CTL_AXIS_INLINE float ctl_layer_sat(float s, uint32_t delta_bits, float delta_over_kd)
{
    float f = s;
    if (!ctl_mag_le(s, delta_bits)) {
        f = (ctl_bits(s) & CTL_SIGN_BIT) ? -delta_over_kd : delta_over_kd;
    }
    return f;
}

/* acc of axis j is +0 (the float32 path's rule: then no acc_ref term): at compile time on the
 * axes whose acceleration is identically +0 (CTL_REF_ACC_ZERO, CTL_REF_PHI_ZERO: phi) */
CTL_AXIS_INLINE uint8_t ctl_acc_zero(float acc, uint8_t j)
{
    return (uint8_t)(CTL_REF_ACC_ZERO || (CTL_REF_PHI_ZERO && j == 2) || ctl_bits(acc) == 0);
}

/* v + c acc, or v when acc is +0 (acc_zero = ctl_acc_zero(acc, j)) */
CTL_AXIS_INLINE float ctl_add_acc(float v, float acc, float c, uint8_t acc_zero)
{
    if (acc_zero) {
        return v;
    }
    return ctl_mul_add(c, acc, v);
}

/* The drag terms of w - f that the allocation does not rotate (controllers._Controller.
 * _drag_term; the laws with the drift model): the heading's always, those of x and y when the
 * drag is isotropic (CTL_KF_ISOTROPIC: added in the world frame). The law adds kf_j vel_j to its
 * output w[j] (ctl_add_drag), or, where the axis's reference stands still (acceleration and
 * velocity +0, so edot = -vel exactly), takes it into its edot gain instead (c kp/kd - kf_j,
 * ctl_drag_folded): decided at compile time where the reference is identically +0
 * (CTL_REF_PHI_ZERO, CTL_REF_ACC_ZERO), else the acceleration (acc_zero = ctl_acc_zero, which
 * the acc_ref term needs anyway) is tested before the velocity. */
#define CTL_DRAG_IN_LAW(j) ((j) == 2 || CTL_KF_ISOTROPIC)

CTL_AXIS_INLINE uint8_t ctl_drag_folded(const ctl_state *st, uint8_t j, uint8_t acc_zero)
{
    return (uint8_t)(CTL_DRAG_IN_LAW(j) && acc_zero && ctl_ref_zero(st->in[j].ref_vel, j));
}

CTL_AXIS_INLINE float ctl_add_drag(float w, const ctl_state *st, uint8_t j, uint8_t folded)
{
    if (!CTL_DRAG_IN_LAW(j) || folded) {
        return w;
    }
    const float kf = j == 0 ? CTL_KFX_U : (j == 1 ? CTL_KFY_U : CTL_KFZ_R);
    return ctl_mul_add(kf, st->in[j].vel, w);
}

#endif /* ARSSMC_CTL_LAW_TERMS_H */
