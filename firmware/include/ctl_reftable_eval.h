/*
 * ctl_reftable_eval.h -- the evaluator of the compiled reference table (ctl_reftable.h), the
 * same for every trajectory; arssmc_codegen.reftable evaluates the table in Python, bit for bit.
 *
 * Time index: 64 bits (ref_hi, ref_lo) advanced by CTL_REF_STEP_HI:LO every tick, so sample k
 * has k step mod 2^64 exactly: the tick itself in ref_hi for a table that ends, else 2^-32 of
 * the period (ref_lo its fraction), without drift over any run. Piece i holds first_i <= ref_hi
 * < first_{i+1}; reference_eval walks forward one piece at a time (a piece holds at least one
 * tick) and starts over when a periodic index wraps. In the piece, x = (index - first) 2^-shift
 * in [0, 1) is the 32-bit X, its powers P2, P3 (32 bits), P4, P5 (16 bits); per axis and output
 * (pos: degree 5, vel: 4, acc: 3) R = c0 + M32(c1, X) + M32(c2, P2) + M32(c3, P3) + M16(c4, P4)
 * ... with 16 x 16-bit products only (ctl_ref_m32, ctl_ref_m16; on the AVR the assembler of
 * ctl_ref_sums), and the output is float32(R 2^-q), rounded once (ctl_ref_float). The cost does
 * not depend on the trajectory.
 *
 * Contract. Included once, by the generated src/reference.h after its table, inside
 * control_core.cpp: one translation unit, every function static, so the compiler may inline
 * them into the core's (on the AVR ctl_ref_sums stays one call). Before it the includer has
 * defined
 *   - control_core.cpp: CTL_AXIS_INLINE (always inline), CTL_SIGN_BIT (0x80000000ul),
 *     float ctl_float(uint32_t) (the float of a bit pattern), and from control_core.h the
 *     ctl_state fields ref_lo, ref_hi (the time index), ref_first, ref_next, ref_piece (the
 *     current piece), tick and in[3] (ctl_axis_in: the floats ref_pos, ref_vel, ref_acc);
 *   - config.h: CTL_REF_N_PIECES, CTL_REF_PIECES_PER_CHUNK (a power of two), CTL_REF_STEP_HI,
 *     CTL_REF_STEP_LO;
 *   - reference.h: the table, arrays of CTL_REF_PIECES_PER_CHUNK ctl_ref_piece records (the
 *     last array may be shorter), piece 0 first and first_0 = 0, and g_ref_chunk[c], array c's
 *     address: on the AVR a ctl_far filled by ctl_ref_chunks_init() (which reference_reset
 *     calls), on the host a const ctl_ref_piece pointer.
 * It defines reference_reset, reference_seek, reference_eval and reference_advance (what the
 * core calls) and the ctl_ref_ helpers.
 */
#ifndef CTL_REFTABLE_EVAL_H
#define CTL_REFTABLE_EVAL_H

#include <stdint.h>
#include <string.h>

#include "ctl_reftable.h"

static_assert(__builtin_offsetof(ctl_axis_in, ref_vel) == __builtin_offsetof(ctl_axis_in, ref_pos) + 4u
                  && __builtin_offsetof(ctl_axis_in, ref_acc) == __builtin_offsetof(ctl_axis_in, ref_pos) + 8u,
              "ref_pos, ref_vel, ref_acc: adjacent floats");

#if defined(__AVR__)
/* the 4 bytes at *a (ELPM through RAMPZ:Z), a advanced past them */
CTL_AXIS_INLINE uint32_t ctl_ref_u32(ctl_far *a)
{
    uint32_t v;
    const ctl_far p = *a;
    __asm__ volatile("out %[rampz], %C[p]\n\t"
                     "movw r30, %A[p]\n\t"
                     "elpm %A[v], Z+\n\t"
                     "elpm %B[v], Z+\n\t"
                     "elpm %C[v], Z+\n\t"
                     "elpm %D[v], Z+\n\t"
                     : [v] "=&r"(v)
                     : [p] "r"(p), [rampz] "I"(_SFR_IO_ADDR(RAMPZ))
                     : "r30", "r31");
    *a = p + 4u;
    return v;
}

