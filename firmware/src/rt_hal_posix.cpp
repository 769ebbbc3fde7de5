/*
 * rt_hal_posix.cpp -- rt_hal for a host build (Linux/POSIX), see rt_hal.h.
 *
 * The hardware is global, so is this HAL's state: one file-static struct, reachable
 * read-only through rt_hal_posix_record().
 */
#include "rt_hal.h"

#ifdef RT_HAL_POSIX

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

namespace {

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

uint32_t rt_hal_micros(void)
{
    return (uint32_t)(elapsed_ns() / 1000u);
}

uint32_t rt_hal_cycles(void)
{
    return (uint32_t)(elapsed_ns() * 16u / 1000u);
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
