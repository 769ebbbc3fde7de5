/*
 * rt_link.h -- the link layer: validated frames in, numbered frames out.
 *
 * Wire format (firmware/protocol.toml, docs/design.md):
 *     payload = type u8 | seq u16 LE | body | crc u16 LE,  frame = COBS(payload) 0x00
 *     crc = CRC-16/CCITT-FALSE over type | seq | body.
 *
 * Receive: feed every received byte to rt_link_push(), or runs of received bytes to
 * rt_link_push_run() (the same results; what the generated main uses, straight from the
 * serial driver's receive ring: rt_hal_serial_rx_run()). A frame is accepted only after
 * all of these checks, in this order (the first failure drops the frame, bumps one
 * counter and is recorded in link->last_reject):
 *     framing   oversize, truncated COBS block, payload < 5 bytes  -> framing_errors
 *               (and bytes lost by the serial driver: rt_link_input_lost)
 *     crc       CRC mismatch                                       -> crc_errors
 *     type      not in the receive table                           -> rejected
 *     length    body length != the table's body_len                -> rejected
 *     fields    the table's check function (NaN/Inf, range, enum)  -> rejected
 *     seq       RT_MSG_SEQ_CHECK messages: seq must be newer than  -> rejected
 *               the last accepted one ((seq - last) mod 2^16 in [1, 32768));
 *               the first one after init / rt_link_reset_seq() is always newer.
 * The link itself has no message knowledge: the receive table (type, body length,
 * flags, check function) comes from the generated protocol header.
 *
 * Send: rt_link_send() numbers the frame with the link's tx seq (starting at 0,
 * wrapping), appends the CRC and COBS-encodes into link->tx_buf; the caller writes
 * tx_buf[0 .. returned length) to the serial port. The body may be packed in place
 * at rt_link_tx_body(link) to avoid a copy.
 *
 * Counters are u16 and wrap; a reader takes differences modulo 2^16.
 * Memory: sizeof(rt_link) is about 160 bytes on AVR (decoder + tx buffer); no heap.
 */
#ifndef RT_LINK_H
#define RT_LINK_H

#include <stdint.h>
#include "rt_cobs.h"

