/* ctl_fastfp.S -- faster IEEE binary32 add, subtract and multiply for the ATmega2560.
 *
 * Contract. avr-gcc's float ABI: a in r25:r22, b in r21:r18, the result in r25:r22; r18-r27,
 * r30, r31, r0 and T clobbered, r1 = 0 on return. Every result is IEEE binary32
 * round-to-nearest-even, bit for bit what avr-libc returns (and what numpy's float32 and the
 * host's SSE return).
 *   __addsf3(a, b) = fl(a + b), __subsf3(a, b) = fl(a - b), __mulsf3(a, b) = fl(a b): they
 *     replace avr-libc's for the whole program (the linker takes ctl_fastfp.o out of the
 *     runtime library's archive for ctl_mul_add, which the control core calls, before it
 *     searches libm), so the control core's C++ stays plain `a * b + c`.
 *   ctl_mul_add(a, b, c) = fl(fl(a b) + c): the multiply then the add with both roundings
 *     (not a fused multiply-add: bit for bit what `a * b + c` gives); c in r17:r14 (the ABI's
 *     third float argument, call-saved: read, never written). a, by convention the constant,
 *     is the factor tested first for zero low bytes (b in __mulsf3).
 *   ctl_add_sub(a, b) returns fl(a + b) in r25:r22 and fl(a - b) in r21:r18 (the ABI of a
 *     returned struct { float diff, sum; }; same clobbers).
 *
 * How. The fast paths handle normal operands whose result is a normal number, and zeros;
 * every other case (subnormal, infinite or NaN operands, results that could overflow or
 * underflow) goes to avr-libc's own code (__addsf3x / __mulsf3x then __fp_round, exactly what
 * its __addsf3 and __mulsf3 do). What is saved: avr-libc's nested calls (__addsf3 ->
 * __addsf3x -> __fp_split3, then __fp_round) and its general-purpose unpacking and loops. The
 * add aligns the smaller operand without losing a bit for distances below 8 (unrolled 1..4-bit
 * right shifts, or a byte right and 1..3 bits left) and by whole bytes with a sticky byte
 * beyond; the multiply skips the partial products of a zero low byte, or two, of either factor
 * (constants with short mantissas: 6 or 3 of the 9 8x8 products); __addsf3 and __mulsf3 round
 * the packed result, a carry out of the mantissa stepping the exponent. In the control step
 * (trajectory I, simavr) a multiply costs about 90 cycles and an add about 86, call included
 * (avr-libc: 132 and 117). ctl_mul_add's fast path runs the multiply's, rounds the product and
 * goes into its own two copies of the add's fast path (product >= c or < c in magnitude) with
 * the product still unpacked (mantissa, exponent and sign in registers), so it saves a call, a
 * return, the product's packing and its unpacking. ctl_add_sub does one unpacking, |a| vs |b|
 * comparison and alignment for both, then the sum and the difference each normalised and
 * rounded as the add's own fast path does; off the fast path, __subsf3 then __addsf3 in full.
 *
 * The add's and the multiply's fast paths exist in several copies (x = a or x = b, the
 * product or c, ...); each copy is one expansion of the assembler macros below, its local
 * labels named .L<prefix>_<name> by the prefix it is given. On other targets (the host build)
 * this file assembles to nothing.
 * Checked against numpy float32 on random and special operands in the emulator tier
 * (tests/test_codegen.py).
 */
#if defined(__AVR__)

#define A0 r22
#define A1 r23
#define A2 r24
#define A3 r25
#define B0 r18
#define B1 r19
#define B2 r20
#define B3 r21

    .section .text.ctl_fastfp, "ax", @progbits

/* ========================================================================= the add's macros */

/* y's mantissa M2:M1:M0 and the guard byte r21 one bit right, or one bit left. */
.macro mant_rshift M0, M1, M2
    lsr \M2
    ror \M1
    ror \M0
    ror r21
.endm
.macro mant_lshift M0, M1, M2
    lsl r21
    rol \M0
    rol \M1
    rol \M2
.endm

