/*
 * link_driver.cpp -- host test driver of the arssmc runtime's link layer.
 *
 * Built by tests/test_runtime_host.py together with the runtime sources and a freshly generated
 * protocol_messages.h (g++ -std=gnu++11 -Wall -Wextra -Werror). Modes:
 *
 *   link_driver rx [host_to_board|board_to_host [--quiet]]
 *       Reads bytes from stdin until EOF, feeds them to rt_link_push_run() with the
 *       generated receive table (default host_to_board, i.e. what the board accepts) in
 *       runs of 1..200 bytes (lengths from a fixed pseudo-random sequence, so runs start and
 *       end anywhere in a frame; length 1 is rt_link_push) and prints one line per frame
 *       event, then the counters:
 *         A <frame#> <type> <seq> <payload hex> <field values...>
 *         R <frame#> <reason> <type> <seq> <detail>
 *         C crc=<n> framing=<n> rejected=<n> accepted=<n>
 *       (--quiet: only the C line, for throughput measurements.)
 *       --lost-at=I,J,...: call rt_link_input_lost() before stdin byte I, J, ... (what the
 *       board does when its serial driver reports lost bytes); prints its R line if any.
 *       Field values follow the message's field order, arrays flattened; integers in
 *       decimal, floats as the 8 hex digits of their binary32 bits (exact).
 *
 *   link_driver tx
 *       Reads lines "<MESSAGE> <seq> <values...>" (values as above; 0x-prefixed hex
 *       accepted for integers), packs them with the generated pack function, frames
 *       them with rt_link_send() and prints each frame as hex, one per line.
 *
 *   link_driver crc
 *       Checks rt_crc16_update() against a bitwise shift register for every (register,
 *       byte) pair, then prints "crc=<hex> len=<n> exhaustive_mismatches=<n>" for the
 *       CRC of stdin (at most 65535 bytes).
 *
 *   link_driver failsafe N
 *       rt_failsafe with a timeout of N periods of 1000 us, driven by a script on stdin:
 *       a = arm (START), d = disarm (STOP), f = feed (valid pose), t = the next period
 *       start (the clock advances 1000 us, then a tick), s = a skipped period (the clock
 *       advances 1000 us, no tick); prints the state digit (RT_FS_*) returned by every
 *       tick, then "quiet_us=<n> state=<n>".
 *
 *   link_driver loop [--port PATH]
 *       A miniature board loop on the POSIX HAL: serial from PATH (a pty) or stdin;
 *       every accepted POSE is answered with a TELEMETRY frame (pose_seq = its seq,
 *       u_volts = its x, y, phi, f_ex) and duty[i] written with rt_hal_pwm_write(2 + i);
 *       COMMAND START arms the failsafe, RESET_STATE clears the seq history. At EOF of
 *       the input (or after 5 s without input) prints the HAL record to stderr.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "arssmc_rt.h"
#include "protocol_messages.h"

namespace {

struct slot {
    void *p;
    char kind; /* b u8, h u16, i u32, s i16, f f32 */
};

const int kMaxSlots = 48;

int slots_pose(arssmc_pose_t *m, slot *s)
{
    int n = 0;
    s[n++] = {&m->tick, 'i'};
    s[n++] = {&m->x_m, 'f'};
    s[n++] = {&m->y_m, 'f'};
    s[n++] = {&m->phi_rad, 'f'};
    s[n++] = {&m->vx_mps, 'f'};
    s[n++] = {&m->vy_mps, 'f'};
    s[n++] = {&m->wz_radps, 'f'};
    s[n++] = {&m->f_ex_n, 'f'};
    return n;
}

int slots_pose_only(arssmc_pose_only_t *m, slot *s)
{
    int n = 0;
    s[n++] = {&m->x_m, 'f'};
    s[n++] = {&m->y_m, 'f'};
    s[n++] = {&m->phi_rad, 'f'};
    s[n++] = {&m->f_ex_n, 'f'};
    return n;
}

int slots_command(arssmc_command_t *m, slot *s)
{
    s[0] = {&m->op, 'b'};
    s[1] = {&m->tick, 'i'};
    return 2;
}

