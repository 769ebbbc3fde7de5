/*
 * ctl_sincos.h -- sin and cos of one reduction (ctl_sincos) and the heading's reduction to
 * about [-pi, pi] (ctl_wrap_pi): the float32 path of controllers.sincos32 and heading.wrap32,
 * no libm sin/cos.
 *
 * Part of the control core's translation unit, after ctl_float32.h. Needs from config.h the
 * polynomial and reduction constants CTL_SC_* (CTL_SC_N_TABLE and its tables
 * CTL_SC_LIMIT_BITS, CTL_SC_NP1, CTL_SC_NP2 as initializers).
 */
#ifndef ARSSMC_CTL_SINCOS_H
#define ARSSMC_CTL_SINCOS_H

#include <math.h>
#include <stdint.h>

#include "ctl_float32.h"

/* ------------------------------------------------------------------ sin and cos */
typedef struct {
    float s, c;
} ctl_sc;

static const uint32_t kScLimit[CTL_SC_N_TABLE] = CTL_SC_LIMIT_BITS;
static const float kScNp1[CTL_SC_N_TABLE] = CTL_SC_NP1;
static const float kScNp2[CTL_SC_N_TABLE] = CTL_SC_NP2;

/* sin x and cos x from one reduction (controllers.sincos32, which derives the accuracy of each
 * path): |x| <= 2^-6 first, by the first Taylor terms (3 multiplies, 2 adds); then |x| <= pi/8
 * by a short minimax pair; else n = nearest multiple of pi/2 by comparison with (n + 1/2) pi/2,
 * y = (|x| - n P1) - n P2 (exact first step), a minimax polynomial pair on [-pi/4, pi/4]
 * (9 multiplies, 7 adds), then quadrant and sign. */
static ctl_sc ctl_sincos(float x)
{
    const uint32_t xb = ctl_bits(x);
    const uint32_t ab = xb & CTL_MAG_MASK;
    const float ax = ctl_float(ab);
    ctl_sc r;
    if (ab <= CTL_SC_TINY_LIMIT_BITS) {
        /* |x| <= 2^-6: sin x = x - x^3/6, cos x = 1 - x^2/2 to within 0.51 / 0.55 ulp */
        const float z = ax * ax;
        const float s = ctl_mul_add(ax * z, CTL_SC_U1, ax);
        r.c = 1.0f - ctl_half(z);
        r.s = (xb & CTL_SIGN_BIT) ? -s : s;
        return r;
    }
    if (ab <= CTL_SC_SHORT_LIMIT_BITS) {
        /* |x| <= pi/8: no reduction, the short minimax pair (6 multiplies, 6 adds) */
        const float z = ax * ax;
        const float s = ctl_mul_add(ax * z, ctl_mul_add(CTL_SC_T2, z, CTL_SC_T1), ax);
        r.c = ctl_mul_add(z, ctl_mul_add(ctl_mul_add(CTL_SC_D2, z, CTL_SC_D1), z, -0.5f), 1.0f);
        r.s = (xb & CTL_SIGN_BIT) ? -s : s;
        return r;
    }
    float y = ax;
    uint8_t q = 0;
    if (ab > kScLimit[0]) {
        uint8_t n = 1;
        while (n < (uint8_t)CTL_SC_N_TABLE && ab > kScLimit[n]) {
            ++n;
        }
        if (n < (uint8_t)CTL_SC_N_TABLE) {
            y = (ax - kScNp1[n]) - kScNp2[n];
            q = (uint8_t)(n & 3u);
        } else {
            const float m = ctl_mul_add(ax, CTL_SC_TWO_OVER_PI, CTL_SC_MAGIC);
            const float fn = m - CTL_SC_MAGIC;
            q = (uint8_t)(ctl_bits(m) & 3u);
            y = ctl_mul_add(-fn, CTL_SC_P2, ctl_mul_add(-fn, CTL_SC_P1, ax));
        }
    }
    const float z = y * y;
    const float s = ctl_mul_add(y * z, ctl_mul_add(ctl_mul_add(CTL_SC_S3, z, CTL_SC_S2), z, CTL_SC_S1), y);
    const float c = ctl_mul_add(z, ctl_mul_add(ctl_mul_add(ctl_mul_add(CTL_SC_C3, z, CTL_SC_C2), z, CTL_SC_C1), z, -0.5f), 1.0f);
    switch (q) {
    case 1:
        r.s = c;
        r.c = -s;
        break;
    case 2:
        r.s = -s;
        r.c = -c;
        break;
    case 3:
        r.s = -c;
        r.c = s;
        break;
    default:
        r.s = s;
        r.c = c;
        break;
    }
    if (xb & CTL_SIGN_BIT) {
        r.s = -r.s;
    }
    return r;
}

/* d reduced to about [-pi, pi] (heading.wrap32): d when |d| <= pi (its magnitude's bits
 * against pi's), else d - 2 pi floor(d / (2 pi) + 1/2), each operation rounded to float32. */
static float ctl_wrap_pi(float d)
{
    if ((ctl_bits(d) & 0x7FFFFFFFul) <= 0x40490FDBul) { /* pi in float32 */
        return d;
    }
    return d - 6.28318548f * floorf(d * 0.159154937f + 0.5f);
}

#endif /* ARSSMC_CTL_SINCOS_H */