/* The add's fast path once |x| >= |y| is known, so that no registers are swapped: x's
 * mantissa bytes L0..L2, top byte HX and exponent - 1 in EL; y's M0..M2, HY and EY (both
 * exponents 0..251). p prefixes the labels; v names the variant:
 * "a", "b": __addsf3's, x = a or x = b, both operands still packed;
 * "p", "c": ctl_mul_add's, the rounded product unpacked (mantissa A2:A0 with its leading bit
 * set, exponent - 1 in r25, sign in T; no top byte) and c packed in B (B2's bit 7 already
 * set to the leading bit by then), x = the product or x = c. Ends with x + y packed in r25:r22;
 * "sa", "sb": ctl_add_sub's, x = a or x = b, ending in add_sub_finish.
 * add_core picks the registers of the variant; add_core_regs is the code (packed: 1 for the
 * variants whose operands are both packed).
 * Registers once the signs are read: r21 the guard byte G (the 8 bits below y's, then the
 * result's, last bit; r21 is HY or HX, read by then), r30 = d = ex - ey, EY the sticky byte S
 * of whole bytes shifted out, RD (r25 in "a", "b", HX or HY, read by then; r26 in "p", "c")
 * r = d mod 8 on the byte paths, r31 bit 7 effective subtraction, T the sign. Alignment of y
 * by d: d < 8 shifts y's 32 bits M2:M1:M0:G right by d, which loses nothing (G starts at 0):
 * d = 1..4 by 1-bit steps, 5..7 a byte right then 8 - d bits left; d = 8..25 does that for r
 * first, then moves d div 8 whole bytes, the bytes leaving G ORed into S, and jams S into G's
 * last bit (bits 5..0 of G then only count as sticky: a sum or difference normalises by at
 * most one bit when d >= 2). For r = 5..7 the byte paths move d div 8 + 1 bytes and jam first,
 * then shift left 8 - r bits (the jam bit stays below G's bit 6). */
.macro add_core p, v
    .ifc \v,a
        add_core_regs \p, \v, 1, A0, A1, A2, A3, B0, B1, B2, B3, r26, r27, r25
    .endif
    .ifc \v,sa
        add_core_regs \p, \v, 1, A0, A1, A2, A3, B0, B1, B2, B3, r26, r27, r25
    .endif
    .ifc \v,b
        add_core_regs \p, \v, 1, B0, B1, B2, B3, A0, A1, A2, A3, r27, r26, r25
    .endif
    .ifc \v,sb
        add_core_regs \p, \v, 1, B0, B1, B2, B3, A0, A1, A2, A3, r27, r26, r25
    .endif
    .ifc \v,p
        add_core_regs \p, \v, 0, A0, A1, A2, none, B0, B1, B2, B3, r25, r27, r26
    .endif
    .ifc \v,c
        add_core_regs \p, \v, 0, B0, B1, B2, B3, A0, A1, A2, none, r27, r25, r26
    .endif
.endm

.macro add_core_regs p, v, packed, L0, L1, L2, HX, M0, M1, M2, HY, EL, EY, RD
    cpi \EL, 25                 /* ex >= 26: a subtraction cannot underflow */
    brlo .L\p\()_near_libc
    .if \packed
    bst \HX, 7                  /* sign of the result: that of x */
    mov r31, \HX
    eor r31, \HY                /* bit 7: effective subtraction */
    ori \M2, 0x80
    .else
    bld r31, 7                  /* bit 7: the product's sign (T) xor c's, effective subtraction */
    eor r31, B3
    .ifc \v,c
    bst B3, 7                   /* sign of the result: that of x = c */
    .endif
    .endif
    mov r30, \EL
    sub r30, \EY                /* d = ex - ey */
    brne .L\p\()_d
    .if \packed
    ori \L2, 0x80               /* d = 0 */
    .endif
    clr r21
    rjmp .L\p\()_addsub
.L\p\()_near_d5:
    rjmp .L\p\()_d5
.L\p\()_d:                      /* d = 1..255 */
    .if \packed
    cpi r30, 26
    brsh .L\p\()_ret
    ori \L2, 0x80
    clr r21
    .else
    clr r21
    cpi r30, 26
    .ifc \v,p
    brsh .L\p\()_pack           /* the sum rounds to the product: packed as it is */
    .else
    brsh .L\p\()_ret
    .endif
    .endif
    cpi r30, 5
    brsh .L\p\()_near_d5
    cpi r30, 2                  /* d = 1..4 */
    brlo .L\p\()_r1
    breq .L\p\()_r2
    cpi r30, 4
    brlo .L\p\()_r3
    mant_rshift \M0, \M1, \M2
.L\p\()_r3:
    mant_rshift \M0, \M1, \M2
.L\p\()_r2:
    mant_rshift \M0, \M1, \M2
.L\p\()_r1:
    mant_rshift \M0, \M1, \M2
.L\p\()_addsub:
    .ifc \v,sa
    add_sub_finish \p, \v, \L0, \L1, \L2, \M0, \M1, \M2, \EL, r21, \EY, r25, \M2
    .else
    .ifc \v,sb
    add_sub_finish \p, \v, \L0, \L1, \L2, \M0, \M1, \M2, \EL, r21, \EY, r25, \M2
    .else
    add_finish \p, \v, \L0, \L1, \L2, \M0, \M1, \M2, \EL
    .endif
    .endif
