/*
 * rt_hal_posix.cpp -- rt_hal for a host build (Linux/POSIX), see rt_hal.h.
 *
 * The hardware is global, so is this HAL's state: one file-static struct (serial port,
 * wall-clock origin, and in lockstep the virtual clock with its serial line model),
 * reachable read-only through rt_hal_posix_record().
 *
 * Two clock modes (rt_hal.h, "POSIX: real time and lockstep"):
 *   real time   no control channel: clock_gettime, serial bytes as soon as the fd has them;
 *   lockstep    a control channel (--clock-fd N / ARSSMC_CLOCK_FD): a virtual clock the host
 *               advances by grants; host bytes reach the firmware at the line rate.
 */
#include "rt_hal.h"

#ifdef RT_HAL_POSIX

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

namespace {

const uint32_t kLineQueueBytes = 4096u;  /* host bytes taken from the fd, not yet read */
const uint32_t kLineBitsPerByte = 10u;  /* 8N1: start, 8 data, stop */
const int kHostBytesTimeoutMs = 5000;   /* a grant's bytes must reach the pty by then */
const size_t kGrantBytes = 16u;         /* u64 until_us, u64 host_bytes_total */
const size_t kReportBytes = 24u + 2u * RT_HAL_POSIX_PINS;

/* Lockstep: the virtual clock and the serial line between host and firmware. */
struct virtual_clock {
    int resolved;           /* mode decided (at first use) */
    int active;             /* lockstep (else real time) */
    int fd;                 /* control channel, when active */
    int arg_given;          /* --clock-fd was given */
    int arg_fd;             /* its value, -1 if it was not a number */
    int have_grant;         /* a grant is being run */
    uint64_t now_us;
    uint64_t until_us;      /* end of the current grant */
    uint64_t host_bytes;    /* bytes the host had written in total when it sent the grant */
    uint64_t taken_bytes;   /* bytes taken from the serial fd in total */
    uint64_t char_ns;       /* line time of one byte at the baud of rt_hal_serial_begin */
    uint64_t line_free_ns;  /* when the line has delivered the last byte taken */
    uint8_t q[kLineQueueBytes];         /* bytes on the line, in order */
    uint64_t arrive_ns[kLineQueueBytes]; /* when each has been received (stop bit) */
    uint32_t q_head;
    uint32_t q_len;
    uint32_t q_arrived;     /* of q_len, how many have arrived by now_us */
};

struct posix_hal {
    rt_hal_posix_record_t rec;
    const char *port;
    int fd_in;
    int fd_out;
    int serial_ready; /* rt_hal_serial_begin succeeded */
    struct timespec t0;
    uint32_t mark_start[RT_HAL_POSIX_MARKS];
    uint8_t rx_buf[256];
    uint16_t rx_len;
    uint16_t rx_pos;
    uint64_t tx_total; /* bytes written to the serial fd */
    uint8_t tx_reserved[RT_HAL_SERIAL_TX_RESERVE_MAX]; /* rt_hal_serial_tx_reserve's run */
    virtual_clock clk;
};

posix_hal hal = {};
int hal_started = 0;

void hal_start(void)
{
    if (!hal_started) {
        hal_started = 1;
        clock_gettime(CLOCK_MONOTONIC, &hal.t0);
        hal.fd_in = -1;
        hal.fd_out = -1;
    }
}

uint64_t elapsed_ns(void)
{
    hal_start();
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    const int64_t s = (int64_t)now.tv_sec - (int64_t)hal.t0.tv_sec;
    const int64_t ns = (int64_t)now.tv_nsec - (int64_t)hal.t0.tv_nsec;
    return (uint64_t)(s * 1000000000LL + ns);
}

speed_t baud_to_speed(uint32_t baud)
{
    switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 500000: return B500000;
    case 1000000: return B1000000;
    default: return B0;
    }
}

