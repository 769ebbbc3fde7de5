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

uint8_t rt_frame_decoder_push(rt_frame_decoder *dec, uint8_t byte)
{
    /* Most bytes are data inside a block: remaining != 0 only then (never while fresh or
     * discarding), so that case needs no other test. */
    if (byte != 0 && dec->remaining != 0) {
        if (dec->len >= RT_FRAME_MAX_PAYLOAD) {
            return decoder_overflow(dec);
        }
        dec->buf[dec->len++] = byte;
        dec->remaining--;
        return RT_FRAME_NONE;
    }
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
    if (dec->fresh) {
        dec->fresh = 0;
        dec->len = 0;
    }
    /* remaining == 0 here: a code byte, first of a block, announcing byte - 1 data bytes */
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