int slots_hello(arssmc_hello_t *m, slot *s)
{
    int n = 0;
    s[n++] = {&m->protocol_version, 'b'};
    s[n++] = {&m->fw_version, 'h'};
    for (int k = 0; k < 8; ++k) {
        s[n++] = {&m->spec_sha8[k], 'b'};
    }
    s[n++] = {&m->controller_kind, 'b'};
    s[n++] = {&m->rate_hz, 'h'};
    s[n++] = {&m->baud, 'i'};
    return n;
}

int slots_telemetry(arssmc_telemetry_t *m, slot *s)
{
    int n = 0;
    s[n++] = {&m->pose_seq, 'h'};
    s[n++] = {&m->tick, 'i'};
    for (int k = 0; k < 4; ++k) {
        s[n++] = {&m->u_volts[k], 'f'};
    }
    for (int k = 0; k < 4; ++k) {
        s[n++] = {&m->duty[k], 'b'};
    }
    s[n++] = {&m->dir_bits, 'b'};
    s[n++] = {&m->status, 'b'};
    s[n++] = {&m->step_cycles, 'i'};
    s[n++] = {&m->overruns, 'h'};
    s[n++] = {&m->slips, 'h'};
    s[n++] = {&m->crc_errors, 'h'};
    s[n++] = {&m->framing_errors, 'h'};
    s[n++] = {&m->rejected, 'h'};
    return n;
}

int slots_diag(arssmc_diag_t *m, slot *s)
{
    int n = 0;
    s[n++] = {&m->tick, 'i'};
    for (int k = 0; k < 3; ++k) {
        s[n++] = {&m->sigma[k], 'f'};
    }
    for (int k = 0; k < 3; ++k) {
        s[n++] = {&m->lam[k], 'f'};
    }
    for (int k = 0; k < 3; ++k) {
        s[n++] = {&m->mu[k], 'f'};
    }
    for (int k = 0; k < 3; ++k) {
        s[n++] = {&m->integral[k], 'f'};
    }
    return n;
}

/* One union so a message of any type can be unpacked/packed through its slots. */
union any_msg {
    arssmc_pose_t pose;
    arssmc_pose_only_t pose_only;
    arssmc_command_t command;
    arssmc_hello_t hello;
    arssmc_telemetry_t telemetry;
    arssmc_diag_t diag;
};

/* Fill s with the slots of message type `type` inside *m; returns count or -1. */
int slots_for(uint8_t type, any_msg *m, slot *s)
{
    switch (type) {
    case ARSSMC_MSG_POSE: return slots_pose(&m->pose, s);
    case ARSSMC_MSG_POSE_ONLY: return slots_pose_only(&m->pose_only, s);
    case ARSSMC_MSG_COMMAND: return slots_command(&m->command, s);
    case ARSSMC_MSG_HELLO: return slots_hello(&m->hello, s);
    case ARSSMC_MSG_TELEMETRY: return slots_telemetry(&m->telemetry, s);
    case ARSSMC_MSG_DIAG: return slots_diag(&m->diag, s);
    default: return -1;
    }
}

void unpack_any(uint8_t type, const uint8_t *body, any_msg *m)
{
    switch (type) {
    case ARSSMC_MSG_POSE: arssmc_pose_unpack(body, &m->pose); break;
    case ARSSMC_MSG_POSE_ONLY: arssmc_pose_only_unpack(body, &m->pose_only); break;
    case ARSSMC_MSG_COMMAND: arssmc_command_unpack(body, &m->command); break;
    case ARSSMC_MSG_HELLO: arssmc_hello_unpack(body, &m->hello); break;
    case ARSSMC_MSG_TELEMETRY: arssmc_telemetry_unpack(body, &m->telemetry); break;
    case ARSSMC_MSG_DIAG: arssmc_diag_unpack(body, &m->diag); break;
    default: break;
    }
}