void set_raw(int fd, uint32_t baud)
{
    struct termios tio;
    if (tcgetattr(fd, &tio) != 0) {
        return; /* not a terminal (pipe, file): nothing to configure */
    }
    cfmakeraw(&tio);
    tio.c_cc[VMIN] = 0;
    tio.c_cc[VTIME] = 0;
    const speed_t sp = baud_to_speed(baud);
    if (sp != B0) {
        cfsetispeed(&tio, sp);
        cfsetospeed(&tio, sp);
    }
    tcsetattr(fd, TCSANOW, &tio);
}

/* ------------------------------------------------------------------ lockstep */

void clock_end(const char *why);

int parse_fd(const char *text)
{
    char *end = NULL;
    const long v = strtol(text, &end, 10);
    return (end != text && *end == '\0' && v >= 0 && v < 65536) ? (int)v : -1;
}

/* Decide the clock mode once: --clock-fd, else $ARSSMC_CLOCK_FD, else real time. */
int lockstep(void)
{
    virtual_clock *c = &hal.clk;
    if (c->resolved) {
        return c->active;
    }
    c->resolved = 1;
    int fd = -1;
    const char *source = "--clock-fd";
    const char *env = getenv("ARSSMC_CLOCK_FD");
    if (c->arg_given) {
        fd = c->arg_fd;
    } else if (env != NULL && env[0] != '\0') {
        source = "ARSSMC_CLOCK_FD";
        fd = parse_fd(env);
    } else {
        return 0; /* real time */
    }
    c->active = 1;
    c->fd = fd;
    hal.rec.lockstep = 1;
    if (fd < 0 || fcntl(fd, F_GETFD) < 0) {
        fprintf(stderr, "rt_hal_posix: %s: expected the number of an open file descriptor (the "
                        "firmware's end of the lockstep control channel)\n", source);
        hal.rec.serial_errno = EBADF;
        clock_end(NULL); /* lockstep without a clock: the program ends at its first idle */
    }
    return 1;
}

void clock_end(const char *why)
{
    if (why != NULL) {
        fprintf(stderr, "rt_hal_posix: lockstep ends: %s\n", why);
    }
    hal.rec.clock_eof = 1;
    hal.rec.serial_eof = 1; /* the generated main leaves its loop at the next idle */
}

int recv_all(int fd, uint8_t *buf, size_t len)
{
    size_t done = 0;
    while (done < len) {
        const ssize_t n = recv(fd, buf + done, len - done, 0);
        if (n > 0) {
            done += (size_t)n;
        } else if (n < 0 && errno == EINTR) {
            continue;
        } else {
            return 0; /* EOF or error */
        }
    }
    return 1;
}

int send_all(int fd, const uint8_t *buf, size_t len)
{
    size_t done = 0;
    while (done < len) {
        const ssize_t n = send(fd, buf + done, len - done, MSG_NOSIGNAL);
        if (n > 0) {
            done += (size_t)n;
        } else if (n < 0 && errno == EINTR) {
            continue;
        } else {
            return 0;
        }
    }
    return 1;
}

uint64_t get_u64le(const uint8_t *p)
{
    uint64_t v = 0;
    for (int i = 7; i >= 0; --i) {
        v = (v << 8) | p[i];
    }
    return v;
}

