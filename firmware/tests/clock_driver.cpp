/*
 * clock_driver.cpp -- a miniature firmware loop on the POSIX HAL, for the lockstep tests
 * (tests/test_hal_lockstep.py).
 *
 *   clock_driver [--port PATH] [--clock-fd N]
 *
 * A fixed-period scheduler like the generated main's (period kPeriodUs on rt_hal_micros()):
 * every byte read is answered on the serial port with a line "B <micros> <byte>", every
 * period with "P <micros> <n>" (n = periods so far), and pin 2's PWM duty is set to n mod
 * 256 (pin 3's level to n mod 2). When idle it calls rt_hal_idle(next period). At the
 * end of the input it prints the HAL record to stderr and exits 0.
 */
#include <stdio.h>

#include "rt_hal.h"

namespace {

const uint32_t kPeriodUs = 1000u;

void say(char tag, uint32_t now_us, uint32_t value)
{
    char line[40];
    const int n = snprintf(line, sizeof line, "%c %lu %lu\n", tag, (unsigned long)now_us,
                           (unsigned long)value);
    rt_hal_serial_write((const uint8_t *)line, (uint8_t)n);
}

} /* namespace */

int main(int argc, char **argv)
{
    (void)rt_hal_posix_parse_args(argc, argv);
    rt_hal_init();
    rt_hal_serial_begin(115200);
    rt_hal_pin_output(2);
    rt_hal_pin_output(3);
    uint32_t next_us = rt_hal_micros() + kPeriodUs;
    uint32_t periods = 0;
    for (;;) {
        int busy = 0;
        for (int16_t c = rt_hal_serial_read(); c >= 0; c = rt_hal_serial_read()) {
            say('B', rt_hal_micros(), (uint32_t)c);
            busy = 1;
        }
        if ((int32_t)(rt_hal_micros() - next_us) >= 0) {
            ++periods;
            say('P', rt_hal_micros(), periods);
            rt_hal_pwm_write(2, (uint8_t)periods);
            rt_hal_digital_write(3, (uint8_t)(periods & 1u));
            next_us += kPeriodUs;
            busy = 1;
        }
        if (!busy) {
            if (rt_hal_posix_record()->serial_eof) {
                break;
            }
            rt_hal_idle(next_us);
        }
    }
    const rt_hal_posix_record_t *r = rt_hal_posix_record();
    fprintf(stderr, "end lockstep=%u clock_eof=%u clock_us=%llu grants=%lu rx=%lu dropped=%lu\n",
            (unsigned)r->lockstep, (unsigned)r->clock_eof, (unsigned long long)r->clock_us,
            (unsigned long)r->grants, (unsigned long)r->serial_rx_bytes,
            (unsigned long)r->rx_line_dropped);
    return 0;
}