CTL_AXIS_INLINE uint8_t ctl_ref_u8(ctl_far *a)
{
    const uint8_t v = pgm_read_byte_far(*a);
    *a += 1u;
    return v;
}
#else
/* on the host the chunk pointers are constants: nothing to set at reset */
static void ctl_ref_chunks_init(void)
{
}

CTL_AXIS_INLINE uint32_t ctl_ref_u32(ctl_far *a)
{
    uint32_t v;
    memcpy(&v, *a, sizeof v);
    *a += 4;
    return v;
}

CTL_AXIS_INLINE uint8_t ctl_ref_u8(ctl_far *a)
{
    return *(*a)++;
}
#endif

/* the address of piece i */
static inline ctl_far ctl_ref_addr(uint16_t i)
{
    const uint16_t local = (uint16_t)(i & (CTL_REF_PIECES_PER_CHUNK - 1u));
#if defined(__AVR__)
    return g_ref_chunk[i / CTL_REF_PIECES_PER_CHUNK] + (uint16_t)(local * (uint16_t)sizeof(ctl_ref_piece));
#else
    return (ctl_far)(g_ref_chunk[i / CTL_REF_PIECES_PER_CHUNK] + local);
#endif
}

static inline uint32_t ctl_ref_first(uint16_t i)
{
    ctl_far a = ctl_ref_addr(i);
    return ctl_ref_u32(&a);
}

/* a b, 16 x 16 -> 32 bits unsigned (on the AVR four mul, inline) */
CTL_AXIS_INLINE uint32_t ctl_ref_umul(uint16_t a, uint16_t b)
{
#if defined(__AVR__)
    uint32_t r;
    __asm__("mul %A1, %A2\n\t"
            "movw %A0, r0\n\t"
            "mul %B1, %B2\n\t"
            "movw %C0, r0\n\t"
            "mul %A1, %B2\n\t"
            "add %B0, r0\n\t"
            "adc %C0, r1\n\t"
            "clr r1\n\t"
            "adc %D0, r1\n\t"
            "mul %B1, %A2\n\t"
            "add %B0, r0\n\t"
            "adc %C0, r1\n\t"
            "clr r1\n\t"
            "adc %D0, r1\n\t"
            : "=&r"(r)
            : "r"(a), "r"(b));
    return r;
#else
    return (uint32_t)a * b;
#endif
}

/* a b exactly, modulo 2^32: the unsigned product less b 2^16 when a < 0 */
CTL_AXIS_INLINE uint32_t ctl_ref_smul(int16_t a, uint16_t b)
{
    uint32_t p = ctl_ref_umul((uint16_t)a, b);
    if (a < 0) {
        p -= (uint32_t)b << 16;
    }
    return p;
}

/* floor(c p 2^-32) less the low halves' product: ch ph + (ch pl >> 16) + (cl ph >> 16) */
CTL_AXIS_INLINE uint32_t ctl_ref_m32(int32_t c, uint32_t p)
{
    const int16_t ch = (int16_t)(c >> 16);
    const uint16_t ph = (uint16_t)(p >> 16);
    return ctl_ref_smul(ch, ph) + (uint32_t)((int32_t)ctl_ref_smul(ch, (uint16_t)p) >> 16)
           + (ctl_ref_umul((uint16_t)c, ph) >> 16);
}

/* ch p + (cl p >> 16), p 16 bits */
CTL_AXIS_INLINE uint32_t ctl_ref_m16(int32_t c, uint16_t p)
{
    return ctl_ref_smul((int16_t)(c >> 16), p) + (ctl_ref_umul((uint16_t)c, p) >> 16);
}

