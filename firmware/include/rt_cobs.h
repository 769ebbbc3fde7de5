/*
 * rt_cobs.h -- COBS framing: a streaming decoder fed one byte at a time and an encoder.
 *
 * A frame on the wire is COBS(payload) followed by one 0x00 delimiter; COBS guarantees
 * the encoded bytes contain no 0x00, so a receiver can always find the next frame
 * boundary. Payloads are at most RT_FRAME_MAX_PAYLOAD bytes (the decoder's buffer).
 *
 * Decoder contract (rt_frame_decoder_push, one byte; rt_frame_decoder_push_run, a run of
 * bytes up to the first event -- the same decoder, byte for byte the same results):
 *   - returns RT_FRAME_NONE for every byte that does not complete or break a frame;
 *   - on the delimiter of a well-formed frame returns RT_FRAME_READY: the payload is
 *     dec->buf[0 .. dec->len) and stays valid until the next push;
 *   - RT_FRAME_ERR_TRUNCATED: the delimiter arrived inside a COBS block (a cut or
 *     corrupted frame); RT_FRAME_ERR_OVERSIZE: the payload grew past
 *     RT_FRAME_MAX_PAYLOAD (reported at once, the rest of that frame is dropped
 *     silently up to its delimiter). Each bad frame yields exactly one error.
 *   - empty frames (0x00 0x00, idle fill) are ignored: RT_FRAME_NONE.
 *   - after any error it resynchronises at the next 0x00; garbage before the first
 *     delimiter decodes as a (bad) frame that the CRC check of rt_link rejects.
 * Memory: sizeof(rt_frame_decoder) = RT_FRAME_MAX_PAYLOAD + 5 bytes, no heap.
 */
#ifndef RT_COBS_H
#define RT_COBS_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Largest payload (type + seq + body + crc) the decoder holds. protocol.toml's
 * max_payload must not exceed it (the generated header checks). */
#define RT_FRAME_MAX_PAYLOAD 64u

/* Encoded size of an n-byte payload including the 0x00 delimiter (worst case). */
#define RT_COBS_MAX_ENCODED(n) ((n) + (n) / 254u + 2u)

enum {
    RT_FRAME_NONE = 0,          /* byte consumed, nothing to report */
    RT_FRAME_READY = 1,         /* dec->buf[0..dec->len) holds a payload */
    RT_FRAME_ERR_OVERSIZE = 2,  /* payload longer than RT_FRAME_MAX_PAYLOAD */
    RT_FRAME_ERR_TRUNCATED = 3  /* delimiter inside a COBS block */
};

typedef struct {
    /* the state bytes come first: on AVR they stay within reach of ldd/std offsets */
    uint8_t len;                       /* bytes in buf */
    uint8_t remaining;                 /* data bytes left in the block; 0: next is a code */
    uint8_t zero_pending;              /* the block ends in an implied 0x00 (code < 0xFF) */
    uint8_t discard;                   /* dropping bytes up to the next delimiter */
    uint8_t fresh;                     /* the next non-zero byte starts a new frame */
    uint8_t buf[RT_FRAME_MAX_PAYLOAD]; /* decoded payload */
} rt_frame_decoder;

/* Reset to "between frames". */
void rt_frame_decoder_init(rt_frame_decoder *dec);

/* Feed one received byte; returns one of RT_FRAME_*. */
uint8_t rt_frame_decoder_push(rt_frame_decoder *dec, uint8_t byte);

/* Feed up to n bytes from src (n may be 0): stops after the first byte whose push would not
 * return RT_FRAME_NONE and returns that result, else returns RT_FRAME_NONE having taken all
 * n. *used = the bytes taken (the event's byte included). The same as pushing src[0 .. *used)
 * one by one, but the data bytes of a block are copied in one tight loop (9 cycles a byte on
 * the AVR); code bytes and delimiters take the byte-wise path. */
uint8_t rt_frame_decoder_push_run(rt_frame_decoder *dec, const uint8_t *src, uint8_t n,
                                  uint8_t *used);

/*
 * COBS-encode len bytes from src into dst and append the 0x00 delimiter.
 * Returns the number of bytes written (len + len / 254 + 2 at most), or 0 when
 * dst_cap is smaller than RT_COBS_MAX_ENCODED(len) (nothing is written then).
 * In-place framing is allowed: src may equal dst + 1 when len <= 253 (every byte
 * is read before its position is overwritten); otherwise the buffers must not overlap.
 */
uint8_t rt_cobs_encode(const uint8_t *src, uint8_t len, uint8_t *dst, uint8_t dst_cap);

#ifdef __cplusplus
}
#endif

#endif /* RT_COBS_H */
