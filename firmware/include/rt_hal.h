/*
 * rt_hal.h -- the hardware abstraction the generated main uses.
 *
 * Two implementations, chosen at compile time:
 *   src/rt_hal_arduino.cpp  (ARDUINO defined): own USART0 driver (AVR), micros(),
 *       analogWrite/digitalWrite;
 *   src/rt_hal_posix.cpp    (neither ARDUINO nor __AVR__): serial over a file
 *       descriptor (a pty or tty path, else stdin/stdout), a clock (the wall clock, or
 *       in lockstep a virtual clock the host advances), and PWM / pin writes recorded in
 *       a struct the host build can report (RT_HAL_POSIX; see "POSIX" below).
 * The core modules (crc, cobs, link, failsafe) never call the HAL.
 *
 * Timing:
 *   rt_hal_micros()  microseconds since start, wraps after 2^32 us (71.6 min).
 *   rt_hal_cycles()  CPU cycles for step timing, wraps at 2^32; use differences.
 *                    AVR/Arduino: micros() * 16, so 64-cycle resolution (micros() steps
 *                    by 4 us) -- fine for a 5 ms period; the exact count comes from the
 *                    emulator, which timestamps the GPIOR0 markers below.
 *                    POSIX: clock nanoseconds * 16 / 1000 ("16 MHz equivalent"); in
 *                    lockstep work takes no virtual time, so step durations read 0.
 *   rt_hal_mark_begin(id) / rt_hal_mark_end(id), id in 0..127: AVR writes id, then
 *                    0x80 | id, to GPIOR0 (one `out` instruction, inlined, no Arduino
 *                    dependency); POSIX records count and the last duration in cycles.
 *
 * Serial: rt_hal_serial_begin(baud) once; rt_hal_serial_read() returns the next byte
 * (0..255), -1 when none is waiting (never blocks), or RT_HAL_SERIAL_LOST once at the
 * place where received bytes were lost (the frame in progress is damaged: hand it to
 * rt_link_input_lost()); rt_hal_serial_write() queues len bytes and never drops any:
 * it blocks while the TX ring is full. No byte is lost silently.
 * Zero-copy receive (what the generated main uses; do not mix with rt_hal_serial_read()
 * while a run is taken and not consumed):
 *   rt_hal_serial_rx_ready()     1 when there is something worth decoding: a 0x00 (a frame
 *                                delimiter) waiting, a loss pending, or the ring at least half
 *                                full; 0 otherwise (bytes may be waiting: they can wait for
 *                                their frame's delimiter). Never blocks. Never 0 with a 0x00
 *                                waiting; may be 1 early (AVR: after 256 bytes without a 0x00
 *                                the last one's ring index can alias into the waiting bytes),
 *                                which only has them decoded before their frame is complete.
 *   rt_hal_serial_rx_run(&p)     n > 0: the next n received bytes are p[0 .. n) (contiguous,
 *                                in order, unchanged until consumed); 0: none waiting;
 *                                RT_HAL_SERIAL_LOST: received bytes were lost at this point
 *                                (reported once, as by rt_hal_serial_read).
 *   rt_hal_serial_rx_consume(k)  the first k (<= n) bytes of the last run are done with; the
 *                                next run starts after them.
 *   On the AVR the run is the ring itself, up to the ring's end or a recorded loss; the RX
 *   ISR notes the ring index after each 0x00 it stores, so ready() is a few compares (an
 *   empty poll of the generated main: 24 cycles). Elsewhere ready() is always 1 and a run is
 *   one byte from rt_hal_serial_read().
 *
 * AVR serial (src/rt_hal_arduino.cpp): our own USART0 driver, Arduino's HardwareSerial is
 * not linked. 8N1; U2X chosen for the smaller baud error, normal speed on a tie:
 *     115200 -> U2X, UBRR 16 = 117,647 baud (+2.1 %, as Arduino's);  500000 -> UBRR 1, exact.
 * RX: the USART0_RX ISR puts each byte into a RT_HAL_SERIAL_RX_RING-byte (256) ring
 *     (RT_HAL_SERIAL_RX_RING - 1 usable), read by rt_hal_serial_read(). A full ring, a
 *     data overrun (DOR0) or a frame error (FE0) records a loss at that ring position
 *     (every one: the first until the reader reaches it, and the latest; the reader skips
 *     the bytes between and reports the loss at both); a byte with a frame error is dropped.
 * TX: rt_hal_serial_write() copies into a RT_HAL_SERIAL_TX_RING-byte (256) ring (one
 *     TELEMETRY plus one DIAG frame fit without blocking), drained one byte per USART0_UDRE
 *     interrupt; rt_hal_serial_tx_reserve() hands out a contiguous free run of the ring to be
 *     filled in place (an empty ring restarts at its beginning), published by
 *     rt_hal_serial_tx_commit().
 * ISR cost per byte, ATmega2560 cycles all in (5 interrupt response + 3 vector jmp + the
 * handler to reti inclusive; measured the same on the emulator): RX 45, 46 for a 0x00 (the
 * lost-byte paths longer), UDRE 35, 37 for the last byte of a burst (it turns the interrupt
 * off). Arduino's HardwareSerial took 87 and 136 (arssmc timing, same accounting).
 * The ISRs save no SREG (they use no instruction that changes it) and keep r30/r31 in
 * GPIOR1/GPIOR2: the driver owns GPIOR1 and GPIOR2 -- nothing else in the firmware may use
 * them (GPIOR0 carries the region markers above).
 * RAM: the two rings + 7 bytes of indices, + the padding before the rings (each starts at a
 * multiple of 256, the ISRs index them by the low address byte alone; < 256 bytes).
 *
 * Pins use Arduino numbering. rt_hal_pwm_write(pin, duty): duty 0..255 exactly as
 * analogWrite takes it; rt_hal_digital_write(pin, level): level 0 = low, else high.
 * Call rt_hal_pin_output(pin) once per pin before writing.
 */