/* Pack into `body`; returns the body length or 0 for an unknown type. */
uint8_t pack_any(uint8_t type, const any_msg *m, uint8_t *body)
{
    switch (type) {
    case ARSSMC_MSG_POSE: arssmc_pose_pack(body, &m->pose); return ARSSMC_POSE_BODY_LEN;
    case ARSSMC_MSG_POSE_ONLY:
        arssmc_pose_only_pack(body, &m->pose_only);
        return ARSSMC_POSE_ONLY_BODY_LEN;
    case ARSSMC_MSG_COMMAND:
        arssmc_command_pack(body, &m->command);
        return ARSSMC_COMMAND_BODY_LEN;
    case ARSSMC_MSG_HELLO: arssmc_hello_pack(body, &m->hello); return ARSSMC_HELLO_BODY_LEN;
    case ARSSMC_MSG_TELEMETRY:
        arssmc_telemetry_pack(body, &m->telemetry);
        return ARSSMC_TELEMETRY_BODY_LEN;
    case ARSSMC_MSG_DIAG: arssmc_diag_pack(body, &m->diag); return ARSSMC_DIAG_BODY_LEN;
    default: return 0;
    }
}

void print_slot(const slot &s)
{
    switch (s.kind) {
    case 'b': printf(" %u", (unsigned)*(const uint8_t *)s.p); break;
    case 'h': printf(" %u", (unsigned)*(const uint16_t *)s.p); break;
    case 'i': printf(" %lu", (unsigned long)*(const uint32_t *)s.p); break;
    case 's': printf(" %d", (int)*(const int16_t *)s.p); break;
    case 'f': {
        uint32_t bits;
        memcpy(&bits, s.p, sizeof(bits));
        printf(" %08lx", (unsigned long)bits);
        break;
    }
    default: break;
    }
}

int store_slot(const slot &s, const char *tok)
{
    char *end = 0;
    if (s.kind == 's') {
        const long v = strtol(tok, &end, 0);
        *(int16_t *)s.p = (int16_t)v;
    } else if (s.kind == 'f') {
        const unsigned long v = strtoul(tok, &end, 16);
        const uint32_t bits = (uint32_t)v;
        memcpy(s.p, &bits, sizeof(bits));
    } else {
        const unsigned long v = strtoul(tok, &end, 0);
        if (s.kind == 'b') {
            *(uint8_t *)s.p = (uint8_t)v;
        } else if (s.kind == 'h') {
            *(uint16_t *)s.p = (uint16_t)v;
        } else {
            *(uint32_t *)s.p = (uint32_t)v;
        }
    }
    return end != tok && *end == '\0';
}

const rt_msg_desc *table_for(const char *direction, uint8_t *count)
{
    if (strcmp(direction, "board_to_host") == 0) {
        return arssmc_rx_table_board_to_host(count);
    }
    return arssmc_rx_table_host_to_board(count);
}

const unsigned kMaxLost = 64;

