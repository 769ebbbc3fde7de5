/*
 * avr_selftest.cpp -- the runtime's link layer on the ATmega2560 itself (simavr).
 *
 * Built by tests/test_runtime_host.py (marker emulator) with avr-g++ -mmcu=atmega2560 -Os
 * -Wall -Wextra -Werror, the generated protocol_messages.h and a test-generated
 * avr_selftest_stream.h that defines
 *     const uint8_t kStream[] PROGMEM;  const uint16_t kStreamLen;   (a fuzz stream)
 *     TELEMETRY field values kTel* for one rt_link_send() check, and kTxSpec/kTxCount:
 *     raw bodies to frame.
 * Runs under `simavr -m atmega2560 -f 16000000` (link with avr_selftest_mcu.c); output
 * goes through the simavr console register (GPIOR1; simavr prints each line as
 * "O:<line>"), in link_driver's format:
 *     A <frame#> <type> <seq> <payload hex>
 *     R <frame#> <reason> <type> <seq> <detail>
 *     C crc=<n> framing=<n> rejected=<n> accepted=<n>
 *     S <telemetry frame hex>
 *     F <frame hex>   (rt_link_send of each kTxSpec entry: type, seq LE, len, body)
 *     T bytes=<n> push_cycles=<n> max_frame_cycles=<n> send_cycles=<n> pose_frames=<n>
 *       pose_cycles_mean=<n> pose_cycles_max=<n>
 *   The stream goes to rt_link_push_run() as the generated main feeds it: runs that end at
 *   a 0x00 (at most 128 bytes, copied from flash to RAM outside the timing), each run until
 *   it is all taken. push_cycles: all those calls; frame cycles: the calls for a frame's bytes,
 *   from the byte after the previous 0x00 to the frame's event (one call for a frame that
 *   fits a run; an oversize frame is reported at the byte that overflows). send_cycles:
 *   TELEMETRY pack + rt_link_send.
 * Cycle counts come from Timer1 at clk/1 (exact on simavr). Ends with cli + sleep, which
 * simavr takes as "quit".
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>

#include "arssmc_rt.h"
#include "protocol_messages.h"
#include "avr_selftest_stream.h"

/* The simavr .mmcu section (MCU, clock, console register) is in avr_selftest_mcu.c. */