#ifndef RT_HAL_H
#define RT_HAL_H

/* (also read by the driver's assembler file: plain numbers, no C above __ASSEMBLER__) */
#define RT_HAL_SERIAL_RX_RING 256 /* bytes; exactly 256 (AVR driver: 8-bit indices that wrap) */
#define RT_HAL_SERIAL_TX_RING 256 /* bytes; exactly 256 (AVR driver: 8-bit indices that wrap) */

#ifndef __ASSEMBLER__
#include <stdint.h>

#define RT_HAL_SERIAL_LOST (-2)    /* rt_hal_serial_read(): received bytes were lost here */

#if !defined(ARDUINO) && !defined(__AVR__)
#define RT_HAL_POSIX 1
#endif

#if defined(__AVR__)
#include <avr/io.h>
#endif

#ifdef __cplusplus
extern "C" {
#endif

void rt_hal_init(void);
void rt_hal_serial_begin(uint32_t baud);
int16_t rt_hal_serial_read(void);
void rt_hal_serial_write(const uint8_t *data, uint8_t len);
/* Zero-copy send: n contiguous bytes to fill, then handed over whole by
 * rt_hal_serial_tx_commit(k), k <= n (nothing else may be written to the serial port in
 * between); 0 when no such run is free now (n > RT_HAL_SERIAL_TX_RESERVE_MAX, or on the AVR
 * the ring too full, or its free space split by the ring's end): then use
 * rt_hal_serial_write. */
#define RT_HAL_SERIAL_TX_RESERVE_MAX 64u
uint8_t *rt_hal_serial_tx_reserve(uint8_t n);
void rt_hal_serial_tx_commit(uint8_t k);
/* 1 when everything written has gone out (AVR: the TX ring is empty; POSIX: always, writes
 * go straight to the port): a reply written now cannot make the next period's writes wait. */
uint8_t rt_hal_serial_tx_idle(void);
/* Bytes written and not yet gone out (AVR: in the TX ring; POSIX: 0). */
uint8_t rt_hal_serial_tx_queued(void);
#if defined(ARDUINO) && defined(__AVR__)
uint8_t rt_hal_serial_rx_ready(void);
int16_t rt_hal_serial_rx_run(const uint8_t **run);
void rt_hal_serial_rx_consume(uint8_t n);
#else
/* one byte at a time through rt_hal_serial_read(), held until consumed */
typedef struct {
    uint8_t byte;
    uint8_t held;
} rt_hal_rx_hold;
static inline rt_hal_rx_hold *rt_hal_rx_hold_slot(void)
{
    static rt_hal_rx_hold slot;
    return &slot;
}
static inline uint8_t rt_hal_serial_rx_ready(void)
{
    return 1u;
}
static inline int16_t rt_hal_serial_rx_run(const uint8_t **run)
{
    rt_hal_rx_hold *const h = rt_hal_rx_hold_slot();
    if (!h->held) {
        const int16_t c = rt_hal_serial_read();
        if (c < 0) {
            return c == RT_HAL_SERIAL_LOST ? (int16_t)RT_HAL_SERIAL_LOST : (int16_t)0;
        }
        h->byte = (uint8_t)c;
        h->held = 1u;
    }
    *run = &h->byte;
    return 1;
}
static inline void rt_hal_serial_rx_consume(uint8_t n)
{
    if (n != 0) {
        rt_hal_rx_hold_slot()->held = 0u;
    }
}
#endif
uint32_t rt_hal_micros(void);
uint32_t rt_hal_cycles(void);
void rt_hal_pin_output(uint8_t pin);
void rt_hal_pwm_write(uint8_t pin, uint8_t duty);
void rt_hal_digital_write(uint8_t pin, uint8_t level);
/* The main loop has nothing to do until rt_hal_micros() reaches wake_us (or a byte comes).
 * AVR: when wake_us is more than RT_HAL_IDLE_GUARD_US away and nothing the link decodes is
 * waiting (rt_hal_serial_rx_ready() false: a partial frame waits for its next byte), the CPU sleeps in IDLE mode until the next interrupt (timers, USART and PWM
 * keep running; timer 0 overflows every 1,024 us, so a sleep never passes wake_us and
 * inside the guard the loop polls as before: the period starts exactly as without it).
 * Saves power on a board and lets simavr skip the idle cycles. Checking the ring and
 * sleeping happen with interrupts off up to `sei; sleep` (the AVR runs the instruction
 * after sei before any interrupt), so a byte cannot arrive unseen. POSIX: real time naps
 * 20 us; lockstep advances the virtual clock (see the POSIX section). */
void rt_hal_idle(uint32_t wake_us);
#define RT_HAL_IDLE_GUARD_US 1100u

#if defined(__AVR__)
static inline void rt_hal_mark_begin(uint8_t id)
{
    GPIOR0 = (uint8_t)(id & 0x7Fu);
}
static inline void rt_hal_mark_end(uint8_t id)
{
    GPIOR0 = (uint8_t)(0x80u | id);
}
#else
void rt_hal_mark_begin(uint8_t id);
void rt_hal_mark_end(uint8_t id);
#endif

#ifdef RT_HAL_POSIX
/*
 * POSIX: real time and lockstep.
 *
 * Real time (the default): rt_hal_micros() is CLOCK_MONOTONIC since rt_hal_init();
 * rt_hal_serial_read() returns whatever the fd has; rt_hal_idle() naps 20 us.
 *
 * Lockstep (a control channel given by "--clock-fd N" or $ARSSMC_CLOCK_FD = N: fd N is
 * the firmware's end of a connected AF_UNIX stream socket the host created): time is
 * virtual, starts at 0 and moves only inside rt_hal_idle(), which the firmware's
 * main loop calls when it has nothing to do, passing the rt_hal_micros() value it next
 * needs to wake at. The host drives it with records, all little-endian:
 *   grant  (host -> firmware, 16 bytes): u64 until_us, u64 host_bytes_total
 *          "I have written host_bytes_total serial bytes in all so far; run until until_us".
 *   report (firmware -> host, 24 + 2 * RT_HAL_POSIX_PINS bytes), when the clock reaches
 *          until_us: u64 now_us, u64 rx_bytes_total (taken from the serial fd),
 *          u64 tx_bytes_total (written to it), u8 pwm_duty[pins], u8 pin_level[pins] --
 *          the state at until_us before anything the firmware does at until_us.
 * On a grant the HAL first takes from the serial fd every byte the host says it wrote
 * (a pty passes master writes to the slave asynchronously: "nothing readable" is not
 * "nothing sent"), waiting at most 5 s; it never reads beyond that count. Those bytes
 * were written at the current virtual time and go through a model of the UART line:
 * one byte per 10 bit times at the baud of rt_hal_serial_begin(), one after the other;
 * rt_hal_serial_read() returns a byte only once it has arrived. rt_hal_idle(wake)
 * advances the clock to the earliest of wake (if it lies ahead), the next byte's arrival
 * and until_us; at until_us it sends the report and blocks for the next grant. So the
 * firmware's work takes no virtual time, every deadline and byte is met exactly, and
 * a run is a function of the grants and bytes alone.
 * It never hangs: EOF or an error on the control channel, a closed serial port, bytes
 * the host announced that do not come, a grant going back in time, or a control fd that
 * is not open end lockstep: serial_eof and clock_eof are set, rt_hal_serial_read()
 * returns -1 and rt_hal_idle() returns at once, so the main loop ends.
 * The line queue holds 4096 bytes; bytes beyond that are dropped and counted
 * (rx_line_dropped), like a UART overrun. TX has no line time: what the firmware wrote
 * during a grant is on the fd when the report is sent.
 * HAL state (the port, the wall-clock origin, the virtual clock and its line queue) is
 * one file-static struct in rt_hal_posix.cpp: the hardware it stands for is global.
 */
#define RT_HAL_POSIX_PINS 70u  /* Arduino Mega pin numbers 0..69 */
#define RT_HAL_POSIX_MARKS 8u  /* marker ids with a recorded duration */

/* What the host build recorded; read it through rt_hal_posix_record(). */
typedef struct {
    uint8_t pwm_duty[RT_HAL_POSIX_PINS];  /* last duty written per pin */
    uint8_t pin_level[RT_HAL_POSIX_PINS]; /* last digital level per pin */
    uint8_t pin_is_output[RT_HAL_POSIX_PINS];
    uint32_t pwm_writes;
    uint32_t digital_writes;
    uint32_t mark_begins;
    uint32_t mark_ends;
    uint8_t last_mark;                          /* last id written, 0x80 set for an end */
    uint32_t mark_cycles[RT_HAL_POSIX_MARKS];   /* last begin..end duration per id */
    uint32_t baud;                              /* as passed to rt_hal_serial_begin */
    uint32_t serial_rx_bytes;
    uint32_t serial_tx_bytes;
    uint8_t serial_eof;                         /* the input side reached end of file */
    int serial_errno;                           /* last open/read/write error, 0 if none */
    uint8_t lockstep;                           /* a control channel was given */
    uint8_t clock_eof;                          /* lockstep ended (channel closed, error) */
    uint64_t clock_us;                          /* lockstep: virtual time */
    uint32_t grants;                            /* lockstep: grants received */
    uint32_t rx_line_dropped;                   /* lockstep: bytes lost to a full line queue */
} rt_hal_posix_record_t;

/* The serial device to open in rt_hal_serial_begin (NULL: $ARSSMC_SERIAL_PORT if set,
 * else stdin/stdout). The string must outlive the program's use of the HAL. */
void rt_hal_posix_set_port(const char *path);
/* Take "--port PATH" / "--port=PATH" and "--clock-fd N" / "--clock-fd=N" from a host
 * main's argv (call it before any other rt_hal function); other arguments are left
 * alone. Returns 1 when a port was given, 0 otherwise. */
int rt_hal_posix_parse_args(int argc, char **argv);
const rt_hal_posix_record_t *rt_hal_posix_record(void);
#endif /* RT_HAL_POSIX */

#ifdef __cplusplus
}
#endif

#endif /* !__ASSEMBLER__ */
#endif /* RT_HAL_H */