/* float32(r 2^-q), rounded to nearest even; +0 for r = 0 (the host's; the AVR's in ctl_ref_sums) */
__attribute__((unused)) static float ctl_ref_float(uint32_t r, uint8_t q)
{
    if (r == 0u) {
        return 0.0f;
    }
    uint32_t s = 0u;
    uint32_t m = r;
    if (r & CTL_SIGN_BIT) {
        s = CTL_SIGN_BIT;
        m = 0u - r;
    }
    uint8_t e = (uint8_t)(158u - q); /* biased exponent of the leading one at bit 31 */
    while (!(m & 0xff000000ul)) {
        m <<= 8;
        e = (uint8_t)(e - 8u);
    }
    while (!(m & CTL_SIGN_BIT)) {
        m <<= 1;
        --e;
    }
    uint32_t mant = m >> 8;
    const uint8_t rem = (uint8_t)m;
    if (rem > 0x80u || (rem == 0x80u && (mant & 1u))) {
        ++mant;
        if (mant >> 24) {
            mant >>= 1;
            ++e;
        }
    }
    return ctl_float(s | ((uint32_t)e << 23) | (mant & 0x7ffffful));
}

static inline uint32_t ctl_ref_shl(uint32_t v, uint8_t n)
{
    while (n >= 8u) {
        v <<= 8;
        n = (uint8_t)(n - 8u);
    }
    return v << n;
}

static inline uint32_t ctl_ref_shr(uint32_t v, uint8_t n)
{
    while (n >= 8u) {
        v >>= 8;
        n = (uint8_t)(n - 8u);
    }
    return v >> n;
}

/* one output: its n coefficients read at *a, R = c0 + M32(c1, X) + M32(c2, P2) + M32(c3, P3)
 * + M16(c4, P4) + M16(c5, P5), as float32 */
typedef struct {
    uint32_t p32[3]; /* X, P2, P3 */
    uint16_t p16[2]; /* P4, P5 */
    uint8_t q[9];    /* the piece's exponents (ctl_ref_sums reads them here) */
} ctl_ref_powers;

#if defined(__AVR__)
/* The nine sums R of a piece, on the AVR in assembler (the C version below computes the same
 * integers): the exponents and coefficients read from flash at addr (ELPM Z+ through RAMPZ:Z,
 * which crosses 64 KB boundaries) into pw->q and registers, the powers at pw, the outputs to r[0..8]. Per output: R = c0, then three
 * M32 terms (ch ph, ch pl >> 16, cl ph >> 16: 16 x 16-bit products of four mul, a negative ch
 * corrected by subtracting the power's half << 16) and 2, 1, 0 M16 terms. One asm statement
 * with its operands in the registers of a call; the compiler saves the call-saved registers
 * it names (not inlined: the asm uses Y, so the function must need no frame pointer). */
