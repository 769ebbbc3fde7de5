/*
 * ctl_float32.h -- the control core's float32 toolkit: bit views, compares by bit pattern,
 * exact halving, magnitude clips, fl(a b + c) and fl(a +- b), and the core's build macros.
 *
 * Part of the control core's translation unit (the generated src/control_core.cpp includes
 * it first, after config.h and control_core.h); needs nothing from the generated code.
 * Every operation rounds as the float32 path of host/arssmc/core/controllers.py: IEEE binary32
 * round-to-nearest-even, on the AVR through ctl_fastfp.S (ctl_mul_add, ctl_add_sub, and the
 * +, -, * the compiler calls), on the host built with -ffp-contract=off. Comparisons of floats
 * are integer compares of their bit patterns (an avr-libc float compare is a ~45-cycle call).
 */
#ifndef ARSSMC_CTL_FLOAT32_H
#define ARSSMC_CTL_FLOAT32_H

#include <stdint.h>
#include <string.h>

/* tables in flash on the AVR (PROGMEM), read a field at a time */
#if defined(__AVR__)
#include <avr/pgmspace.h>
#define CTL_ROM PROGMEM
#define ctl_rom_f32(p) pgm_read_float(p)
#define ctl_rom_u32(p) pgm_read_dword(p)
#else
#define CTL_ROM
#define ctl_rom_f32(p) (*(p))
#define ctl_rom_u32(p) (*(p))
#endif

/* The phases stay separate functions even under LTO (each is called once): inlined into one
 * caller, their float temporaries share a stack frame beyond the AVR's 63-byte ldd/std reach
 * and every spill costs four more cycles. */
#if defined(__GNUC__)
#define CTL_NOINLINE __attribute__((noinline))
#else
#define CTL_NOINLINE
#endif

/* The laws' per-axis bodies are expanded once per axis (j a constant): the gains become
 * immediate operands (ldi) instead of table loads, and the state fields fixed offsets. */
#if defined(__GNUC__)
#define CTL_AXIS_INLINE static inline __attribute__((always_inline))
#else
#define CTL_AXIS_INLINE static inline
#endif

#define CTL_SIGN_BIT 0x80000000ul
#define CTL_MAG_MASK 0x7ffffffful

/* ------------------------------------------------------------------ float32 bit views */
static inline uint32_t ctl_bits(float x)
{
    uint32_t u;
    memcpy(&u, &x, sizeof u);
    return u;
}

static inline float ctl_float(uint32_t u)
{
    float x;
    memcpy(&x, &u, sizeof x);
    return x;
}

static inline float ctl_abs(float x)
{
    return ctl_float(ctl_bits(x) & CTL_MAG_MASK);
}

/* x > t for a threshold t >= +0 (finite or +inf): the bit patterns of floats >= +0 order as
 * their values, and every x with the sign bit set is negative as an int32. */
static inline uint8_t ctl_gt_nonneg(float x, float t)
{
    return (int32_t)ctl_bits(x) > (int32_t)ctl_bits(t);
}

/* x / 2, exactly (x * 0.5f): one less in the exponent field while the result stays normal */
static inline float ctl_half(float x)
{
    const uint32_t u = ctl_bits(x);
    const uint32_t e = u & 0x7f800000ul;
    if (e > 0x00800000ul && e != 0x7f800000ul) {
        return ctl_float(u - 0x00800000ul);
    }
    return x * 0.5f; /* zero, subnormal, infinite, NaN */
}

/* |x| <= t for the bit pattern t_bits of a finite t >= 0 (false for NaN) */
static inline uint8_t ctl_mag_le(float x, uint32_t t_bits)
{
    return (ctl_bits(x) & CTL_MAG_MASK) <= t_bits;
}

/* x with its magnitude bounded by t >= 0 (t_bits its bit pattern): copysign(t, x) beyond it,
 * so a NaN becomes +-t (controllers.clip_mag32) */
static inline float ctl_clip_mag(float x, float t, uint32_t t_bits)
{
    const uint32_t u = ctl_bits(x);
    if ((u & CTL_MAG_MASK) > t_bits) {
        return (u & CTL_SIGN_BIT) ? -t : t;
    }
    return x;
}

/* fl(fl(a b) + c): the multiply, then the add, each rounded (not a fused multiply-add, so bit
 * for bit `a * b + c` and the float32 path's a * b + c). On the AVR it is ctl_fastfp.S's
 * ctl_mul_add, which saves a call, a return and an unpacking; a - b c is ctl_mul_add(-b, c, a)
 * (negation is exact). */
#if defined(__AVR__)
extern "C" float ctl_mul_add(float a, float b, float c);
#else
static inline float ctl_mul_add(float a, float b, float c)
{
    return a * b + c;
}
#endif

/* fl(a + b) and fl(a - b), each rounded as the single operation is. On the AVR it is
 * ctl_fastfp.S's ctl_add_sub, which unpacks, compares and aligns the operands once for both;
 * it follows the ABI of `ctl_pm ctl_add_sub(float, float)` (the members in the order avr-gcc
 * returns them: diff in r21:r18, sum in r25:r22), but is called from an asm statement with
 * the operands in those same registers: avr-gcc (5.4) stores a returned 8-byte struct to the
 * stack and reloads it (32 cycles a call). */
typedef struct {
    float diff, sum;
} ctl_pm;
static inline ctl_pm ctl_add_sub(float a, float b)
{
#if defined(__AVR__)
    register float sum asm("r22") = a;
    register float diff asm("r18") = b;
    /* clobbers r26, r27, r30, r31, r0 (the asm's own scratch) and T, as a libgcc float call */
    asm("call ctl_add_sub" : "+r"(sum), "+r"(diff) : : "r26", "r27", "r30", "r31");
    const ctl_pm r = { diff, sum };
#else
    const ctl_pm r = { a - b, a + b };
#endif
    return r;
}

#endif /* ARSSMC_CTL_FLOAT32_H */