void put_u64le(uint8_t *p, uint64_t v)
{
    for (int i = 0; i < 8; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

/* Put bytes on the line: written at now_us, each arrives one character time after the
 * previous one has (or after now, if the line is idle). A full queue drops (a UART overrun). */
void line_put(const uint8_t *data, size_t n)
{
    virtual_clock *c = &hal.clk;
    for (size_t i = 0; i < n; ++i) {
        if (c->q_len == kLineQueueBytes) {
            hal.rec.rx_line_dropped++;
            continue;
        }
        const uint64_t start_ns = c->now_us * 1000u > c->line_free_ns ? c->now_us * 1000u : c->line_free_ns;
        c->line_free_ns = start_ns + c->char_ns;
        const uint32_t at = (c->q_head + c->q_len) % kLineQueueBytes;
        c->q[at] = data[i];
        c->arrive_ns[at] = c->line_free_ns;
        c->q_len++;
    }
}

/* Mark as arrived every queued byte received by now_us. */
void line_deliver(void)
{
    virtual_clock *c = &hal.clk;
    while (c->q_arrived < c->q_len &&
           c->arrive_ns[(c->q_head + c->q_arrived) % kLineQueueBytes] <= c->now_us * 1000u) {
        c->q_arrived++;
    }
}

/* The virtual time (us, rounded up) at which the next byte on the line arrives; 0 if none. */
uint64_t line_next_arrival_us(void)
{
    const virtual_clock *c = &hal.clk;
    if (c->q_arrived >= c->q_len) {
        return 0;
    }
    const uint64_t ns = c->arrive_ns[(c->q_head + c->q_arrived) % kLineQueueBytes];
    return (ns + 999u) / 1000u;
}

int16_t line_pop(void)
{
    virtual_clock *c = &hal.clk;
    if (c->q_arrived == 0) {
        return -1;
    }
    const uint8_t b = c->q[c->q_head];
    c->q_head = (c->q_head + 1u) % kLineQueueBytes;
    c->q_len--;
    c->q_arrived--;
    hal.rec.serial_rx_bytes++;
    return b;
}

/* Take from the serial fd exactly the bytes the host says it wrote before this grant (a
 * pty delivers master writes to the slave asynchronously: wait for them, bounded). */
int take_host_bytes(void)
{
    virtual_clock *c = &hal.clk;
    uint8_t buf[256];
    while (c->taken_bytes < c->host_bytes) {
        if (!hal.serial_ready) {
            clock_end("the host wrote bytes but the serial port is not open");
            return 0;
        }
        struct pollfd p;
        p.fd = hal.fd_in;
        p.events = POLLIN;
        p.revents = 0;
        const int r = poll(&p, 1, kHostBytesTimeoutMs);
        if (r < 0 && errno == EINTR) {
            continue;
        }
        if (r == 0) {
            fprintf(stderr, "rt_hal_posix: the host wrote %llu bytes, %llu arrived within %d ms\n",
                    (unsigned long long)c->host_bytes, (unsigned long long)c->taken_bytes,
                    kHostBytesTimeoutMs);
            clock_end("serial bytes missing");
            return 0;
        }
        const uint64_t owed = c->host_bytes - c->taken_bytes;
        const size_t want = owed < sizeof buf ? (size_t)owed : sizeof buf;
        const ssize_t n = read(hal.fd_in, buf, want);
        if (n > 0) {
            c->taken_bytes += (uint64_t)n;
            line_put(buf, (size_t)n);
        } else if (n == 0 || (errno != EAGAIN && errno != EINTR)) {
            clock_end("the serial port closed");
            return 0;
        }
    }
    return 1;
}

/* Block until the host sends the next grant; take its bytes. 0 when the channel ended. */
int await_grant(void)
{
    virtual_clock *c = &hal.clk;
    uint8_t g[kGrantBytes];
    if (!recv_all(c->fd, g, sizeof g)) {
        clock_end(NULL); /* the host closed the channel: the normal end of a run */
        return 0;
    }
    const uint64_t until_us = get_u64le(g);
    const uint64_t host_bytes = get_u64le(g + 8);
    if (until_us < c->now_us || host_bytes < c->host_bytes) {
        fprintf(stderr, "rt_hal_posix: bad grant until_us=%llu host_bytes=%llu (expected at least "
                        "%llu and %llu)\n", (unsigned long long)until_us, (unsigned long long)host_bytes,
                (unsigned long long)c->now_us, (unsigned long long)c->host_bytes);
        clock_end("protocol error on the control channel");
        return 0;
    }
    c->until_us = until_us;
    c->host_bytes = host_bytes;
    c->have_grant = 1;
    hal.rec.grants++;
    return take_host_bytes();
}

/* Tell the host the grant has run: clock, byte totals, and every pin's PWM duty and level. */
void send_report(void)
{
    const virtual_clock *c = &hal.clk;
    uint8_t r[kReportBytes];
    put_u64le(r, c->now_us);
    put_u64le(r + 8, c->taken_bytes);
    put_u64le(r + 16, hal.tx_total);
    memcpy(r + 24, hal.rec.pwm_duty, RT_HAL_POSIX_PINS);
    memcpy(r + 24 + RT_HAL_POSIX_PINS, hal.rec.pin_level, RT_HAL_POSIX_PINS);
    if (!send_all(c->fd, r, sizeof r)) {
        clock_end(NULL);
    }
}

/* Lockstep idle: advance to the firmware's wake-up, the next byte's arrival or the grant's
 * end, whichever comes first; at the grant's end report and wait for the next grant. */
void clock_idle(uint32_t wake_us)
{
    virtual_clock *c = &hal.clk;
    if (hal.rec.clock_eof) {
        return;
    }
    if (!c->have_grant && !await_grant()) {
        return;
    }
    uint64_t next_us = c->until_us;
    const int32_t to_wake = (int32_t)(wake_us - (uint32_t)c->now_us);
    if (to_wake > 0 && c->now_us + (uint64_t)to_wake < next_us) {
        next_us = c->now_us + (uint64_t)to_wake;
    }
    const uint64_t arrival_us = line_next_arrival_us();
    if (arrival_us != 0 && arrival_us < next_us) {
        next_us = arrival_us > c->now_us ? arrival_us : c->now_us;
    }
    c->now_us = next_us;
    hal.rec.clock_us = c->now_us;
    line_deliver();
    if (c->now_us == c->until_us) {
        c->have_grant = 0;
        send_report();
        if (!hal.rec.clock_eof) {
            (void)await_grant();
        }
    }
}

} /* namespace */

void rt_hal_init(void)
{
    hal_start();
}

void rt_hal_posix_set_port(const char *path)
{
    hal.port = path;
}

int rt_hal_posix_parse_args(int argc, char **argv)
{
    int found = 0;
    for (int i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--port") == 0 && i + 1 < argc) {
            hal.port = argv[++i];
            found = 1;
        } else if (strncmp(argv[i], "--port=", 7) == 0) {
            hal.port = argv[i] + 7;
            found = 1;
        } else if (strcmp(argv[i], "--clock-fd") == 0 && i + 1 < argc) {
            hal.clk.arg_given = 1;
            hal.clk.arg_fd = parse_fd(argv[++i]);
        } else if (strncmp(argv[i], "--clock-fd=", 11) == 0) {
            hal.clk.arg_given = 1;
            hal.clk.arg_fd = parse_fd(argv[i] + 11);
        }
    }
    return found;
}