namespace {

rt_link link;

void out_c(char c)
{
    GPIOR1 = (uint8_t)c;
}

void out_s(const char *s)
{
    while (*s) {
        out_c(*s++);
    }
}

void out_u(uint32_t v)
{
    char buf[11];
    uint8_t n = 0;
    do {
        buf[n++] = (char)('0' + (uint8_t)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n) {
        out_c(buf[--n]);
    }
}

void out_hex(const uint8_t *p, uint8_t n)
{
    static const char digits[] = "0123456789abcdef";
    for (uint8_t i = 0; i < n; ++i) {
        out_c(digits[p[i] >> 4]);
        out_c(digits[p[i] & 0x0Fu]);
    }
}

} /* namespace */

int main(void)
{
    uint8_t count = 0;
    const rt_msg_desc *table = arssmc_rx_table_host_to_board(&count);
    rt_link_init(&link, table, count);
    TCCR1A = 0;
    TCCR1B = _BV(CS10); /* Timer1 at clk/1: a cycle counter, 16 bits */

    uint32_t frame_no = 0;
    uint32_t push_cycles = 0;
    uint16_t frame_cycles = 0;    /* since the last 0x00: the current frame's bytes */
    uint16_t max_frame_cycles = 0;
    uint32_t pose_cycles = 0;     /* summed over accepted POSE frames */
    uint16_t pose_frames = 0;
    uint16_t max_pose_cycles = 0;
    static uint8_t chunk[128];
    uint16_t i = 0;
    while (i < kStreamLen) {
        uint8_t n = 0;
        while (i < kStreamLen && n < sizeof chunk) {
            const uint8_t c = pgm_read_byte(&kStream[i++]);
            chunk[n++] = c;
            if (c == 0) {
                break;
            }
        }
        const uint8_t *p = chunk;
        uint8_t left = n;
        while (left != 0) {
            rt_link_frame fr;
            uint8_t used;
            const uint16_t t0 = TCNT1;
            const uint8_t st = rt_link_push_run(&link, p, left, &used, &fr);
            const uint16_t dt = (uint16_t)(TCNT1 - t0);
            const uint8_t b = p[used - 1u]; /* the last byte taken: the event's */
            p += used;
            left = (uint8_t)(left - used);
            push_cycles += dt;
            frame_cycles = (uint16_t)(frame_cycles + dt);
            if (st == RT_LINK_IDLE) {
                if (b == 0) {
                    frame_cycles = 0; /* an empty frame or the end of a discarded one */
                }
                continue;
            }
            if (frame_cycles > max_frame_cycles) {
                max_frame_cycles = frame_cycles;
            }
            if (st == RT_LINK_ACCEPTED && fr.type == ARSSMC_MSG_POSE) {
                pose_cycles += frame_cycles;
                ++pose_frames;
                if (frame_cycles > max_pose_cycles) {
                    max_pose_cycles = frame_cycles;
                }
            }
            if (b == 0) {
                frame_cycles = 0; /* cycles are counted from the byte after a delimiter */
            }
            if (st == RT_LINK_ACCEPTED) {
                out_s("A ");
                out_u(frame_no);
                out_c(' ');
                out_u(fr.type);
                out_c(' ');
                out_u(fr.seq);
                out_c(' ');
                out_hex(link.dec.buf, link.dec.len);
            } else {
                const rt_link_reject &r = link.last_reject;
                out_s("R ");
                out_u(frame_no);
                out_c(' ');
                out_u(r.reason);
                out_c(' ');
                out_u(r.type);
                out_c(' ');
                out_u(r.seq);
                out_c(' ');
                out_u(r.detail);
            }
            out_c('\r'); /* simavr flushes a console line on CR */
            ++frame_no;
        }
    }
    out_s("C crc=");
    out_u(link.counters.crc_errors);
    out_s(" framing=");
    out_u(link.counters.framing_errors);
    out_s(" rejected=");
    out_u(link.counters.rejected);
    out_s(" accepted=");
    out_u(link.counters.accepted);
    out_c('\r'); /* simavr flushes a console line on CR */

    arssmc_telemetry_t t;
    t.pose_seq = kTelPoseSeq;
    t.tick = kTelTick;
    for (uint8_t k = 0; k < 4; ++k) {
        t.u_volts[k] = kTelVolts[k];
        t.duty[k] = kTelDuty[k];
    }
    t.dir_bits = kTelDirBits;
    t.status = kTelStatus;
    t.step_cycles = kTelStepCycles;
    t.overruns = kTelOverruns;
    t.slips = kTelSlips;
    t.crc_errors = link.counters.crc_errors;
    t.framing_errors = link.counters.framing_errors;
    t.rejected = link.counters.rejected;
    link.tx_seq = kTelSeq;
    const uint16_t t0 = TCNT1;
    arssmc_telemetry_pack(rt_link_tx_body(&link), &t);
    const uint8_t n = rt_link_send(&link, ARSSMC_MSG_TELEMETRY, rt_link_tx_body(&link),
                                   ARSSMC_TELEMETRY_BODY_LEN);
    const uint16_t send_cycles = (uint16_t)(TCNT1 - t0);
    out_s("S ");
    out_hex(link.tx_buf, n);
    out_c('\r'); /* simavr flushes a console line on CR */
    {
        uint16_t at = 0;
        for (uint8_t k = 0; k < kTxCount; ++k) {
            const uint8_t type = pgm_read_byte(&kTxSpec[at]);
            link.tx_seq = (uint16_t)(pgm_read_byte(&kTxSpec[at + 1u]) |
                                     ((uint16_t)pgm_read_byte(&kTxSpec[at + 2u]) << 8));
            const uint8_t len = pgm_read_byte(&kTxSpec[at + 3u]);
            at = (uint16_t)(at + 4u);
            uint8_t *body = rt_link_tx_body(&link);
            for (uint8_t i = 0; i < len; ++i) {
                body[i] = pgm_read_byte(&kTxSpec[at++]);
            }
            const uint8_t fn = rt_link_send(&link, type, body, len);
            out_s("F ");
            out_hex(link.tx_buf, fn);
            out_c('\r');
        }
    }
    out_s("T bytes=");
    out_u(kStreamLen);
    out_s(" push_cycles=");
    out_u(push_cycles);
    out_s(" max_frame_cycles=");
    out_u(max_frame_cycles);
    out_s(" send_cycles=");
    out_u(send_cycles);
    out_s(" pose_frames=");
    out_u(pose_frames);
    out_s(" pose_cycles_mean=");
    out_u(pose_frames ? pose_cycles / pose_frames : 0u);
    out_s(" pose_cycles_max=");
    out_u(max_pose_cycles);
    out_c('\r'); /* simavr flushes a console line on CR */

    sleep_enable();
    cli();
    sleep_cpu();
    for (;;) {
    }
}
