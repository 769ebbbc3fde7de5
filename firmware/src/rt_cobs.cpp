/* rt_cobs.cpp -- streaming COBS decoder and encoder, see rt_cobs.h. */
#include "rt_cobs.h"

void rt_frame_decoder_init(rt_frame_decoder *dec)
{
    dec->len = 0;
    dec->remaining = 0;
    dec->zero_pending = 0;
    dec->discard = 0;
    dec->fresh = 1;
}

static uint8_t decoder_overflow(rt_frame_decoder *dec)
{
    dec->discard = 1;
    dec->remaining = 0; /* keeps "remaining != 0: inside a block of a frame being decoded" */
    return RT_FRAME_ERR_OVERSIZE;
}

/* One byte that is not a data byte inside a block: a delimiter, a code byte, or a byte of a
 * frame being discarded (the previous contract of rt_frame_decoder_push, byte by byte). */
static uint8_t decoder_step(rt_frame_decoder *dec, uint8_t byte)
{
    if (byte == 0) {
        uint8_t status;
        if (dec->discard) {
            status = RT_FRAME_NONE; /* the error was reported when it happened */
        } else if (dec->fresh) {
            status = RT_FRAME_NONE; /* empty frame: idle fill */
        } else if (dec->remaining != 0) {
            status = RT_FRAME_ERR_TRUNCATED;
        } else {
            status = RT_FRAME_READY; /* the last block's implied zero is not data */
        }
        dec->discard = 0;
        dec->fresh = 1;
        dec->remaining = 0;
        dec->zero_pending = 0;
        return status;
    }
    if (dec->discard) {
        return RT_FRAME_NONE;
    }
    if (dec->remaining != 0) { /* a data byte (only reached when the block's room ran out) */
        if (dec->len >= RT_FRAME_MAX_PAYLOAD) {
            return decoder_overflow(dec);
        }
        dec->buf[dec->len++] = byte;
        dec->remaining--;
        return RT_FRAME_NONE;
    }
    if (dec->fresh) {
        dec->fresh = 0;
        dec->len = 0;
    }
    /* a code byte, first of a block, announcing byte - 1 data bytes */
    if (dec->zero_pending) {
        if (dec->len >= RT_FRAME_MAX_PAYLOAD) {
            return decoder_overflow(dec);
        }
        dec->buf[dec->len++] = 0;
    }
    dec->remaining = (uint8_t)(byte - 1u);
    dec->zero_pending = (uint8_t)(byte != 0xFFu);
    return RT_FRAME_NONE;
}

uint8_t rt_frame_decoder_push_run(rt_frame_decoder *dec, const uint8_t *src, uint8_t n,
                                  uint8_t *used)
{
    const uint8_t *p = src;
    const uint8_t *const end = src + n;
    while (p != end) {
        uint8_t rem = dec->remaining;
        if (rem != 0) {
            /* inside a block: copy data bytes while the block, the input and the buffer's
             * room last, stopping at a 0x00 (a cut frame: decoder_step reports it) */
            const uint8_t len = dec->len;
            uint8_t k = (uint8_t)(end - p);
            if (k > rem) {
                k = rem;
            }
            const uint8_t room = (uint8_t)(RT_FRAME_MAX_PAYLOAD - len); /* len <= max */
            if (k > room) {
                k = room;
            }
            uint8_t *dst = dec->buf + len;
#if defined(__AVR__)
            /* 9 cycles a byte: ld, tst, breq, st, dec, brne (a 0x00 found: step X back to it) */
            if (k != 0) {
                uint8_t b;
                __asm__ volatile(
                    "1:\n\t"
                    "ld %[b], X+\n\t"
                    "tst %[b]\n\t"
                    "breq 2f\n\t"
                    "st Z+, %[b]\n\t"
                    "dec %[k]\n\t"
                    "brne 1b\n\t"
                    "rjmp 3f\n\t"
                    "2:\n\t"
                    "sbiw r26, 1\n\t"
                    "3:\n\t"
                    : [b] "=&r"(b), [k] "+r"(k), "+x"(p), "+z"(dst)
                    :
                    : "memory");
            }
#else
            const uint8_t *const stop = p + k;
            while (p != stop && *p != 0) {
                *dst++ = *p++;
            }
#endif
            const uint8_t copied = (uint8_t)(dst - (dec->buf + len));
            dec->len = (uint8_t)(len + copied);
            dec->remaining = (uint8_t)(rem - copied);
            if (p == end) {
                break;
            }
            /* stopped at a 0x00, at the block's end (a code byte follows) or with the buffer
             * full (a data byte follows: overflow): decoder_step takes that byte */
        } else if (dec->discard) {
            /* dropping a bad frame: skip to its delimiter */
            while (p != end && *p != 0) {
                ++p;
            }
            if (p == end) {
                break;
            }
        }
        const uint8_t status = decoder_step(dec, *p++);
        if (status != RT_FRAME_NONE) {
            *used = (uint8_t)(p - src);
            return status;
        }
    }
    *used = n;
    return RT_FRAME_NONE;
}

uint8_t rt_frame_decoder_push(rt_frame_decoder *dec, uint8_t byte)
{
    uint8_t used;
    return rt_frame_decoder_push_run(dec, &byte, 1u, &used);
}

uint8_t rt_cobs_encode(const uint8_t *src, uint8_t len, uint8_t *dst, uint8_t dst_cap)
{
    const uint16_t need = (uint16_t)(len + len / 254u + 2u);
    if (need > dst_cap) {
        return 0;
    }
    /* pointers, not indices: about 14 cycles a byte on the AVR. In place (src == dst + 1),
     * out never passes the next byte to read. */
    const uint8_t *const end = src + len;
    uint8_t *code_p = dst; /* where the current block's code byte goes */
    uint8_t *out = dst + 1;
    uint8_t code = 1;      /* 1 + data bytes in the current block */
    while (src != end) {
        const uint8_t b = *src++;
        if (b != 0) {
            *out++ = b;
            if (++code != 0xFFu || src == end) {
                continue;
            }
            /* 254 data bytes: the block is full, the next starts without a zero */
        }
        *code_p = code;
        code_p = out++;
        code = 1;
    }
    *code_p = code;
    *out++ = 0;
    return (uint8_t)(out - dst);
}