.L\p\()_d5:
    cpi r30, 8
    brsh .L\p\()_d8
    mov r21, \M0                /* d = 5..7: a byte right, 8 - d bits left */
    mov \M0, \M1
    mov \M1, \M2
    clr \M2
    cpi r30, 6
    breq .L\p\()_l2
    brsh .L\p\()_l1
.L\p\()_l3:
    mant_lshift \M0, \M1, \M2
.L\p\()_l2:
    mant_lshift \M0, \M1, \M2
.L\p\()_l1:
    mant_lshift \M0, \M1, \M2
    rjmp .L\p\()_addsub
.L\p\()_bl:                     /* r = 5..7: d div 8 + 1 = 2 or 3 bytes, jam, 8 - r bits left */
    mov \EY, \M0                /* EY: the sticky byte S from here */
    mov r21, \M1
    mov \M0, \M2
    clr \M1
    clr \M2
    sbrs r30, 4
    rjmp 1f
    or \EY, r21
    mov r21, \M0
    clr \M0
1:  cpse \EY, r1
    ori r21, 1
    cpi \RD, 6
    brlo .L\p\()_l3
    breq .L\p\()_l2
    rjmp .L\p\()_l1
.L\p\()_d8:                     /* d = 8..25 */
    mov \RD, r30
    andi \RD, 7                 /* r = d mod 8 */
    breq .L\p\()_bytes
    cpi \RD, 5
    brsh .L\p\()_bl
    cpi \RD, 2
    brlo .L\p\()_br1
    breq .L\p\()_br2
    cpi \RD, 4
    brlo .L\p\()_br3
    mant_rshift \M0, \M1, \M2
.L\p\()_br3:
    mant_rshift \M0, \M1, \M2
.L\p\()_br2:
    mant_rshift \M0, \M1, \M2
.L\p\()_br1:
    mant_rshift \M0, \M1, \M2
.L\p\()_bytes:                  /* d div 8 = 1..3 whole bytes */
    sbrc r30, 4
    rjmp .L\p\()_k23
    mov \EY, r21
    mov r21, \M0
    mov \M0, \M1
    mov \M1, \M2
    clr \M2
.L\p\()_jam:
    cpse \EY, r1                /* r1 = 0 */
    ori r21, 1
    rjmp .L\p\()_addsub
.L\p\()_k23:
    mov \EY, r21                /* two bytes */
    or \EY, \M0
    mov r21, \M1
    mov \M0, \M2
    clr \M1
    clr \M2
    sbrs r30, 3
    rjmp .L\p\()_jam
    or \EY, r21                 /* d = 24, 25: three */
    mov r21, \M0
    clr \M0
    rjmp .L\p\()_jam
.endm

/* The end of the add's fast path for __addsf3 and ctl_mul_add (v = "a", "b", "p", "c"), y
 * aligned: the effective addition or subtraction, normalisation, packing and rounding to
 * nearest even; returns x + y in r25:r22. The guard byte G is r21. */
.macro add_finish p, v, L0, L1, L2, M0, M1, M2, EL
    sbrc r31, 7
    rjmp .L\p\()_sub
    add \L0, \M0                /* effective addition */
    adc \L1, \M1
    adc \L2, \M2
    brcc .L\p\()_pack
    ror \L2
    ror \L1
    ror \L0
    ror r21
    brcc 1f
    ori r21, 1
1:  inc \EL
.L\p\()_pack:                   /* mantissa L2:L1:L0 (leading bit set), exponent EL + 1, sign T */
    .ifc \v,b
    movw A0, B0
    mov A2, B2
    mov A3, \EL
    inc A3
    .endif
    .ifc \v,c
    movw A0, B0
    mov A2, B2
    mov A3, \EL
    inc A3
    .endif
    .ifc \v,a
    inc \EL
    mov A3, \EL
    .endif
    .ifc \v,p
    inc A3                      /* EL = A3 */
    .endif
    lsl A2
    lsr A3
    ror A2
    bld A3, 7
    sbrs r21, 7                 /* round to nearest even on the packed bits: a carry out */
    ret                         /* of the mantissa steps the exponent, up to 254 at most */
    andi r21, 0x7f
    brne 1f
    sbrs A0, 0
    ret
1:  subi A0, 0xff
    sbci A1, 0xff
    sbci A2, 0xff
    sbci A3, 0xff
    ret