__attribute__((noinline)) static void ctl_ref_sums(ctl_far addr, ctl_ref_powers *pw, float *r)
{
    register ctl_far r_addr __asm__("r22") = addr;
    register ctl_ref_powers *r_pw __asm__("r20") = pw;
    register float *r_out __asm__("r18") = r;
    __asm__ volatile(R"ASM(
.macro rq_umul al, ah, bl, bh
    mul \al, \bl
    movw r14, r0
    mul \ah, \bh
    movw r16, r0
    mul \al, \bh
    add r15, r0
    adc r16, r1
    adc r17, r18
    mul \ah, \bl
    add r15, r0
    adc r16, r1
    adc r17, r18
.endm
    out %[rampz], r24
    movw r30, r22
    movw r26, r18
    clr r18
    clr r19
    movw r28, r20
    adiw r28, 16
    ldi r25, 9
10:
    elpm r0, Z+
    st Y+, r0
    dec r25
    brne 10b
    ldi r22, 3
1:
    ldi r23, 6
2:
    movw r28, r20
    elpm r2, Z+
    elpm r3, Z+
    elpm r4, Z+
    elpm r5, Z+
    ldi r25, 3
3:
    elpm r6, Z+
    elpm r7, Z+
    elpm r8, Z+
    elpm r9, Z+
    ld r10, Y+
    ld r11, Y+
    ld r12, Y+
    ld r13, Y+
    rq_umul r8, r9, r12, r13
    sbrs r9, 7
    rjmp 4f
    sub r16, r12
    sbc r17, r13
4:
    add r2, r14
    adc r3, r15
    adc r4, r16
    adc r5, r17
    rq_umul r8, r9, r10, r11
    sbrs r9, 7
    rjmp 4f
    sub r16, r10
    sbc r17, r11
4:
    mov r24, r17
    lsl r24
    sbc r24, r24
    add r2, r16
    adc r3, r17
    adc r4, r24
    adc r5, r24
    rq_umul r6, r7, r12, r13
    add r2, r16
    adc r3, r17
    adc r4, r18
    adc r5, r18
    dec r25
    breq 7f
    rjmp 3b
7:
    mov r25, r23
    subi r25, 4
    breq 6f
5:
    elpm r6, Z+
    elpm r7, Z+
    elpm r8, Z+
    elpm r9, Z+
    ld r10, Y+
    ld r11, Y+
    rq_umul r8, r9, r10, r11
    sbrs r9, 7
    rjmp 4f
    sub r16, r10
    sbc r17, r11
4:
    add r2, r14
    adc r3, r15
    adc r4, r16
    adc r5, r17
    rq_umul r6, r7, r10, r11
    add r2, r16
    adc r3, r17
    adc r4, r18
    adc r5, r18
    dec r25
    breq 7f
    rjmp 5b
7:
6:
    ; float32(R 2^-q), rounded to nearest even (+0 for R = 0), stored at X; q = pw->q[r19++]
    movw r28, r20
    adiw r28, 16
    add r28, r19
    adc r29, r18
    inc r19
    ld r0, Y
    ldi r24, 158
    sub r24, r0
    mov r0, r2
    or r0, r3
    or r0, r4
    or r0, r5
    brne 8f
    st X+, r18
    st X+, r18
    st X+, r18
    st X+, r18
    rjmp 9f
8:
    mov r25, r5
    andi r25, 0x80
    sbrs r5, 7
    rjmp 11f
    com r5
    com r4
    com r3
    com r2
    sec
    adc r2, r18
    adc r3, r18
    adc r4, r18
    adc r5, r18
11:
    tst r5
    brne 12f
    mov r5, r4
    mov r4, r3
    mov r3, r2
    clr r2
    subi r24, 8
    rjmp 11b
12:
    sbrc r5, 7
    rjmp 13f
    lsl r2
    rol r3
    rol r4
    rol r5
    dec r24
    rjmp 12b
13:
    lsl r2
    brcc 15f
    brne 14f
    sbrs r3, 0
    rjmp 15f
14:
    sec
    adc r3, r18
    adc r4, r18
    adc r5, r18
    brne 15f
    sec
    ror r5
    inc r24
15:
    lsl r5
    lsr r24
    ror r5
    or r24, r25
    st X+, r3
    st X+, r4
    st X+, r5
    st X+, r24
9:
    dec r23
    cpi r23, 3
    breq 7f
    rjmp 2b
7:
    dec r22
    breq 7f
    rjmp 1b
7:
    clr r1
    out %[rampz], r1
.purgem rq_umul
)ASM"
                     : "+r"(r_addr), "+r"(r_pw), "+r"(r_out)
                     : [rampz] "I"(_SFR_IO_ADDR(RAMPZ))
                     : "r2", "r3", "r4", "r5", "r6", "r7", "r8", "r9", "r10", "r11", "r12", "r13", "r14",
                       "r15", "r16", "r17", "r26", "r27", "r28", "r29", "r30", "r31", "memory");
}
#else
static void ctl_ref_sums(ctl_far a, ctl_ref_powers *pw, float *r)
{
    for (uint8_t n = 0; n < 9u; ++n) {
        pw->q[n] = ctl_ref_u8(&a);
    }
    for (uint8_t j = 0; j < 3u; ++j) {
        for (uint8_t n = 6; n > 3u; --n) {
            uint32_t s = ctl_ref_u32(&a);
            for (uint8_t m = 0; m < 3u; ++m) {
                s += ctl_ref_m32((int32_t)ctl_ref_u32(&a), pw->p32[m]);
            }
            for (uint8_t m = 4; m < n; ++m) {
                s += ctl_ref_m16((int32_t)ctl_ref_u32(&a), pw->p16[m - 4u]);
            }
            *r++ = ctl_ref_float(s, pw->q[2u * j + j + (6u - n)]);
        }
    }
}
#endif

/* piece i becomes the current one: its first index and the next piece's, kept in the state */
static void ctl_ref_enter(ctl_state *st, uint16_t i)
{
    st->ref_piece = i;
    st->ref_first = ctl_ref_first(i);
    st->ref_next = i + 1u < CTL_REF_N_PIECES ? ctl_ref_first((uint16_t)(i + 1u)) : 0xfffffffful;
}

