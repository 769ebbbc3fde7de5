/* rt_link.cpp -- frame validation, counters and framed sending, see rt_link.h. */
#include "rt_link.h"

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

uint8_t rt_check_f32_key(const uint8_t *p, uint32_t lo_key, uint32_t hi_key)
{
    uint32_t bits;
    memcpy(&bits, p, sizeof(bits));
    if ((bits & 0x7F800000UL) == 0x7F800000UL) {
        return RT_REJECT_NOT_FINITE;
    }
    const uint32_t key = (bits & 0x80000000UL) ? ~bits : (bits | 0x80000000UL);
    if (key < lo_key || key > hi_key) {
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

uint8_t rt_link_push(rt_link *link, uint8_t byte, rt_link_frame *out)
{
    switch (rt_frame_decoder_push(&link->dec, byte)) {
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

uint8_t rt_link_input_lost(rt_link *link)
{
    /* discard up to the next delimiter; the decoder's own errors are reported once each,
     * so a frame already being discarded (an earlier error) is not counted again */
    const uint8_t already = link->dec.discard;
    link->dec.discard = 1;
    link->dec.fresh = 0;
    if (already) {
        return RT_LINK_IDLE;
    }
    return drop(link, RT_REJECT_LOST, 0, 0, 0);
}

uint8_t *rt_link_tx_body(rt_link *link)
{
    return link->tx_buf + 1u + RT_LINK_HEADER_LEN;
}

uint8_t rt_link_send(rt_link *link, uint8_t type, const uint8_t *body, uint8_t body_len)
{
    if (body_len > RT_LINK_MAX_BODY) {
        return 0;
    }
    /* payload is assembled at tx_buf + 1 and COBS-encoded in place into tx_buf */
    uint8_t *payload = link->tx_buf + 1;
    uint8_t *dst_body = payload + RT_LINK_HEADER_LEN;
    if (body != dst_body && body_len != 0) {
        memmove(dst_body, body, body_len);
    }
    payload[0] = type;
    payload[1] = (uint8_t)(link->tx_seq & 0xFFu);
    payload[2] = (uint8_t)(link->tx_seq >> 8);
    const uint8_t data_len = (uint8_t)(RT_LINK_HEADER_LEN + body_len);
    const uint16_t crc = rt_crc16(payload, data_len);
    payload[data_len] = (uint8_t)(crc & 0xFFu);
    payload[data_len + 1u] = (uint8_t)(crc >> 8);
    const uint8_t n = rt_cobs_encode(payload, (uint8_t)(data_len + RT_LINK_CRC_LEN),
                                     link->tx_buf, (uint8_t)sizeof(link->tx_buf));
    if (n != 0) {
        link->tx_seq++;
    }
    return n;
}