.L\p\()_sub:
    neg r21                     /* effective subtraction: (x, 0) - (y, G) */
    sbc \L0, \M0
    sbc \L1, \M1
    sbc \L2, \M2
    brmi .L\p\()_pack           /* leading bit still set */
    tst \L2
    breq .L\p\()_bytes_norm
    dec \EL                     /* one bit left, G's too; more only when d <= 1, and */
    lsl r21                     /* then G = 0 after it */
    rol \L0
    rol \L1
    rol \L2
    brmi .L\p\()_pack
.L\p\()_norm:
    dec \EL
    lsl \L0
    rol \L1
    rol \L2
    brpl .L\p\()_norm
    rjmp .L\p\()_pack
.L\p\()_bytes_norm:             /* top byte cancelled (d <= 1, G = 0 or 0x80): whole bytes */
    mov r30, \L1
    or r30, \L0
    or r30, r21
    breq .L\p\()_zero           /* exact cancellation: +0 */
1:  mov \L2, \L1
    mov \L1, \L0
    mov \L0, r21
    clr r21
    subi \EL, 8
    tst \L2
    breq 1b
    brpl .L\p\()_norm
    rjmp .L\p\()_pack
.L\p\()_zero:
    clr A0
    clr A1
    movw A2, A0
    ret
.endm

/* ctl_add_sub's end of the add's fast path ("sa": x = a, "sb": x = b), y aligned: the sum
 * L + M and the difference (L, 0) - (M, G) both from the aligned operands, each normalised
 * and rounded as add_finish does. The difference is formed first on a copy r31:r30:D2, guard
 * GD (D2 = EY, GD = r25: free by then), the sum then in place; the sum's exponent goes to
 * ES = M2 (free once the sum is formed). Packed: the sum in L0:L1:L2:ES, the difference in
 * r30:r31:D2:EL; then placed by r0's bit 7 (the signs differ: a + b is the difference) as
 * a + b in r25:r22 and a - b in r21:r18, both with x's sign T, except that a - b = -(b - a)
 * takes the other sign when x = b. */
.macro add_sub_finish p, v, L0, L1, L2, M0, M1, M2, EL, G, D2, GD, ES
    mov r0, r31                 /* bit 7: the signs differ */
    movw r30, \L0               /* the difference: (x, 0) - (y, G) */
    mov \D2, \L2
    mov \GD, \G
    neg \GD
    sbc r30, \M0
    sbc r31, \M1
    sbc \D2, \M2
    add \L0, \M0                /* the sum */
    adc \L1, \M1
    adc \L2, \M2
    mov \ES, \EL
    brcc 1f
    ror \L2
    ror \L1
    ror \L0
    ror \G
    brcc 2f
    ori \G, 1
2:  inc \ES
1:  inc \ES                     /* the sum packed, then rounded to nearest even */
    lsl \L2
    lsr \ES
    ror \L2
    bld \ES, 7
    sbrs \G, 7
    rjmp .L\p\()_diff
    andi \G, 0x7f
    brne 1f
    sbrs \L0, 0
    rjmp .L\p\()_diff
1:  subi \L0, 0xff
    sbci \L1, 0xff
    sbci \L2, 0xff
    sbci \ES, 0xff
.L\p\()_diff:
    tst \D2
    brmi .L\p\()_dpack          /* leading bit still set */
    breq .L\p\()_bytes_norm
    dec \EL                     /* one bit left, GD's too; more only when d <= 1, and */
    lsl \GD                     /* then GD = 0 after it */
    rol r30
    rol r31
    rol \D2
    brmi .L\p\()_dpack
.L\p\()_norm:
    dec \EL
    lsl r30
    rol r31
    rol \D2
    brpl .L\p\()_norm
    rjmp .L\p\()_dpack
.L\p\()_bytes_norm:             /* top byte cancelled (d <= 1, GD = 0 or 0x80): whole bytes */
    .ifc \v,sa
    mov \M0, r31
    or \M0, r30
    or \M0, \GD
    brne 1f
    clr \D2                     /* exact cancellation (|a| = |b|): +0 */
    clr \EL
    rjmp .L\p\()_place
    .endif
1:  mov \D2, r31
    mov r31, r30
    mov r30, \GD
    clr \GD
    subi \EL, 8
    tst \D2
    breq 1b
    brpl .L\p\()_norm
.L\p\()_dpack:                  /* the difference packed, then rounded to nearest even */
    inc \EL
    lsl \D2
    lsr \EL
    ror \D2
    bld \EL, 7
    sbrs \GD, 7
    rjmp .L\p\()_place
    andi \GD, 0x7f
    brne 1f
    sbrs r30, 0
    rjmp .L\p\()_place
