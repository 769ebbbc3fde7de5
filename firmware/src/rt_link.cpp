/* rt_link.cpp -- frame validation, counters and framed sending, see rt_link.h. */
#include "rt_link.h"

#include <stdint.h>
#include <string.h>

#include "rt_crc16.h"

void rt_link_init(rt_link *link, const rt_msg_desc *rx, uint8_t rx_count)
{
    memset(link, 0, sizeof(*link));
    rt_frame_decoder_init(&link->dec);
    link->rx = rx;
    link->rx_count = rx_count;
}

void rt_link_reset_seq(rt_link *link)
{
    link->have_seq = 0;
}

uint8_t rt_seq_newer(uint16_t seq, uint16_t last)
{
    const uint16_t diff = (uint16_t)(seq - last);
    return (uint8_t)(diff != 0u && diff < RT_SEQ_WINDOW);
}

uint8_t rt_check_f32(const uint8_t *p, float lo, float hi)
{
    uint32_t bits;
    memcpy(&bits, p, sizeof(bits));
    if ((bits & 0x7F800000UL) == 0x7F800000UL) {
        return RT_REJECT_NOT_FINITE; /* exponent all ones: Inf or NaN */
    }
    float v;
    memcpy(&v, p, sizeof(v));
    if (!(v >= lo && v <= hi)) {
        return RT_REJECT_RANGE;
    }
    return RT_REJECT_NONE;
}

static uint8_t drop(rt_link *link, uint8_t reason, uint8_t type, uint16_t seq, uint8_t detail)
{
    if (reason <= RT_REJECT_SHORT || reason == RT_REJECT_LOST) {
        link->counters.framing_errors++;
    } else if (reason == RT_REJECT_CRC) {
        link->counters.crc_errors++;
    } else {
        link->counters.rejected++;
    }
    link->last_reject.reason = reason;
    link->last_reject.type = type;
    link->last_reject.seq = seq;
    link->last_reject.detail = detail;
    return RT_LINK_DROPPED;
}

static uint16_t read_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

uint8_t rt_link_accept_payload(rt_link *link, const uint8_t *payload, uint8_t len,
                               rt_link_frame *out)
{
    if (len > RT_FRAME_MAX_PAYLOAD) {
        return drop(link, RT_REJECT_OVERSIZE, 0, 0, 0);
    }
    if (len < RT_LINK_OVERHEAD) {
        return drop(link, RT_REJECT_SHORT, 0, 0, len);
    }
    const uint8_t data_len = (uint8_t)(len - RT_LINK_CRC_LEN);
    if (rt_crc16(payload, data_len) != read_u16(payload + data_len)) {
        return drop(link, RT_REJECT_CRC, 0, 0, 0);
    }
    const uint8_t type = payload[0];
    const uint16_t seq = read_u16(payload + 1);
    const uint8_t body_len = (uint8_t)(data_len - RT_LINK_HEADER_LEN);
    const uint8_t *body = payload + RT_LINK_HEADER_LEN;

    const rt_msg_desc *desc = 0;
    for (uint8_t i = 0; i < link->rx_count; ++i) {
        if (link->rx[i].type == type) {
            desc = &link->rx[i];
            break;
        }
    }
    if (desc == 0) {
        return drop(link, RT_REJECT_UNKNOWN_TYPE, type, seq, 0);
    }
    if (body_len != desc->body_len) {
        return drop(link, RT_REJECT_BAD_LENGTH, type, seq, body_len);
    }
    if (desc->check != 0) {
        uint8_t detail = 0;
        const uint8_t reason = desc->check(body, &detail);
        if (reason != RT_REJECT_NONE) {
            return drop(link, reason, type, seq, detail);
        }
    }
    if (desc->flags & RT_MSG_SEQ_CHECK) {
        if (link->have_seq && !rt_seq_newer(seq, link->last_seq)) {
            return drop(link, RT_REJECT_STALE_SEQ, type, seq, 0);
        }
        link->have_seq = 1;
        link->last_seq = seq;
    }
    link->counters.accepted++;
    out->type = type;
    out->seq = seq;
    out->body = body;
    out->body_len = body_len;
    return RT_LINK_ACCEPTED;
}

uint8_t rt_link_push_run(rt_link *link, const uint8_t *data, uint8_t n, uint8_t *used,
                         rt_link_frame *out)
{
    switch (rt_frame_decoder_push_run(&link->dec, data, n, used)) {
    case RT_FRAME_READY:
        return rt_link_accept_payload(link, link->dec.buf, link->dec.len, out);
    case RT_FRAME_ERR_OVERSIZE:
        return drop(link, RT_REJECT_OVERSIZE, 0, 0, 0);
    case RT_FRAME_ERR_TRUNCATED:
        return drop(link, RT_REJECT_TRUNCATED, 0, 0, 0);
    default:
        return RT_LINK_IDLE;
    }
}

uint8_t rt_link_push(rt_link *link, uint8_t byte, rt_link_frame *out)
{
    uint8_t used;
    return rt_link_push_run(link, &byte, 1u, &used, out);
}

uint8_t rt_link_input_lost(rt_link *link)
{
    /* discard up to the next delimiter; the decoder's own errors are reported once each,
     * so a frame already being discarded (an earlier error) is not counted again */
    const uint8_t already = link->dec.discard;
    link->dec.discard = 1;
    link->dec.fresh = 0;
    link->dec.remaining = 0; /* the decoder's invariant: no block open while discarding */
    if (already) {
        return RT_LINK_IDLE;
    }
    return drop(link, RT_REJECT_LOST, 0, 0, 0);
}

