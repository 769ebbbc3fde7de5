/*
 * ctl_output.h -- the output phase (ctl_output): each wheel's voltage clipped to the supply,
 * its direction bit and its PWM duty, |u| 255 / V_supply rounded to the nearest integer (ties
 * to even) in integers; the flags; the tick advanced.
 *
 * Part of the control core's translation unit, after ctl_phases.h. Needs from the generated
 * code reference_advance (reference.h), and from config.h CTL_VMAX, CTL_VMAX_BITS and the duty's
 * CTL_PWM_INT with CTL_PWM_SIG and CTL_PWM_EU_MIN (the integer path) or CTL_PWM_SCALE.
 */
#ifndef ARSSMC_CTL_OUTPUT_H
#define ARSSMC_CTL_OUTPUT_H

#include <stdint.h>
#include <string.h>

#include "ctl_float32.h"

static const uint8_t kPow2[8] = { 1u, 2u, 4u, 8u, 16u, 32u, 64u, 128u };

/* The low byte of d = s 2^(eb - 150) rounded to the nearest integer (ties to even), for a
 * biased exponent eb <= 134 and a 24-bit significand s = s2:s1:s0 with s2 >= 0x80 (the
 * binary32 d in [2^-126, 256) with those fields; eb < 126, any s, gives 0), computed in
 * integers (bytes, not shifts of a uint32_t: avr-gcc widens those into 32-bit registers). For
 * eb = 127 + k, k = 0..7 (d >= 1) and 2^k = p, the bytes of s shifted left by k (two 8x8
 * multiplies by p) hold the integer part q in bits 30..23, the rounding bit in bit 22 and the
 * rest below (s0 always); d < 1 is decided by eb alone. */
CTL_AXIS_INLINE uint8_t ctl_round_sig(uint8_t eb, uint8_t s2, uint8_t s1, uint8_t s0)
{
    if (eb < 126u) {
        return 0; /* d < 1/2 */
    }
    if (eb == 126u) {
        return (uint8_t)(((s2 & 0x7fu) | s1 | s0) != 0); /* d in [1/2, 1): 1/2 ties to 0 */
    }
    const uint8_t p = kPow2[(uint8_t)(eb - 127u) & 7u]; /* 2^k (d < 256: k <= 7) */
    const uint16_t hi = (uint16_t)((uint16_t)s2 * p); /* s bits 23..16, << k */
    const uint16_t lo = (uint16_t)((uint16_t)s1 * p); /* s bits 15..8, << k */
    /* bits 23..16 of s << k (disjoint parts of hi and lo): q = bits 30..23, rounding bit = 22 */
    const uint8_t x2 = (uint8_t)((uint8_t)hi | (uint8_t)(lo >> 8));
    uint8_t q = (uint8_t)((uint8_t)((uint8_t)(hi >> 8) << 1) | (uint8_t)(x2 >> 7));
    if (x2 & 0x40u) {
        /* uint8_t temporaries: an int-promoted OR of these costs a register pair */
        const uint8_t rest = (uint8_t)((uint8_t)((uint8_t)(x2 & 0x3fu) | (uint8_t)lo) | s0);
        if (rest != 0u || (q & 1u)) { /* above 1/2, or a tie to an odd q */
            ++q;
        }
    }
    return q;
}

#if CTL_PWM_INT
/* The duty of a wheel: for the bit pattern mag of |u| in [+0, CTL_VMAX], the low byte of
 * fl(|u| CTL_PWM_SCALE) rounded to the nearest integer (ties to even), in integers. With
 * |u| = M 2^(eu - 150) (M its 24-bit significand, eu its biased exponent) and CTL_PWM_SCALE =
 * CTL_PWM_SIG 2^(118 - CTL_PWM_EU_MIN) (an 8-bit significand, CTL_PWM_SIG in 128..255: the
 * generator's condition), the product P = M CTL_PWM_SIG is exact, in [2^30, 2^32); normalized
 * to [2^31, 2^32) (one left shift when below) and rounded to nearest even to 24 bits as fl()
 * rounds it (no carry out of 24 bits for this significand: the generator's other condition),
 * it is the significand of fl(|u| CTL_PWM_SCALE), whose biased exponent is
 * eu - CTL_PWM_EU_MIN + 126 (1 less when shifted); then ctl_round_sig. eu < CTL_PWM_EU_MIN
 * (zeros and subnormals too) means fl(|u| CTL_PWM_SCALE) < 1/2: 0. */
#if defined(__AVR__)
/* On the AVR the C below in one asm statement, step for step (avr-gcc's build of the C moves
 * the product's bytes around: 104 cycles worst case a call on simavr, this 79). m: |u|'s
 * bytes, then P's (p0 in m.A), then the 24 bits (m.D:m.C:m.B); q: 0 until the end (the zero
 * of the adds); e: eu, then eb, then k; s: CTL_PWM_SIG, then 2^k (from k's bits, no table);
 * r1 (the zero register) is cleared after each product. The host build runs the C (checked
 * for every |u|), this is checked against numpy on simavr (tests/test_sil.py). */
