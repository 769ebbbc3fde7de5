/*
 * uart_selftest.cpp -- the AVR serial driver (src/rt_hal_arduino.cpp, rt_hal_uart_isr.S) on the
 * emulated ATmega2560, driven by hil_tests/test_uart_driver.py (marker emulator).
 *
 * Built with avr-g++ against the Arduino core headers (the driver is the ARDUINO HAL) but only
 * rt_hal_serial_* are used, so nothing of the core is linked. Protocol on USART0:
 *   1. sends "R\n", then does not read for STALL_CYCLES while the host sends more bytes than
 *      the RX ring holds;
 *   2. reports every rt_hal_serial_read() result until the ring is empty, one token each:
 *      two hex digits for a byte, "LL" for RT_HAL_SERIAL_LOST, then "\n" (longer than the TX
 *      ring: the writer blocks while it drains);
 *   3. echoes every byte it reads from then on (a LOST would be echoed as '!').
 * Built with -DUART_SELFTEST_RUNS it reads through the zero-copy calls instead
 * (rt_hal_serial_rx_run / rt_hal_serial_rx_consume, in runs of at most 5 bytes so runs end
 * anywhere, the ring's end included), and step 2 starts with "Y" or "N" for
 * rt_hal_serial_rx_ready() (the ring is full: "Y" expected); between steps 2 and 3 it sends
 * "Q\n", then three rounds of: stall (STALL_CYCLES, while the host sends bytes), report
 * ready() as "Y" or "N", and (rounds 1 and 3) take all waiting bytes and report ready() again;
 * then "\n". The host sends a 0x00, then a frame's first bytes, then its delimiter: "YN", "N",
 * "YN" expected. Then the zero-copy send (rt_hal_serial_tx_reserve / _commit), with
 * interrupts off so the ring cannot drain meanwhile: the ring empty, a reserved run starts
 * at the ring's beginning; 200 bytes 0..199 committed there; a 60-byte run then does not fit
 * before the ring's end (none), a 55-byte one does, at 200; interrupts on, the 200 bytes go
 * out, then "T", the run offsets as hex ("00", "--" for none, "c8") and "\n". Its echo step
 * sends through a reserved run when there is one, else rt_hal_serial_write.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <stdint.h>

#include "rt_hal.h"

#include <string.h>

extern "C" uint8_t rt_hal_tx_buf[RT_HAL_SERIAL_TX_RING]; /* the driver's ring (rt_hal_uart_isr.S) */

#define STALL_CYCLES 1600000UL /* 100 ms: the host's burst has long arrived */

static void put(const char *s, uint8_t n)
{
    rt_hal_serial_write((const uint8_t *)s, n);
}

static void stall(void)
{
    for (volatile uint32_t i = 0; i < STALL_CYCLES / 8u; ++i) {
    }
}

int main(void)
{
    rt_hal_serial_begin(115200);
    sei();
    put("R\n", 2);
    stall();
    static const char kHex[] = "0123456789abcdef";
#if defined(UART_SELFTEST_RUNS)
    put(rt_hal_serial_rx_ready() ? "Y" : "N", 1);
    for (;;) {
        const uint8_t *run;
        const int16_t n = rt_hal_serial_rx_run(&run);
        if (n == 0) {
            break;
        }
        if (n == RT_HAL_SERIAL_LOST) {
            put("LL", 2);
            continue;
        }
        const uint8_t k = n > 5 ? 5u : (uint8_t)n;
        for (uint8_t i = 0; i < k; ++i) {
            const char tok[2] = {kHex[run[i] >> 4], kHex[run[i] & 0x0Fu]};
            put(tok, 2);
        }
        rt_hal_serial_rx_consume(k);
    }
    put("\n", 1);
    put("Q\n", 2);
    for (uint8_t round = 0; round < 3; ++round) {
        stall();
        put(rt_hal_serial_rx_ready() ? "Y" : "N", 1);
        if (round == 1) {
            continue; /* the frame's first bytes stay in the ring */
        }
        for (;;) {
            const uint8_t *run;
            const int16_t n = rt_hal_serial_rx_run(&run);
            if (n == 0) {
                break;
            }
            if (n > 0) {
                rt_hal_serial_rx_consume((uint8_t)n);
            }
        }
        put(rt_hal_serial_rx_ready() ? "Y" : "N", 1);
    }
    put("\n", 1);
    stall(); /* the transmit ring drains */
    cli();
    uint8_t *const first = rt_hal_serial_tx_reserve(200);
    for (uint8_t i = 0; i < 200; ++i) {
        first[i] = i;
    }
    rt_hal_serial_tx_commit(200);
    const uint8_t *const split = rt_hal_serial_tx_reserve(60);
    const uint8_t *const rest = rt_hal_serial_tx_reserve(55);
    sei();
    const uint8_t *offs[3] = {first, split, rest};
    put("T", 1);
    for (uint8_t i = 0; i < 3; ++i) {
        const uint8_t o = (uint8_t)(offs[i] - rt_hal_tx_buf);
        const char tok[2] = {offs[i] ? kHex[o >> 4] : '-', offs[i] ? kHex[o & 0x0Fu] : '-'};
        put(tok, 2);
    }
    put("\n", 1);
    for (;;) {
        const uint8_t *run;
        const int16_t n = rt_hal_serial_rx_run(&run);
        if (n > 0) {
            const uint8_t k = n > 5 ? 5u : (uint8_t)n;
            uint8_t *const dst = rt_hal_serial_tx_reserve(k);
            if (dst != 0) {
                memcpy(dst, run, k);
                rt_hal_serial_tx_commit(k);
            } else {
                rt_hal_serial_write(run, k);
            }
            rt_hal_serial_rx_consume(k);
        } else if (n == RT_HAL_SERIAL_LOST) {
            put("!", 1);
        }
    }
#else
    for (;;) {
        const int16_t c = rt_hal_serial_read();
        if (c == -1) {
            break;
        }
        char tok[2];
        if (c == RT_HAL_SERIAL_LOST) {
            tok[0] = tok[1] = 'L';
        } else {
            tok[0] = kHex[(uint8_t)c >> 4];
            tok[1] = kHex[(uint8_t)c & 0x0Fu];
        }
        put(tok, 2);
    }
    put("\n", 1);
    for (;;) {
        const int16_t c = rt_hal_serial_read();
        if (c >= 0) {
            const uint8_t b = (uint8_t)c;
            rt_hal_serial_write(&b, 1);
        } else if (c == RT_HAL_SERIAL_LOST) {
            put("!", 1);
        }
    }
#endif
}