const rt_hal_posix_record_t *rt_hal_posix_record(void)
{
    return &hal.rec;
}

void rt_hal_serial_begin(uint32_t baud)
{
    hal_start();
    hal.rec.baud = baud;
    hal.clk.char_ns = baud ? ((uint64_t)kLineBitsPerByte * 1000000000u + baud / 2u) / baud : 0u;
    (void)lockstep();
    const char *path = hal.port;
    if (path == NULL || path[0] == '\0') {
        path = getenv("ARSSMC_SERIAL_PORT");
    }
    if (path == NULL || path[0] == '\0') {
        hal.fd_in = STDIN_FILENO;
        hal.fd_out = STDOUT_FILENO;
        hal.serial_ready = 1;
        return;
    }
    const int fd = open(path, O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (fd < 0) {
        hal.rec.serial_errno = errno;
        fprintf(stderr, "rt_hal_posix: cannot open serial port %s: %s\n", path, strerror(errno));
        return;
    }
    set_raw(fd, baud);
    hal.fd_in = fd;
    hal.fd_out = fd;
    hal.serial_ready = 1;
}

int16_t rt_hal_serial_read(void)
{
    if (lockstep()) {
        return line_pop(); /* bytes arrive in rt_hal_idle() */
    }
    if (hal.rx_pos < hal.rx_len) {
        return hal.rx_buf[hal.rx_pos++];
    }
    if (!hal.serial_ready || hal.rec.serial_eof) {
        return -1;
    }
    struct pollfd p;
    p.fd = hal.fd_in;
    p.events = POLLIN;
    p.revents = 0;
    if (poll(&p, 1, 0) <= 0) {
        return -1;
    }
    const ssize_t n = read(hal.fd_in, hal.rx_buf, sizeof(hal.rx_buf));
    if (n > 0) {
        hal.rx_len = (uint16_t)n;
        hal.rx_pos = 1;
        hal.rec.serial_rx_bytes += (uint32_t)n;
        return hal.rx_buf[0];
    }
    if (n == 0 || errno == EIO) {
        hal.rec.serial_eof = 1; /* pipe closed, or the pty's other side hung up */
    } else if (errno != EAGAIN && errno != EINTR) {
        hal.rec.serial_errno = errno;
    }
    return -1;
}

void rt_hal_serial_write(const uint8_t *data, uint8_t len)
{
    if (!hal.serial_ready) {
        return;
    }
    uint8_t done = 0;
    int stalls = 0;
    while (done < len) {
        const ssize_t n = write(hal.fd_out, data + done, (size_t)(len - done));
        if (n > 0) {
            done = (uint8_t)(done + n);
            hal.rec.serial_tx_bytes += (uint32_t)n;
            hal.tx_total += (uint64_t)n;
            continue;
        }
        if (n < 0 && (errno == EAGAIN || errno == EINTR) && stalls < 50) {
            struct pollfd p;
            p.fd = hal.fd_out;
            p.events = POLLOUT;
            p.revents = 0;
            poll(&p, 1, 10);
            ++stalls;
            continue;
        }
        hal.rec.serial_errno = n < 0 ? errno : EIO;
        return; /* like a UART with nobody listening: the bytes are lost */
    }
}

/* The reserved run is a buffer of its own here; commit writes it as rt_hal_serial_write. */
uint8_t *rt_hal_serial_tx_reserve(uint8_t n)
{
    return n <= sizeof hal.tx_reserved ? hal.tx_reserved : 0;
}

uint8_t rt_hal_serial_tx_idle(void)
{
    return 1u; /* writes go straight to the port */
}

uint8_t rt_hal_serial_tx_queued(void)
{
    return 0u;
}

void rt_hal_serial_tx_commit(uint8_t k)
{
    rt_hal_serial_write(hal.tx_reserved, k);
}

uint32_t rt_hal_micros(void)
{
    if (lockstep()) {
        return (uint32_t)hal.clk.now_us;
    }
    return (uint32_t)(elapsed_ns() / 1000u);
}

uint32_t rt_hal_cycles(void)
{
    if (lockstep()) {
        return (uint32_t)(hal.clk.now_us * 16u); /* work takes no virtual time */
    }
    return (uint32_t)(elapsed_ns() * 16u / 1000u);
}

void rt_hal_idle(uint32_t wake_us)
{
    if (lockstep()) {
        clock_idle(wake_us);
        return;
    }
    const struct timespec idle = { 0, 20000L }; /* real time: a 20 us nap, then poll again */
    nanosleep(&idle, 0);
}

void rt_hal_mark_begin(uint8_t id)
{
    id &= 0x7Fu;
    hal.rec.mark_begins++;
    hal.rec.last_mark = id;
    if (id < RT_HAL_POSIX_MARKS) {
        hal.mark_start[id] = rt_hal_cycles();
    }
}

void rt_hal_mark_end(uint8_t id)
{
    id &= 0x7Fu;
    hal.rec.mark_ends++;
    hal.rec.last_mark = (uint8_t)(0x80u | id);
    if (id < RT_HAL_POSIX_MARKS) {
        hal.rec.mark_cycles[id] = rt_hal_cycles() - hal.mark_start[id];
    }
}

void rt_hal_pin_output(uint8_t pin)
{
    if (pin < RT_HAL_POSIX_PINS) {
        hal.rec.pin_is_output[pin] = 1;
    }
}

void rt_hal_pwm_write(uint8_t pin, uint8_t duty)
{
    hal.rec.pwm_writes++;
    if (pin < RT_HAL_POSIX_PINS) {
        hal.rec.pwm_duty[pin] = duty;
    }
}

void rt_hal_digital_write(uint8_t pin, uint8_t level)
{
    hal.rec.digital_writes++;
    if (pin < RT_HAL_POSIX_PINS) {
        hal.rec.pin_level[pin] = (uint8_t)(level != 0);
    }
}

#endif /* RT_HAL_POSIX */