uint8_t *rt_link_tx_body(rt_link *link)
{
    return link->tx_buf + 1u + RT_LINK_HEADER_LEN;
}

/*
 * Framing in place. The payload sits at tx_buf[1 .. n] (n = data_len + 2, the CRC last) and
 * COBS-encodes into tx_buf[0 .. n + 1]: with the source one byte after the destination, a
 * non-zero byte keeps its place, each zero byte becomes the code byte of the block after it,
 * and the code of the block before it (its distance from that block's code byte) goes where
 * that code byte is; tx_buf[0] is the first code byte, tx_buf[n + 1] the 0x00 delimiter.
 * Payloads are at most RT_FRAME_MAX_PAYLOAD (< 254) bytes: a block never fills (no 0xFF code).
 * On the AVR the CRC and the zero scan of type|seq|body are one assembler loop (18 cycles a
 * non-zero byte, against 17 for the CRC alone plus about 19 for rt_cobs_encode).
 */
typedef char rt_link_frame_below_254[(RT_FRAME_MAX_PAYLOAD < 254u) ? 1 : -1];

/* Code byte at tx_buf[code_pos] for a zero found at position p (code_pos < p). */
static uint8_t close_block(uint8_t *tx_buf, uint8_t code_pos, uint8_t p)
{
    tx_buf[code_pos] = (uint8_t)(p - code_pos);
    return p;
}

uint8_t rt_link_send(rt_link *link, uint8_t type, const uint8_t *body, uint8_t body_len)
{
    if (body_len > RT_LINK_MAX_BODY) {
        return 0;
    }
    uint8_t *dst_body = link->tx_buf + RT_LINK_BODY_OFFSET;
    if (body != dst_body && body_len != 0) {
        memmove(dst_body, body, body_len);
    }
    return rt_link_frame_in_place(link, link->tx_buf, type, body_len);
}

uint8_t rt_link_frame_in_place(rt_link *link, uint8_t *const tx, uint8_t type, uint8_t body_len)
{
    if (body_len > RT_LINK_MAX_BODY) {
        return 0;
    }
    uint8_t *payload = tx + 1;
    payload[0] = type;
    payload[1] = (uint8_t)(link->tx_seq & 0xFFu);
    payload[2] = (uint8_t)(link->tx_seq >> 8);
    const uint8_t data_len = (uint8_t)(RT_LINK_HEADER_LEN + body_len);
    uint8_t code_pos = 0; /* position of the open block's code byte */
    uint16_t crc;
#if defined(__AVR__)
    {
        /* X walks tx[1 .. data_len]; hi:lo is the CRC register; a zero byte closes a block
         * (rare: handled out of line); n counts down. */
        uint8_t hi = (uint8_t)(RT_CRC16_INIT >> 8);
        uint8_t lo = (uint8_t)(RT_CRC16_INIT & 0xFFu);
        uint8_t n = data_len; /* >= 3 */
        uint8_t b;
        const uint8_t *x = payload;
        __asm__ volatile(
            "1:\n\t"
            "ld %[b], X+\n\t"
            "mov r30, %[b]\n\t"
            "eor r30, %[hi]\n\t"
            "ldi r31, hi8(%[tab])\n\t"
            "lpm %[hi], Z\n\t"
            "eor %[hi], %[lo]\n\t"
            "inc r31\n\t"
            "lpm %[lo], Z\n\t"
            "tst %[b]\n\t"
            "breq 3f\n\t"
            "2:\n\t"
            "dec %[n]\n\t"
            "brne 1b\n\t"
            "rjmp 4f\n\t"
            /* zero at position p = X - 1 - tx: tx[code_pos] = p - code_pos; code_pos = p */
            "3:\n\t"
            "mov %[b], r26\n\t"
            "sub %[b], %[txlo]\n\t"
            "dec %[b]\n\t"                  /* b = p (low-byte arithmetic: frames < 256 B) */
            "movw r30, %[tx]\n\t"
            "add r30, %[cp]\n\t"
            "adc r31, __zero_reg__\n\t"
            "sub %[cp], %[b]\n\t"
            "neg %[cp]\n\t"                 /* cp = p - cp */
            "st Z, %[cp]\n\t"
            "mov %[cp], %[b]\n\t"
            "rjmp 2b\n\t"
            "4:\n\t"
            : [hi] "+r"(hi), [lo] "+r"(lo), [n] "+r"(n), [b] "=&r"(b), [cp] "+r"(code_pos),
              "+x"(x)
            : [tab] "i"(rt_crc16_table), [tx] "r"(tx), [txlo] "r"((uint8_t)(uintptr_t)tx)
            : "r30", "r31", "memory");
        crc = (uint16_t)(((uint16_t)hi << 8) | lo);
    }
#else
    crc = rt_crc16(payload, data_len);
    for (uint8_t p = 1; p <= data_len; ++p) {
        if (tx[p] == 0) {
            code_pos = close_block(tx, code_pos, p);
        }
    }
#endif
    const uint8_t n = (uint8_t)(data_len + RT_LINK_CRC_LEN); /* payload length */
    tx[n - 1u] = (uint8_t)(crc & 0xFFu);
    tx[n] = (uint8_t)(crc >> 8);
    if (tx[n - 1u] == 0) {
        code_pos = close_block(tx, code_pos, (uint8_t)(n - 1u));
    }
    if (tx[n] == 0) {
        code_pos = close_block(tx, code_pos, n);
    }
    (void)close_block(tx, code_pos, (uint8_t)(n + 1u)); /* the last block ends at the delimiter */
    tx[n + 1u] = 0;
    link->tx_seq++;
    return (uint8_t)(n + 2u);
}