int run_rx(const char *direction, int quiet, const unsigned long *lost, unsigned n_lost)
{
    static rt_link link; /* static: the driver mirrors the board, no big stack frames */
    uint8_t count = 0;
    const rt_msg_desc *table = table_for(direction, &count);
    rt_link_init(&link, table, count);
    static char outbuf[1 << 16];
    setvbuf(stdout, outbuf, _IOFBF, sizeof(outbuf));

    unsigned long frame_no = 0;
    unsigned long offset = 0;
    unsigned next_lost = 0;
    uint8_t chunk[4096];
    size_t n;
    uint32_t lcg = 12345u; /* run lengths */
    while ((n = fread(chunk, 1, sizeof(chunk), stdin)) > 0) {
        size_t i = 0;
        while (i < n) {
            rt_link_frame fr;
            while (next_lost < n_lost && lost[next_lost] == offset) {
                ++next_lost;
                if (rt_link_input_lost(&link) == RT_LINK_DROPPED && !quiet) {
                    const rt_link_reject &r = link.last_reject;
                    printf("R %lu %u %u %u %u\n", frame_no, (unsigned)r.reason, (unsigned)r.type,
                           (unsigned)r.seq, (unsigned)r.detail);
                    ++frame_no;
                }
            }
            lcg = lcg * 1103515245u + 12345u;
            size_t run = 1u + (size_t)((lcg >> 16) % 200u);
            if (run > n - i) {
                run = n - i;
            }
            if (next_lost < n_lost && lost[next_lost] - offset < run) {
                run = (size_t)(lost[next_lost] - offset); /* >= 1: lost[] > offset here */
            }
            uint8_t used = 0;
            const uint8_t st = rt_link_push_run(&link, chunk + i, (uint8_t)run, &used, &fr);
            i += used;
            offset += used;
            if (quiet || st == RT_LINK_IDLE) {
                continue;
            }
            if (st == RT_LINK_ACCEPTED) {
                printf("A %lu %u %u ", frame_no, (unsigned)fr.type, (unsigned)fr.seq);
                /* payload = the decoder buffer: type seq body crc */
                for (uint8_t k = 0; k < link.dec.len; ++k) {
                    printf("%02x", link.dec.buf[k]);
                }
                any_msg m;
                slot s[kMaxSlots];
                unpack_any(fr.type, fr.body, &m);
                const int ns = slots_for(fr.type, &m, s);
                for (int k = 0; k < ns; ++k) {
                    print_slot(s[k]);
                }
                printf("\n");
                ++frame_no;
            } else if (st == RT_LINK_DROPPED) {
                const rt_link_reject &r = link.last_reject;
                printf("R %lu %u %u %u %u\n", frame_no, (unsigned)r.reason, (unsigned)r.type,
                       (unsigned)r.seq, (unsigned)r.detail);
                ++frame_no;
            }
        }
    }
    printf("C crc=%u framing=%u rejected=%u accepted=%u\n",
           (unsigned)link.counters.crc_errors, (unsigned)link.counters.framing_errors,
           (unsigned)link.counters.rejected, (unsigned)link.counters.accepted);
    return 0;
}

uint8_t type_by_name(const char *name)
{
    if (strcmp(name, "POSE") == 0) return ARSSMC_MSG_POSE;
    if (strcmp(name, "POSE_ONLY") == 0) return ARSSMC_MSG_POSE_ONLY;
    if (strcmp(name, "COMMAND") == 0) return ARSSMC_MSG_COMMAND;
    if (strcmp(name, "HELLO") == 0) return ARSSMC_MSG_HELLO;
    if (strcmp(name, "TELEMETRY") == 0) return ARSSMC_MSG_TELEMETRY;
    if (strcmp(name, "DIAG") == 0) return ARSSMC_MSG_DIAG;
    return 0;
}

int run_tx(void)
{
    static rt_link link;
    rt_link_init(&link, 0, 0);
    char line[2048];
    unsigned long line_no = 0;
    while (fgets(line, sizeof(line), stdin) != 0) {
        ++line_no;
        char *save = 0;
        char *tok = strtok_r(line, " \t\r\n", &save);
        if (tok == 0) {
            continue;
        }
        const uint8_t type = type_by_name(tok);
        any_msg m;
        memset(&m, 0, sizeof(m));
        slot s[kMaxSlots];
        const int ns = slots_for(type, &m, s);
        if (ns < 0) {
            fprintf(stderr, "line %lu: unknown message %s\n", line_no, tok);
            return 2;
        }
        tok = strtok_r(0, " \t\r\n", &save);
        if (tok == 0) {
            fprintf(stderr, "line %lu: missing seq\n", line_no);
            return 2;
        }
        link.tx_seq = (uint16_t)strtoul(tok, 0, 0);
        for (int k = 0; k < ns; ++k) {
            tok = strtok_r(0, " \t\r\n", &save);
            if (tok == 0 || !store_slot(s[k], tok)) {
                fprintf(stderr, "line %lu: value %d missing or malformed\n", line_no, k);
                return 2;
            }
        }
        /* TELEMETRY is packed in place (the firmware's path), the rest from a copy */
        uint8_t scratch[RT_LINK_MAX_BODY];
        uint8_t *body = type == ARSSMC_MSG_TELEMETRY ? rt_link_tx_body(&link) : scratch;
        const uint8_t body_len = pack_any(type, &m, body);
        const uint8_t n = rt_link_send(&link, type, body, body_len);
        if (n == 0) {
            fprintf(stderr, "line %lu: rt_link_send failed\n", line_no);
            return 2;
        }
        for (uint8_t k = 0; k < n; ++k) {
            printf("%02x", link.tx_buf[k]);
        }
        printf("\n");
    }
    return 0;
}