1:  subi r30, 0xff
    sbci r31, 0xff
    sbci \D2, 0xff
    sbci \EL, 0xff
.L\p\()_place:
    sbrc r0, 7
    rjmp .L\p\()_opp
    .ifc \v,sa
    mov A3, \ES                 /* a + b = the sum, a - b = the difference */
    movw B0, r30
    mov B2, \D2
    mov B3, \EL
    ret
.L\p\()_opp:                    /* a + b = the difference, a - b = the sum */
    movw B0, A0
    mov B3, \ES
    mov B2, A2
    movw A0, r30
    mov A2, \D2
    mov A3, \EL
    ret
    .else
    mov A3, \ES                 /* a + b = the sum, a - b = -(b - a), the difference */
    mov A2, B2
    movw A0, B0
    movw B0, r30
    mov B2, \D2
    mov B3, \EL
    subi B3, 0x80
    ret
.L\p\()_opp:                    /* a + b = the difference, a - b = -(b + (-a)), the sum */
    mov B3, \ES
    subi B3, 0x80
    movw A0, r30
    mov A2, \D2
    mov A3, \EL
    ret
    .endif
.endm

/* ========================================================================= the multiply's macros */

/* The multiply's fast path, expanded for __mulsf3 (ma 0) and ctl_mul_add (ma 1); p prefixes
 * the labels. Unpacks a and b (registers intact until both are known to be normal with a
 * normal product), then leaves the sign in T, the biased exponent e of a product of two
 * [1, 2) mantissas in r25 (2..252; in ctl_mul_add e - 1, 1..249), r21 = 0 and the leading
 * bits set in A2 and B2. */
.macro mul_start p, ma
    mov r26, A2                 /* r26 = ea - 1, r27 = eb - 1, both in 0..253 on the fast path */
    lsl r26
    mov r26, A3
    rol r26
    subi r26, 1
    cpi r26, 254
    brsh .L\p\()_near_special
    mov r27, B2
    lsl r27
    mov r27, B3
    rol r27
    subi r27, 1
    cpi r27, 254
    brsh .L\p\()_near_special
    /* e = ea + eb - 127 = (r26 + r27) - 125; the fast path needs 2 <= e <= 252 (250 in
       ctl_mul_add, whose product, exponent e + 2 at most, must suit the add's fast path) */
    add r26, r27
    brcs .L\p\()_hi
    cpi r26, 127
    brlo .L\p\()_near_special
.L\p\()_e:
    eor r21, A3
    bst r21, 7                  /* sign */
    clr r21                     /* zero */
    mov r25, r26
    .if \ma
    subi r25, 126               /* e - 1 */
    .else
    subi r25, 125               /* e */
    .endif
    ori A2, 0x80
    ori B2, 0x80
.endm

/* Normalisation, rounding and packing of the 48-bit product whose top bytes are P5..P2 (the
 * guard bit P2.7 or, if P5.7 is clear, P2.6) and whose lower bytes STICKY (a list, maybe
 * empty) only count as sticky; q suffixes the labels; the one-bit shift for [1, 2) (mul_sh)
 * follows if sh is 1, else it is placed out of line. __mulsf3 packs first and rounds the
 * packed bits (a carry out of the mantissa steps the exponent: 254 at most), then returns;
 * ctl_mul_add rounds and goes into its add (.Lma_add) with the product unpacked. */
.macro mul_tail p, q, ma, P5, P4, P3, P2, sh, STICKY:vararg
    sbrs \P5, 7                 /* the product of two [1, 2) mantissas is in [1, 4) */
    rjmp .L\p\q\()_sh
    inc r25
.L\p\q\()_rd:
    .if \ma
    lsl \P2                     /* C: the guard bit; Z: no sticky bit */
    brcc .L\p\q\()_pk
    .ifnb \STICKY
    .irp reg, \STICKY
    or \P2, \reg
    .endr
    .endif
    brne 1f
    sbrs \P3, 0
    rjmp .L\p\q\()_pk
1:  subi \P3, 0xff              /* + 1; a carry out (borrow clear) steps e - 1, and */
    sbci \P4, 0xff              /* P5 = 0 then stands for 0x80 (the add sets that bit) */
    sbci \P5, 0xff
    sbci r25, 0xff
.L\p\q\()_pk:
    mul_mov_up \P5, \P4, \P3
    rjmp .Lma_add               /* r25 = e - 1 in 1..251 (e <= 250) */
    .else
    mul_mov_up \P5, \P4, \P3
    lsl A2
    lsr A3
    ror A2
    bld A3, 7
    sbrs \P2, 7
    ret
    andi \P2, 0x7f
    .ifnb \STICKY
    .irp reg, \STICKY
    or \P2, \reg
    .endr
    .endif
    brne 1f
    sbrs A0, 0
    ret