CTL_AXIS_INLINE uint8_t ctl_duty(uint32_t mag)
{
    uint8_t q, e, s, c;
    __asm__(R"ASM(
    mov  %[e], %C[m]
    lsl  %[e]
    mov  %[e], %D[m]
    rol  %[e]                       ; eu
    clr  %[q]
    cpi  %[e], %[eu_min]
    brsh 8f
    rjmp 9f                         ; |u| < 2^(eu_min - 127): 0
8:  set
    bld  %C[m], 7                   ; M's leading bit
    ldi  %[s], %[sig]
    mul  %A[m], %[s]
    mov  %A[m], r0                  ; p0
    mov  %[c], r1
    mul  %B[m], %[s]
    add  r0, %[c]
    mov  %B[m], r0                  ; p1
    mov  %[c], r1
    adc  %[c], %[q]
    mul  %C[m], %[s]
    add  r0, %[c]
    mov  %C[m], r0                  ; p2
    mov  %D[m], r1
    adc  %D[m], %[q]                ; p3
    clr  r1
    subi %[e], %[eb_sub]            ; eb = eu - eu_min + 126 (modulo 256)
    sbrc %D[m], 7
    rjmp 1f
    lsl  %A[m]                      ; P < 2^31: P + P, eb - 1
    rol  %B[m]
    rol  %C[m]
    rol  %D[m]
    dec  %[e]
1:  sbrs %A[m], 7
    rjmp 2f                         ; below half an ulp
    lsl  %A[m]
    brne 3f                         ; above half
    sbrs %B[m], 0
    rjmp 2f                         ; a tie to even
3:  sec
    adc  %B[m], %[q]
    adc  %C[m], %[q]
    adc  %D[m], %[q]
2:  cpi  %[e], 126
    brlo 9f                         ; d < 1/2: 0
    brne 4f
    lsl  %D[m]                      ; d in [1/2, 1): 1 unless d = 1/2
    or   %D[m], %C[m]
    or   %D[m], %B[m]
    breq 9f
    inc  %[q]
    rjmp 9f
4:  subi %[e], 127                  ; k = eb - 127, 0..7
    ldi  %[s], 1
    sbrc %[e], 1
    ldi  %[s], 4
    sbrc %[e], 0
    lsl  %[s]
    sbrc %[e], 2
    swap %[s]                       ; 2^k
    mul  %C[m], %[s]                ; lo = s1 2^k
    mov  %[c], r1
    mov  %C[m], r0
    mul  %D[m], %[s]                ; hi = s2 2^k
    or   %[c], r0                   ; x2
    mov  %[q], r1
    clr  r1
    mov  %[e], %[c]
    lsl  %[e]
    rol  %[q]                       ; q = (hi >> 8) << 1 | x2 >> 7
    sbrs %[e], 7
    rjmp 9f                         ; rounding bit (x2 bit 6) clear
    lsl  %[e]                       ; x2 bits 5..0
    or   %[e], %C[m]
    or   %[e], %B[m]
    brne 5f                         ; above half
    sbrs %[q], 0
    rjmp 9f                         ; a tie to even
5:  inc  %[q]
9:
)ASM"
            : [m] "+r"(mag), [q] "=&r"(q), [e] "=&d"(e), [s] "=&d"(s), [c] "=&r"(c)
            : [eu_min] "M"(CTL_PWM_EU_MIN), [sig] "M"(CTL_PWM_SIG),
              [eb_sub] "M"((CTL_PWM_EU_MIN + 130u) & 0xffu)); /* eu_min - 126 modulo 256 */
    return q;
}
#else
CTL_AXIS_INLINE uint8_t ctl_duty(uint32_t mag)
{
    uint8_t b[4];
    memcpy(b, &mag, sizeof b);
    const uint8_t eu = (uint8_t)((uint8_t)(b[3] << 1) | (uint8_t)(b[2] >> 7));
    if (eu < CTL_PWM_EU_MIN) {
        return 0;
    }
    /* P, one 8x8 product per byte of M with the carries in 16 bits (no overflow:
     * 255 + 255 * 255 < 2^16) */
    uint16_t t = (uint16_t)((uint16_t)b[0] * CTL_PWM_SIG);
    uint8_t p0 = (uint8_t)t;
    t = (uint16_t)((t >> 8) + (uint16_t)b[1] * CTL_PWM_SIG);
    uint8_t p1 = (uint8_t)t;
    t = (uint16_t)((t >> 8) + (uint16_t)(uint8_t)(b[2] | 0x80u) * CTL_PWM_SIG);
    uint8_t eb = (uint8_t)(eu - (uint8_t)(CTL_PWM_EU_MIN - 126u)); /* modulo 256: 125..134 */
    if (!(t & 0x8000u)) { /* P < 2^31: P + P */
        uint16_t l = (uint16_t)((uint16_t)((uint16_t)p1 << 8) | p0);
        const uint8_t c = (uint8_t)(l >> 15);
        l = (uint16_t)(l << 1);
        t = (uint16_t)((uint16_t)(t << 1) | c);
        p0 = (uint8_t)l;
        p1 = (uint8_t)(l >> 8);
        --eb;
    }
    uint8_t p2 = (uint8_t)t;
    uint8_t p3 = (uint8_t)(t >> 8);
    if ((p0 & 0x80u) && ((p0 & 0x7fu) || (p1 & 1u))) { /* above half an ulp, or a tie to odd */
        if (++p1 == 0u && ++p2 == 0u) {
            ++p3;
        }
    }
    return ctl_round_sig(eb, p3, p2, p1);
}
#endif
#else
/* The low byte of fl(d + 2^23), i.e. d rounded to the nearest integer (ties to even) modulo
 * 256, for a float d in [+0, 256), in integers (no float add; the SIL tier checks it against
 * the float add for every such d): ctl_round_sig of d's fields (+0 and subnormals: eb = 0). */