#ifdef __cplusplus
extern "C" {
#endif

#define RT_LINK_HEADER_LEN 3u   /* type + seq */
#define RT_LINK_CRC_LEN 2u
#define RT_LINK_OVERHEAD (RT_LINK_HEADER_LEN + RT_LINK_CRC_LEN)
#define RT_LINK_MAX_BODY (RT_FRAME_MAX_PAYLOAD - RT_LINK_OVERHEAD)
#define RT_LINK_TX_CAP RT_COBS_MAX_ENCODED(RT_FRAME_MAX_PAYLOAD)
#define RT_SEQ_WINDOW 32768u

/* Why a frame was dropped (rt_link_reject.reason). Same numbers as the Python
 * arssmc.protocol.RejectReason. */
enum {
    RT_REJECT_NONE = 0,
    RT_REJECT_OVERSIZE = 1,     /* framing: payload > RT_FRAME_MAX_PAYLOAD */
    RT_REJECT_TRUNCATED = 2,    /* framing: 0x00 inside a COBS block */
    RT_REJECT_SHORT = 3,        /* framing: payload < 5 bytes; detail = payload length */
    RT_REJECT_CRC = 4,          /* crc mismatch */
    RT_REJECT_UNKNOWN_TYPE = 5, /* type not in the receive table */
    RT_REJECT_BAD_LENGTH = 6,   /* detail = body length received */
    RT_REJECT_STALE_SEQ = 7,    /* seq equal to or older than the last accepted */
    RT_REJECT_NOT_FINITE = 8,   /* NaN/Inf; detail = body byte offset of the value */
    RT_REJECT_RANGE = 9,        /* out of range / not an enum member; detail = offset */
    RT_REJECT_LOST = 10,        /* framing: the serial driver lost received bytes here
                                 * (rt_link_input_lost: ring overflow, overrun, frame error) */
    RT_REJECT_IMPLAUSIBLE = 11  /* counted in rejected by the application, not the link: a
                                 * pose farther from the last one than the robot can move */
};

/* rt_link_push() results */
enum {
    RT_LINK_IDLE = 0,     /* nothing completed */
    RT_LINK_ACCEPTED = 1, /* *out holds a valid frame */
    RT_LINK_DROPPED = 2   /* a frame was dropped; see link->last_reject */
};

/* Receive-table flag: the message is subject to the seq freshness check. */
#define RT_MSG_SEQ_CHECK 0x01u

/* Field check of one message body (exactly body_len bytes). Returns RT_REJECT_NONE,
 * or RT_REJECT_NOT_FINITE / RT_REJECT_RANGE with *detail = the offending value's byte
 * offset in the body. Generated per message in protocol_messages.h. */
typedef uint8_t (*rt_msg_check_fn)(const uint8_t *body, uint8_t *detail);

typedef struct {
    uint8_t type;          /* message type id */
    uint8_t body_len;      /* exact body length */
    uint8_t flags;         /* RT_MSG_SEQ_CHECK */
    rt_msg_check_fn check; /* NULL: no field checks */
} rt_msg_desc;

typedef struct {
    uint16_t crc_errors;
    uint16_t framing_errors;
    uint16_t rejected;
    uint16_t accepted;
} rt_link_counters;

typedef struct {
    uint8_t reason; /* RT_REJECT_* */
    uint8_t type;   /* 0 for framing and crc errors */
    uint16_t seq;   /* 0 for framing and crc errors */
    uint8_t detail; /* see RT_REJECT_* */
} rt_link_reject;

typedef struct {
    uint8_t type;
    uint16_t seq;
    const uint8_t *body; /* valid until the next rt_link_push() / _push_run() */
    uint8_t body_len;
} rt_link_frame;

typedef struct {
    const rt_msg_desc *rx; /* receive table */
    uint8_t rx_count;
    uint8_t have_seq;      /* a seq-checked message was accepted since init/reset */
    uint16_t last_seq;     /* its seq */
    uint16_t tx_seq;       /* seq of the next frame sent */
    rt_link_counters counters;
    rt_link_reject last_reject;
    rt_frame_decoder dec;  /* after the small fields (short AVR addressing) */
    uint8_t tx_buf[RT_LINK_TX_CAP];
} rt_link;

/* Initialise with a receive table of rx_count entries (kept by pointer: static). */
void rt_link_init(rt_link *link, const rt_msg_desc *rx, uint8_t rx_count);

/* Feed one received byte. RT_LINK_ACCEPTED fills *out; RT_LINK_DROPPED means a frame
 * was dropped (counted, link->last_reject says why); RT_LINK_IDLE otherwise. */
uint8_t rt_link_push(rt_link *link, uint8_t byte, rt_link_frame *out);

/* Feed up to n bytes of data (n may be 0) up to the first frame event: returns RT_LINK_IDLE
 * having taken all n, or the first RT_LINK_ACCEPTED / RT_LINK_DROPPED (as rt_link_push would
 * have returned for the byte that completed or broke the frame) with the bytes after it left
 * for the next call. *used = bytes taken, the event's byte included. The same as calling
 * rt_link_push for data[0 .. *used); data bytes are copied in one tight loop. */
uint8_t rt_link_push_run(rt_link *link, const uint8_t *data, uint8_t n, uint8_t *used,
                         rt_link_frame *out);

/* The serial driver lost received bytes at this point of the stream (rt_hal_serial_read()
 * returned RT_HAL_SERIAL_LOST): the frame in progress, or the next one if the loss fell
 * between frames, is dropped up to its delimiter, counted once in framing_errors with
 * reason RT_REJECT_LOST. Returns RT_LINK_DROPPED. */
uint8_t rt_link_input_lost(rt_link *link);

/* The checks above (from "framing: short" on) applied to one decoded payload; used by
 * rt_link_push and exposed for tests. Counts like rt_link_push. */
uint8_t rt_link_accept_payload(rt_link *link, const uint8_t *payload, uint8_t len,
                               rt_link_frame *out);

/* Forget the seq history: the next seq-checked frame is accepted whatever its seq.
 * Call on START and RESET_STATE so a restarted host (seq back at 0) is heard. */
void rt_link_reset_seq(rt_link *link);

/* 1 when seq is newer than last: (seq - last) mod 2^16 in [1, RT_SEQ_WINDOW). */
uint8_t rt_seq_newer(uint16_t seq, uint16_t last);

/* Field-check helper for generated check functions: the little-endian binary32 at p
 * (any alignment) gives RT_REJECT_NOT_FINITE for NaN/Inf, RT_REJECT_RANGE outside
 * [lo, hi] (inclusive), else RT_REJECT_NONE. */
uint8_t rt_check_f32(const uint8_t *p, float lo, float hi);

/* The same check without float arithmetic (what the generated check functions use: about
 * 30 cycles on the AVR instead of about 150 for two soft-float compares). lo_key/hi_key are
 * the order keys of the bounds (positive x: bits | 0x80000000, negative: ~bits; a zero lower
 * bound as -0.0, a zero upper bound as +0.0), computed by the generator
 * (protocol_codegen.f32_order_key); the result equals rt_check_f32(p, lo, hi). Defined here,
 * inline. */
static inline __attribute__((always_inline)) uint8_t rt_check_f32_key(const uint8_t *p, uint32_t lo_key,
                                                                       uint32_t hi_key)
{
    /* always inline (-Os made it a call): with the generator's constant keys a field costs
     * about 25 cycles on the AVR, not about 80 for a call that saves three registers */
    const uint8_t b3 = p[3];
    const uint8_t b2 = p[2];
    if ((uint8_t)(b3 | 0x80u) == 0xFFu && (b2 & 0x80u) != 0) {
        return RT_REJECT_NOT_FINITE; /* exponent all ones: Inf or NaN */
    }
    const uint32_t bits = ((uint32_t)b3 << 24) | ((uint32_t)b2 << 16) | ((uint32_t)p[1] << 8) | p[0];
    const uint32_t key = (b3 & 0x80u) ? ~bits : (bits | 0x80000000UL);
    if (key < lo_key || key > hi_key) {
        return RT_REJECT_RANGE;
    }
    return RT_REJECT_NONE;
}

/* Where rt_link_send() expects the body: pack it here to avoid a copy
 * (RT_LINK_MAX_BODY bytes available). */
uint8_t *rt_link_tx_body(rt_link *link);

/* Frame a message into link->tx_buf and advance tx_seq. body may be rt_link_tx_body()
 * or any other buffer (copied). Returns the frame length (body_len + 7 bytes for
 * bodies below 248 bytes), or 0 if body_len > RT_LINK_MAX_BODY (nothing sent, tx_seq
 * unchanged). */
uint8_t rt_link_send(rt_link *link, uint8_t type, const uint8_t *body, uint8_t body_len);

/* The same framing in a caller's buffer (a transmit ring's free run, say: no copy after):
 * the body already at frame + RT_LINK_BODY_OFFSET, frame holding RT_LINK_WIRE_LEN(body_len)
 * bytes. Numbers the frame with tx_seq and advances it; returns RT_LINK_WIRE_LEN(body_len),
 * or 0 if body_len > RT_LINK_MAX_BODY (frame untouched, tx_seq unchanged). */
#define RT_LINK_BODY_OFFSET (1u + RT_LINK_HEADER_LEN) /* COBS code byte + type + seq */
#define RT_LINK_WIRE_LEN(body_len) ((body_len) + RT_LINK_OVERHEAD + 2u)
uint8_t rt_link_frame_in_place(rt_link *link, uint8_t *frame, uint8_t type, uint8_t body_len);

#ifdef __cplusplus
}
#endif

#endif /* RT_LINK_H */