1:  subi A0, 0xff
    sbci A1, 0xff
    sbci A2, 0xff
    sbci A3, 0xff
    ret
    .endif
    .if \sh
    mul_sh \p, \q, \P5, \P4, \P3, \P2
    .endif
.endm

/* The product's mantissa P5:P4:P3 into A2:A1:A0. */
.macro mul_mov_up P5, P4, P3
    mov A2, \P5
    .ifc \P4\P3,r27r26
    movw A0, r26
    .else
    mov A1, \P4
    mov A0, \P3
    .endif
.endm

.macro mul_sh p, q, P5, P4, P3, P2
.L\p\q\()_sh:
    lsl \P2                     /* [1, 2): one bit left (P2's last bit: in STICKY) */
    rol \P3
    rol \P4
    rol \P5
    rjmp .L\p\q\()_rd
.endm

/* The three ways to form the product, the zero bytes of an operand z skipped: 24 x 24 bits
 * (9 partial products of 8 x 8), z0 = 0 (6), z0 = z1 = 0 (3); x the other operand. */
.macro prod9
    /* 24 x 24 -> 48 bits: p0 r30, p1 r31, p2 r26, p3 r27, p4 r22, p5 r23 */
    mul A0, B0
    movw r30, r0
    mul A0, B2
    movw r26, r0
    mul A0, B1
    add r31, r0
    adc r26, r1
    adc r27, r21
    clr r22                     /* a0 done: p4 */
    mul A1, B0
    add r31, r0
    adc r26, r1
    adc r27, r21                /* a0 b + a1 b0 2^8 < 2^32: no carry into p4 */
    mul A1, B1
    add r26, r0
    adc r27, r1
    adc r22, r21
    mul A1, B2
    clr r23                     /* a1 done: p5 */
    add r27, r0
    adc r22, r1                 /* (a1:a0) b < 2^40: none into p5 */
    mul A2, B0
    add r26, r0
    adc r27, r1
    adc r22, r21
    adc r23, r21
    mul A2, B1
    add r27, r0
    adc r22, r1
    adc r23, r21
    mul A2, B2
    add r22, r0
    adc r23, r1
    clr r1
.endm

.macro prod6 Z0, Z1, Z2, X0, X1, X2
    /* z0 = 0: 16 x 24 -> 40 bits: p1 r30, p2 r31, p3 r26, p4 r27, p5 z0 */
    mul \Z1, \X0
    movw r30, r0
    mul \Z1, \X2
    movw r26, r0
    mul \Z1, \X1
    add r31, r0
    adc r26, r1
    adc r27, r21
    mul \Z2, \X0
    add r31, r0
    adc r26, r1
    adc r27, r21                /* z1 x + z2 x0 2^8 < 2^32: no carry into p5 */
    mul \Z2, \X1
    add r26, r0
    adc r27, r1
    adc \Z0, r21
    mul \Z2, \X2
    add r27, r0
    adc \Z0, r1
    clr r1
.endm

.macro prod3 Z2, X0, X1, X2
    /* z0 = z1 = 0: 8 x 24 -> 32 bits: p2 r30, p3 r31, p4 r26, p5 r27 */
    mul \Z2, \X0
    movw r30, r0
    mul \Z2, \X2
    movw r26, r0
    mul \Z2, \X1
    add r31, r0
    adc r26, r1
    adc r27, r21
    clr r1
.endm

/* The paths of a factor z (named c: "a" or "b", bytes Z0..Z2) whose low byte is 0: z1 != 0
 * (6 products) and z1 = 0 (3); O0..O2 the other factor. */
.macro mul_zero_low p, ma, c, Z0, Z1, Z2, O0, O1, O2
.L\p\()_\c\()z:                 /* z0 = 0 */
    tst \Z1
    breq .L\p\()_\c\()zz
    prod6 \Z0, \Z1, \Z2, \O0, \O1, \O2
    mul_tail \p, \c\()z, \ma, \Z0, r27, r26, r31, 1, r30
.L\p\()_\c\()zz:                /* z0 = z1 = 0 */
    prod3 \Z2, \O0, \O1, \O2
    mul_tail \p, \c\()zz, \ma, r27, r26, r31, r30, 1
.endm

/* The whole fast path: mul_start, then the product by the cheapest way; the operand tested
 * first for zero low bytes is c1 (b for __mulsf3, a - by convention the constant - for
 * ctl_mul_add; bytes X0..X2), then c2 (bytes Y0..Y2). */