int run_loop(int argc, char **argv)
{
    static rt_link link;
    static rt_failsafe fs;
    uint8_t count = 0;
    const rt_msg_desc *table = arssmc_rx_table_host_to_board(&count);
    rt_hal_init();
    rt_hal_posix_parse_args(argc, argv);
    rt_hal_serial_begin(115200);
    rt_link_init(&link, table, count);
    rt_failsafe_init(&fs, 10000UL);
    for (uint8_t i = 0; i < 4; ++i) {
        rt_hal_pin_output((uint8_t)(2 + i));
    }
    uint32_t last_rx_us = rt_hal_micros();
    uint32_t tick = 0;
    for (;;) {
        const int16_t c = rt_hal_serial_read();
        if (c < 0) {
            if (rt_hal_posix_record()->serial_eof ||
                (uint32_t)(rt_hal_micros() - last_rx_us) > 5000000UL) {
                break;
            }
            continue;
        }
        last_rx_us = rt_hal_micros();
        rt_link_frame fr;
        if (rt_link_push(&link, (uint8_t)c, &fr) != RT_LINK_ACCEPTED) {
            continue;
        }
        if (fr.type == ARSSMC_MSG_COMMAND) {
            arssmc_command_t cmd;
            arssmc_command_unpack(fr.body, &cmd);
            if (cmd.op == ARSSMC_COMMAND_OP_START) {
                rt_failsafe_arm(&fs, rt_hal_micros());
                rt_link_reset_seq(&link);
            } else if (cmd.op == ARSSMC_COMMAND_OP_RESET_STATE) {
                rt_link_reset_seq(&link);
            } else if (cmd.op == ARSSMC_COMMAND_OP_STOP) {
                rt_failsafe_disarm(&fs);
            }
            continue;
        }
        rt_hal_mark_begin(1);
        arssmc_pose_t pose;
        arssmc_pose_unpack(fr.body, &pose);
        rt_failsafe_feed(&fs);
        const uint8_t fs_state = rt_failsafe_tick(&fs, rt_hal_micros());
        arssmc_telemetry_t t;
        memset(&t, 0, sizeof(t));
        t.pose_seq = fr.seq;
        t.tick = ++tick;
        t.u_volts[0] = pose.x_m;
        t.u_volts[1] = pose.y_m;
        t.u_volts[2] = pose.phi_rad;
        t.u_volts[3] = pose.f_ex_n;
        for (uint8_t i = 0; i < 4; ++i) {
            t.duty[i] = (uint8_t)(fs_state == RT_FS_ARMED ? 10u * (i + 1u) : 0u);
            rt_hal_pwm_write((uint8_t)(2 + i), t.duty[i]);
        }
        t.status = (uint8_t)((fs_state == RT_FS_ARMED ? ARSSMC_STATUS_RUNNING : 0u) |
                             (fs_state == RT_FS_TRIPPED ? ARSSMC_STATUS_FAILSAFE : 0u));
        t.crc_errors = link.counters.crc_errors;
        t.framing_errors = link.counters.framing_errors;
        t.rejected = link.counters.rejected;
        arssmc_telemetry_pack(rt_link_tx_body(&link), &t);
        const uint8_t n = rt_link_send(&link, ARSSMC_MSG_TELEMETRY, rt_link_tx_body(&link),
                                       ARSSMC_TELEMETRY_BODY_LEN);
        rt_hal_serial_write(link.tx_buf, n);
        rt_hal_mark_end(1);
    }
    const rt_hal_posix_record_t *rec = rt_hal_posix_record();
    fprintf(stderr, "HAL pwm_writes=%lu duty2=%u duty5=%u rx=%lu tx=%lu marks=%lu/%lu eof=%u "
            "errno=%d accepted=%u\n",
            (unsigned long)rec->pwm_writes, (unsigned)rec->pwm_duty[2], (unsigned)rec->pwm_duty[5],
            (unsigned long)rec->serial_rx_bytes, (unsigned long)rec->serial_tx_bytes,
            (unsigned long)rec->mark_begins, (unsigned long)rec->mark_ends,
            (unsigned)rec->serial_eof, rec->serial_errno, (unsigned)link.counters.accepted);
    return 0;
}