CTL_AXIS_INLINE uint8_t ctl_round_byte(float d)
{
    uint8_t b[4];
    memcpy(b, &d, sizeof b);
    const uint8_t eb = (uint8_t)((uint8_t)(b[3] << 1) | (uint8_t)(b[2] >> 7));
    return ctl_round_sig(eb, (uint8_t)(b[2] | 0x80u), b[1], b[0]);
}

/* The duty of a wheel: for the bit pattern mag of |u| in [+0, CTL_VMAX], the low byte of
 * fl(|u| CTL_PWM_SCALE) rounded to the nearest integer (ties to even); 0 <= fl(|u|
 * CTL_PWM_SCALE) < 256: CTL_VMAX CTL_PWM_SCALE <= 255 (1 + 2^-24)^2. */
CTL_AXIS_INLINE uint8_t ctl_duty(uint32_t mag)
{
    return ctl_round_byte(ctl_float(mag) * CTL_PWM_SCALE);
}
#endif

/* clip, u_applied, direction and duty of wheel i: ORs wheel i's direction bit into *dirs and
 * returns bit 0 saturated, bit 1 NaN. The direction (sign byte, magnitude test) is decided
 * before the duty, so no float of the wheel is live across the float path's multiply. */
CTL_AXIS_INLINE uint8_t ctl_output_wheel(const ctl_state *st, ctl_out *out, uint8_t i, uint8_t *dirs)
{
    const float u = st->u[i];
    const uint32_t ub = ctl_bits(u);
    uint32_t mag = ub & CTL_MAG_MASK;
    uint8_t neg = (uint8_t)((uint8_t)(ub >> 24) & 0x80u);
    float ua = u;
    uint8_t r = 0;
    if (mag > CTL_VMAX_BITS) {
        if (mag > 0x7f800000ul) { /* NaN: no drive */
            ua = 0.0f;
            mag = 0;
            neg = 0;
            r = 2;
        } else {
            ua = neg ? -CTL_VMAX : CTL_VMAX;
            mag = CTL_VMAX_BITS;
            r = 1;
        }
    }
    out->u_applied_v[i] = ua;
    if (neg && mag != 0) { /* ua < 0 (not -0) */
        *dirs = (uint8_t)(*dirs | (1u << i));
    }
    out->duty[i] = ctl_duty(mag); /* |ua| 255 / V_supply rounded to nearest even */
    return r;
}

CTL_NOINLINE void ctl_output(ctl_state *st, ctl_out *out)
{
    uint8_t dirs = 0;
    const uint8_t r = (uint8_t)(ctl_output_wheel(st, out, 0, &dirs) | ctl_output_wheel(st, out, 1, &dirs)
                                | ctl_output_wheel(st, out, 2, &dirs) | ctl_output_wheel(st, out, 3, &dirs));
    const uint8_t sat = (uint8_t)(r & 1u);
    const uint8_t bad = (uint8_t)((r >> 1) & 1u);
    st->sat_prev = (uint8_t)(sat | bad);
    out->dir_bits = dirs;
    out->flags = (uint8_t)((sat ? CTL_FLAG_SATURATED : 0u) | (st->frozen ? CTL_FLAG_ADAPT_FROZEN : 0u)
                           | (bad ? CTL_FLAG_NONFINITE : 0u));
    out->tick = st->tick;
    ++st->tick;
    st->first = 0;
    reference_advance(st);
}

#endif /* ARSSMC_CTL_OUTPUT_H */