.macro mul_body p, ma
    mul_start \p, \ma
    .if \ma
    mul_paths \p, \ma, a, b, A0, A1, A2, B0, B1, B2
    .else
    mul_paths \p, \ma, b, a, B0, B1, B2, A0, A1, A2
    .endif
.endm

.macro mul_paths p, ma, c1, c2, X0, X1, X2, Y0, Y1, Y2
    tst \X0
    breq .L\p\()_\c1\()z
    tst \Y0
    breq .L\p\()_near_\c2\()z
    prod9
    mul_tail \p, g, \ma, r23, r22, r27, r26, 0, r31, r30
    mul_zero_low \p, \ma, \c1, \X0, \X1, \X2, \Y0, \Y1, \Y2
    mul_zero_low \p, \ma, \c2, \Y0, \Y1, \Y2, \X0, \X1, \X2
    mul_sh \p, g, r23, r22, r27, r26
.endm

/* ========================================================================= add, subtract */
    /* out-of-line exits within reach of the fast path's short branches */
.Ladd_near_special:
    rjmp .Ladd_special
.Ladd_near_libc:
    rjmp .Ladd_libc
.Ladd_ret:
    ret

    .global __subsf3
    .type __subsf3, @function
__subsf3:
    subi B3, 0x80               /* a - b = a + (-b) */
    /* fall through */
    .global __addsf3
    .type __addsf3, @function
__addsf3:
    mov r26, A2                 /* r26 = ea - 1, r27 = eb - 1; both in 0..251 on the fast path */
    lsl r26
    mov r26, A3
    rol r26
    subi r26, 1
    cpi r26, 252
    brsh .Ladd_near_special
    mov r27, B2
    lsl r27
    mov r27, B3
    rol r27
    subi r27, 1
    cpi r27, 252
    brsh .Ladd_near_special
    /* |a| >= |b|: x = a; else x = b (addition commutes), each with its own copy of the rest */
    cp A0, B0
    cpc A1, B1
    cpc A2, B2
    cpc r26, r27
    brsh 1f
    rjmp .Ladd_swapped
1:
    add_core add, a
.Lsw_near_libc:
    rjmp .Ladd_libc
.Lsw_ret:
    movw A0, B0                 /* the sum rounds to b */
    movw A2, B2
    ret
.Ladd_swapped:
    add_core sw, b
.Ladd_special:                  /* a or b zero, subnormal, infinite or NaN (registers intact) */
    mov r30, A3
    andi r30, 0x7f
    or r30, A2
    or r30, A1
    or r30, A0
    brne 13f
    mov r30, B3                 /* a = +-0 */
    andi r30, 0x7f
    or r30, B2
    or r30, B1
    or r30, B0
    breq .Ladd_libc             /* both zero: the sign rule */
    mov r30, B2
    lsl r30
    mov r30, B3
    rol r30
    cpi r30, 0xff
    breq .Ladd_libc             /* b infinite or NaN */
    movw A0, B0                 /* 0 + b = b */
    movw A2, B2
    ret
13: mov r30, B3
    andi r30, 0x7f
    or r30, B2
    or r30, B1
    or r30, B0
    brne .Ladd_libc
    mov r30, A2                 /* b = +-0, a != 0 */
    lsl r30
    mov r30, A3
    rol r30
    cpi r30, 0xff
    breq .Ladd_libc
    ret                         /* a + 0 = a */
.Ladd_libc:                     /* avr-libc's __addsf3 */
    clr r27
    clr r26
    call __addsf3x
    jmp __fp_round
    .size __addsf3, . - __addsf3

/* ========================================================================= multiply */
.Lmul_near_special:
    rjmp .Lmul_special
.Lmul_near_az:
    rjmp .Lmul_az
.Lmul_hi:                       /* the 9-bit sum >= 256: e <= 252 needs sum - 256 <= 121 */
    cpi r26, 122
    brsh .Lmul_near_special
    rjmp .Lmul_e

    .global __mulsf3
    .type __mulsf3, @function
__mulsf3:
    mul_body mul, 0
.Lmul_special:                  /* a or b zero, subnormal, infinite or NaN, or over/underflow */
    mov r30, A2                 /* registers intact; 0 * finite = +-0 */
    lsl r30
    mov r30, A3
    rol r30                     /* ea */
    mov r31, B2
    lsl r31
    mov r31, B3
    rol r31                     /* eb */
    cpi r30, 0xff
    breq .Lmul_libc
    cpi r31, 0xff
    breq .Lmul_libc
    mov r26, A3
    andi r26, 0x7f
    or r26, A2
    or r26, A1
    or r26, A0
    breq 7f
    mov r26, B3
    andi r26, 0x7f
    or r26, B2
    or r26, B1
    or r26, B0
    brne .Lmul_libc