static void reference_reset(ctl_state *st)
{
    ctl_ref_chunks_init();
    st->ref_lo = 0;
    st->ref_hi = 0;
    ctl_ref_enter(st, 0);
}

/* After the tick was set (ctl_restart): the index of that tick, k step mod 2^64 (what k calls
 * of reference_advance from 0 give), and its piece (a binary search). */
static void reference_seek(ctl_state *st)
{
    const uint64_t d = ((uint64_t)CTL_REF_STEP_HI << 32) | (uint64_t)CTL_REF_STEP_LO;
    const uint64_t index = (uint64_t)st->tick * d;
    st->ref_lo = (uint32_t)index;
    st->ref_hi = (uint32_t)(index >> 32);
    uint16_t lo = 0;
    uint16_t hi = (uint16_t)(CTL_REF_N_PIECES - 1u);
    while (lo < hi) {
        const uint16_t mid = (uint16_t)(lo + (uint16_t)(hi - lo + 1u) / 2u);
        if (ctl_ref_first(mid) <= st->ref_hi) {
            lo = mid;
        } else {
            hi = (uint16_t)(mid - 1u);
        }
    }
    ctl_ref_enter(st, lo);
}

/* ref_pos, ref_vel and ref_acc of the three axes at the current index */
static void reference_eval(ctl_state *st)
{
    const uint32_t hi = st->ref_hi;
    if (hi < st->ref_first) {
        ctl_ref_enter(st, 0); /* a periodic index wrapped */
    }
    while (hi >= st->ref_next && st->ref_piece + 1u < CTL_REF_N_PIECES) {
        const uint16_t i = (uint16_t)(st->ref_piece + 1u);
        st->ref_piece = i;
        st->ref_first = st->ref_next;
        st->ref_next = i + 1u < CTL_REF_N_PIECES ? ctl_ref_first((uint16_t)(i + 1u)) : 0xfffffffful;
    }
    ctl_far a = ctl_ref_addr(st->ref_piece) + 4u;
    const uint32_t d = hi - st->ref_first;
    const uint8_t sh = ctl_ref_u8(&a);
    uint32_t x;
    if (sh >= 32u) {
        x = ctl_ref_shr(d, (uint8_t)(sh - 32u));
    } else if (sh == 0u) {
        x = st->ref_lo;
    } else {
        x = ctl_ref_shl(d, (uint8_t)(32u - sh)) | ctl_ref_shr(st->ref_lo, sh);
    }
    const uint16_t xh = (uint16_t)(x >> 16);
    const uint32_t p2 = ctl_ref_umul(xh, xh) + (ctl_ref_umul(xh, (uint16_t)x) >> 15);
    const uint16_t p2h = (uint16_t)(p2 >> 16);
    ctl_ref_powers pw;
    pw.p32[0] = x;
    pw.p32[1] = p2;
    pw.p32[2] = ctl_ref_umul(p2h, xh) + (ctl_ref_umul(p2h, (uint16_t)x) >> 16) + (ctl_ref_umul((uint16_t)p2, xh) >> 16);
    pw.p16[0] = (uint16_t)(ctl_ref_umul(p2h, p2h) >> 16);
    pw.p16[1] = (uint16_t)(ctl_ref_umul(pw.p16[0], xh) >> 16);
    float r[9];
    ctl_ref_sums(a, &pw, r);
    for (uint8_t j = 0; j < 3u; ++j) {
        ctl_axis_in *in = &st->in[j];
        in->ref_pos = r[3u * j];
        in->ref_vel = r[3u * j + 1u];
        in->ref_acc = r[3u * j + 2u];
    }
}

/* after sample k: index_{k+1} = index_k + step (mod 2^64) */
static void reference_advance(ctl_state *st)
{
    const uint32_t lo = st->ref_lo + CTL_REF_STEP_LO;
    st->ref_hi += CTL_REF_STEP_HI + (uint32_t)(lo < st->ref_lo);
    st->ref_lo = lo;
}

#endif /* CTL_REFTABLE_EVAL_H */