/* Reference: the plain MSB-first shift register, one bit at a time. */
uint16_t crc_bitwise(uint16_t crc, uint8_t byte)
{
    crc = (uint16_t)(crc ^ ((uint16_t)byte << 8));
    for (int i = 0; i < 8; ++i) {
        crc = (uint16_t)((crc & 0x8000u) ? (uint16_t)(crc << 1) ^ 0x1021u : (uint16_t)(crc << 1));
    }
    return crc;
}

int run_crc(void)
{
    /* every (register, byte) pair against the bitwise reference */
    unsigned long mismatches = 0;
    for (uint32_t crc = 0; crc <= 0xFFFFu; ++crc) {
        for (uint32_t b = 0; b <= 0xFFu; ++b) {
            if (rt_crc16_update((uint16_t)crc, (uint8_t)b) != crc_bitwise((uint16_t)crc, (uint8_t)b)) {
                ++mismatches;
            }
        }
    }
    static uint8_t data[1 << 16];
    const size_t n = fread(data, 1, sizeof(data) - 1u, stdin);
    printf("crc=%04x len=%lu exhaustive_mismatches=%lu\n", (unsigned)rt_crc16(data, (uint16_t)n),
           (unsigned long)n, mismatches);
    return mismatches == 0 ? 0 : 1;
}

int run_failsafe(unsigned long timeout_periods)
{
    /* script from stdin: a = START (arm), d = STOP (disarm), f = valid pose (feed),
     * t = control period (tick, prints the state digit); other bytes are ignored */
    rt_failsafe fs;
    rt_failsafe_init(&fs, (uint32_t)timeout_periods * 1000UL);
    uint32_t now_us = 0;
    int c;
    while ((c = getchar()) != EOF) {
        switch (c) {
        case 'a': rt_failsafe_arm(&fs, now_us); break;
        case 'd': rt_failsafe_disarm(&fs); break;
        case 'f': rt_failsafe_feed(&fs); break;
        case 's': now_us += 1000u; break;
        case 't': now_us += 1000u; putchar('0' + rt_failsafe_tick(&fs, now_us)); break;
        default: break;
        }
    }
    printf("\nquiet_us=%lu state=%u\n", (unsigned long)rt_failsafe_quiet_us(&fs, now_us),
           (unsigned)rt_failsafe_state(&fs));
    return 0;
}

} /* namespace */

int main(int argc, char **argv)
{
    if (argc >= 2 && strcmp(argv[1], "rx") == 0) {
        int quiet = 0;
        unsigned long lost[kMaxLost];
        unsigned n_lost = 0;
        for (int k = 3; k < argc; ++k) {
            if (strcmp(argv[k], "--quiet") == 0) {
                quiet = 1;
            } else if (strncmp(argv[k], "--lost-at=", 10) == 0) {
                char *p = argv[k] + 10;
                while (*p != '\0' && n_lost < kMaxLost) {
                    char *end = 0;
                    const unsigned long v = strtoul(p, &end, 10); /* ascending offsets */
                    if (end == p) {
                        break;
                    }
                    lost[n_lost++] = v;
                    p = (*end == ',') ? end + 1 : end;
                }
            }
        }
        return run_rx(argc >= 3 ? argv[2] : "host_to_board", quiet, lost, n_lost);
    }
    if (argc >= 2 && strcmp(argv[1], "tx") == 0) {
        return run_tx();
    }
    if (argc >= 3 && strcmp(argv[1], "failsafe") == 0) {
        return run_failsafe(strtoul(argv[2], 0, 10));
    }
    if (argc >= 2 && strcmp(argv[1], "crc") == 0) {
        return run_crc();
    }
    if (argc >= 2 && strcmp(argv[1], "loop") == 0) {
        return run_loop(argc, argv);
    }
    fprintf(stderr, "usage: link_driver rx [host_to_board|board_to_host [--quiet] [--lost-at=I,J]] | "
                    "tx | crc | "
                    "failsafe N | loop [--port PATH]\n");
    return 2;
}