7:  eor A3, B3                  /* a zero factor: +-0 */
    andi A3, 0x80
    clr A2
    clr A1
    clr A0
    ret
.Lmul_libc:                     /* avr-libc's __mulsf3 */
    call __mulsf3x
    jmp __fp_round
    .size __mulsf3, . - __mulsf3

/* ========================================================================= multiply-add */
.Lma_near_special:
    rjmp .Lma_special
.Lma_near_bz:
    rjmp .Lma_bz
.Lma_hi:
    cpi r26, 120               /* e <= 250: sum - 256 <= 119 */
    brsh .Lma_near_special
    rjmp .Lma_e

    .global ctl_mul_add
    .type ctl_mul_add, @function
ctl_mul_add:
    mul_body ma, 1
.Lma_special:                   /* a or b special, or the product over/underflows: both in full */
    call __mulsf3
    movw B0, r14
    movw B2, r16
    rjmp __addsf3
.Lma_slow:                      /* c zero or special, or a subtraction that could underflow: */
.Lmp_near_libc:                 /* the product packed, c restored, and __addsf3 in full */
    inc r25
    lsl A2
    lsr A3
    ror A2
    bld A3, 7
    movw B2, r16
    rjmp __addsf3
.Lma_add:                       /* the rounded product: mantissa A2:A0, r25 = e - 1, sign T */
    movw B0, r14                /* b = c */
    movw B2, r16
    mov r27, B2                 /* r27 = ec - 1, 0..251 on the fast path */
    lsl r27
    mov r27, B3
    rol r27
    subi r27, 1
    cpi r27, 252
    brsh .Lma_slow
    ori A2, 0x80                /* leading bits (after a rounding carry A2:A0 = 0 stood for it) */
    ori B2, 0x80
    /* |product| >= |c|: x = the product; else x = c, each with its own copy of the add */
    cp A0, B0
    cpc A1, B1
    cpc A2, B2
    cpc r25, r27
    brsh 1f
    rjmp .Lmc_x
1:
    add_core mp, p
.Lmc_near_libc:
    rjmp .Lma_slow
.Lmc_ret:                       /* the sum rounds to c */
    movw A0, r14
    movw A2, r16
    ret
.Lmc_x:
    add_core mc, c
    .size ctl_mul_add, . - ctl_mul_add

/* ========================================================================= add and subtract */
.Las_special:                   /* a or b zero, subnormal, infinite or NaN, or ex < 26 (a, b */
    push r12                    /* intact): a - b by __subsf3, then a + b by __addsf3 */
    push r13
    push r14
    push r15
    push r16
    push r17
    push r28
    push r29
    movw r12, A0                /* a */
    movw r14, A2
    movw r16, B0                /* b */
    movw r28, B2
    call __subsf3
    movw B0, r16
    movw B2, r28
    movw r16, A0                /* a - b */
    movw r28, A2
    movw A0, r12
    movw A2, r14
    call __addsf3
    movw B0, r16
    movw B2, r28
    pop r29
    pop r28
    pop r17
    pop r16
    pop r15
    pop r14
    pop r13
    pop r12
    ret
.Las_near_special:
.Las_near_libc:
    rjmp .Las_special
.Las_ret:                       /* x = a, b below half an ulp of it: a + b = a - b = a */
    movw B0, A0
    movw B2, A2
    ret

    .global ctl_add_sub
    .type ctl_add_sub, @function
ctl_add_sub:
    mov r26, A2                 /* r26 = ea - 1, r27 = eb - 1; both in 0..251 on the fast path */
    lsl r26
    mov r26, A3
    rol r26
    subi r26, 1
    cpi r26, 252
    brsh .Las_near_special
    mov r27, B2
    lsl r27
    mov r27, B3
    rol r27
    subi r27, 1
    cpi r27, 252
    brsh .Las_near_special
    /* |a| >= |b|: x = a; else x = b, each with its own copy of the rest */
    cp A0, B0
    cpc A1, B1
    cpc A2, B2
    cpc r26, r27
    brsh 1f
    rjmp .Lasw_x
1:
    add_core as, sa
.Lasw_near_libc:
    rjmp .Las_special
.Lasw_ret:                      /* x = b, a below half an ulp of it: a + b = b, a - b = -b */
    movw A0, B0
    movw A2, B2
    subi B3, 0x80
    ret
.Lasw_x:
    add_core asw, sb
    .size ctl_add_sub, . - ctl_add_sub

#endif /* __AVR__ */
