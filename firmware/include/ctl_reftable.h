/*
 * ctl_reftable.h -- the record of the compiled reference table and where it lives.
 *
 * The generator (arssmc_codegen.reftable, which fixes the format: RECORD_BYTES, PIECES_PER_CHUNK)
 * writes every trajectory as one table of these records in the generated src/reference.h, which
 * includes this header before its table and ctl_reftable_eval.h, the evaluator, after it. Part
 * of the control core's translation unit (control_core.cpp includes reference.h), not of the
 * link runtime: not in arssmc_rt.h.
 *
 * On the AVR the table is in flash, in the text section after the near PROGMEM data (which stays
 * below 64 KB for LPM), so it may pass 64 KB: a piece's address is a 32-bit byte address read
 * with ELPM. Each C array of the table holds at most CTL_REF_PIECES_PER_CHUNK records (an AVR
 * object is below 32 KB). On the host the table is ordinary const data and an address a pointer.
 */
#ifndef CTL_REFTABLE_H
#define CTL_REFTABLE_H

#include <stdint.h>

/* One piece: its first time index, its normalization and per axis (x, y, phi) and output (pos:
 * degree 5, vel: 4, acc: 3) an exponent and the integer coefficients (194 bytes, no padding). */
typedef struct __attribute__((packed)) {
    uint32_t first;  /* first time-index high word of the piece */
    uint8_t shift;   /* X = (index - (first, 0)) >> shift */
    uint8_t q[9];    /* per axis pos, vel, acc: the value is R 2^-q */
    int32_t c[3][15]; /* per axis: pos c0..c5, vel c0..c4, acc c0..c3 */
} ctl_ref_piece;

#if defined(__AVR__)
#include <avr/pgmspace.h>
/* the attribute of the table's arrays: in the text section after the near PROGMEM data */
#define CTL_REF_TABLE __attribute__((section(".lowtext.arssmc_reference"), used))
typedef uint32_t ctl_far; /* byte address in flash */
#else
#define CTL_REF_TABLE
typedef const uint8_t *ctl_far;
#endif

#endif /* CTL_REFTABLE_H */
