/* rt_hal_arduino.cpp -- rt_hal on the Arduino core (the only file that includes Arduino.h).
 *
 * Serial on the AVR is our own USART0 driver, not Arduino's HardwareSerial (whose
 * Print::write -> HardwareSerial::write path cost ~120 cycles a byte and whose ISRs 87 and
 * 136, interrupt response included): nothing here references `Serial`, so the core's
 * HardwareSerial0.o, which holds `Serial` and the USART0 vectors, is never pulled out of the
 * core library, and the ISRs in rt_hal_uart_isr.S are the only USART0 vectors. Contract,
 * ring sizes and cycle counts: rt_hal.h.
 *
 * Rings: single producer, single consumer, one slot always empty (head == tail: empty),
 * 256 bytes with 8-bit indices that wrap by themselves (loads and stores of them are atomic
 * on the AVR; all index arithmetic here is uint8_t, i.e. mod 256).
 *   RX: written by the RX ISR (head), read by rt_hal_serial_read (tail).
 *   TX: written by rt_hal_serial_write (head), drained by the UDRE ISR (tail); the ISR
 *       turns its own interrupt off when the ring runs empty, the writer turns it on after
 *       publishing bytes. Both write UCSR0B as a whole constant (one sts, no read-modify-
 *       write), and an ISR runs atomically with respect to the writer, so the interrupt is
 *       never left off with bytes waiting.
 * Lost input (RX ring full, hardware data overrun, frame error): the RX ISR records every
 * loss: the ring position of the first one since the reader last saw one, and that of the
 * latest. rt_hal_serial_read returns RT_HAL_SERIAL_LOST when the reader reaches the first;
 * the bytes from there to the latest are skipped (a frame among them may span a loss the
 * record no longer places) and RT_HAL_SERIAL_LOST is returned again at the latest, so every
 * frame that spans a loss is dropped whole and counted by the link (rt_link_input_lost ->
 * framing_errors, once per run of losses). A byte with a frame error is discarded; the byte
 * that reported a data overrun is kept (the loss is before it).
 */
#ifdef ARDUINO

#include <Arduino.h>

#include "rt_hal.h"

#if defined(__AVR__)
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

/* 256-byte rings: the ISRs need them (rt_hal_uart_isr.S checks too), and the index
 * arithmetic below is uint8_t, mod 256 */
typedef char rt_hal_rx_ring_is_256[RT_HAL_SERIAL_RX_RING == 256u ? 1 : -1];
typedef char rt_hal_tx_ring_is_256[RT_HAL_SERIAL_TX_RING == 256u ? 1 : -1];

/* UCSR0B values: receiver, transmitter and RX interrupt on; plus the UDRE interrupt
 * (the UDRE ISR writes the first, rt_hal_uart_isr.S). */
#define UCSRB_ON ((uint8_t)((1u << RXEN0) | (1u << TXEN0) | (1u << RXCIE0)))
#define UCSRB_ON_UDRIE ((uint8_t)(UCSRB_ON | (1u << UDRIE0)))

/* The driver's state, defined next to its ISRs in rt_hal_uart_isr.S (so that referencing it
 * links that object out of the library archive: the vector table's weak references alone
 * would not). Zeroed at startup (.bss). */
extern "C" {
extern volatile uint8_t rt_hal_rx_head;
extern volatile uint8_t rt_hal_rx_tail;
extern volatile uint8_t rt_hal_rx_lost;    /* a loss is recorded at rt_hal_rx_lost_at */
extern volatile uint8_t rt_hal_rx_lost_at; /* ring index of the byte after the first loss */
extern volatile uint8_t rt_hal_rx_lost_end; /* ring index of the byte after the latest loss */
extern volatile uint8_t rt_hal_rx_zero_end; /* ring index after the last 0x00 stored */
extern volatile uint8_t rt_hal_tx_head;
extern volatile uint8_t rt_hal_tx_tail;
extern uint8_t rt_hal_rx_buf[RT_HAL_SERIAL_RX_RING];
extern uint8_t rt_hal_tx_buf[RT_HAL_SERIAL_TX_RING];
}

/* The ring bytes are plain memory: keep their accesses on the right side of the index
 * loads/stores (which are volatile) -- read a slot only after seeing head pass it, publish
 * head only after the slots are written. No instruction, only an ordering constraint. */
#define RING_BARRIER() __asm__ volatile("" ::: "memory")

/* |F_CPU / (div * (ubrr + 1)) - baud| for the nearest ubrr; *ubrr_out = that ubrr. */
static uint32_t baud_error(uint32_t baud, uint8_t div, uint16_t *ubrr_out)
{
    const uint32_t step = (uint32_t)div * baud;
    uint32_t n = (F_CPU + step / 2u) / step; /* ubrr + 1, rounded */
    if (n < 1u) {
        n = 1u;
    } else if (n > 4096u) {
        n = 4096u;
    }
    *ubrr_out = (uint16_t)(n - 1u);
    const uint32_t actual = F_CPU / ((uint32_t)div * n);
    return actual > baud ? actual - baud : baud - actual;
}

void rt_hal_serial_begin(uint32_t baud)
{
    uint16_t ubrr16 = 0;
    uint16_t ubrr8 = 0;
    const uint32_t err16 = baud_error(baud, 16u, &ubrr16);
    const uint32_t err8 = baud_error(baud, 8u, &ubrr8);
    const uint8_t u2x = (uint8_t)(err8 < err16); /* equal: normal speed, 16 samples a bit */
    const uint16_t ubrr = u2x ? ubrr8 : ubrr16;

    const uint8_t sreg = SREG;
    cli();
    UCSR0B = 0;
    rt_hal_rx_head = rt_hal_rx_tail = 0;
    rt_hal_tx_head = rt_hal_tx_tail = 0;
    rt_hal_rx_lost = 0;
    rt_hal_rx_lost_end = 0;
    rt_hal_rx_zero_end = 0;
    UCSR0A = (uint8_t)(u2x ? (1u << U2X0) : 0u); /* U2X first: the baud is set by the UBRR writes */
    UBRR0H = (uint8_t)(ubrr >> 8);
    UBRR0L = (uint8_t)(ubrr & 0xFFu);
    UCSR0C = (uint8_t)((1u << UCSZ01) | (1u << UCSZ00)); /* 8N1, asynchronous */
    UCSR0B = UCSRB_ON;
    SREG = sreg;
}

/* The reader has reached the first recorded loss (tail == rt_hal_rx_lost_at): with later
 * losses recorded, skip to the latest and keep it pending (reported at the next read, where
 * tail now is), else clear the record. Interrupts off: the ISR may record another loss. */
static void rx_reach_loss(void)
{
    const uint8_t sreg = SREG;
    cli();
    const uint8_t end = rt_hal_rx_lost_end;
    if (end != rt_hal_rx_tail) {
        rt_hal_rx_tail = end;
        rt_hal_rx_lost_at = end;
    } else {
        rt_hal_rx_lost = 0;
    }
    SREG = sreg;
}

int16_t rt_hal_serial_read(void)
{
    const uint8_t t = rt_hal_rx_tail;
    const uint8_t h = rt_hal_rx_head; /* head before lost: a loss the ISR recorded before
                                       * storing a byte is seen before that byte */
    if (rt_hal_rx_lost && rt_hal_rx_lost_at == t) {
        rx_reach_loss();
        return RT_HAL_SERIAL_LOST;
    }
    if (t == h) {
        return -1;
    }
    RING_BARRIER();
    const uint8_t c = rt_hal_rx_buf[t];
    RING_BARRIER(); /* the slot is read before it is handed back to the ISR */
    rt_hal_rx_tail = (uint8_t)(t + 1u);
    return c;
}

/* Zero-copy receive (rt_hal.h). A frame is complete when the last 0x00 the ISR stored
 * (rt_hal_rx_zero_end - 1) is still in the ring: any waiting 0x00 implies that one is. After
 * 256 bytes without a 0x00 the index can alias into the waiting bytes: a false "ready", which
 * only decodes bytes early. */
/* rt_hal_serial_rx_ready's test, shared with rt_hal_idle and inlined into both (-Os would
 * otherwise make it a call: 14 cycles more on every empty poll of poll_serial) */
static inline __attribute__((always_inline)) uint8_t rx_ready(void)
{
    const uint8_t t = rt_hal_rx_tail;
    const uint8_t waiting = (uint8_t)(rt_hal_rx_head - t);
    const uint8_t zero_at = (uint8_t)(rt_hal_rx_zero_end - 1u - t);
    return (uint8_t)(zero_at < waiting || rt_hal_rx_lost || waiting >= RT_HAL_SERIAL_RX_RING / 2u);
}

uint8_t rt_hal_serial_rx_ready(void)
{
    return rx_ready();
}

int16_t rt_hal_serial_rx_run(const uint8_t **run)
{
    const uint8_t t = rt_hal_rx_tail;
    const uint8_t h = rt_hal_rx_head; /* head before lost, as in rt_hal_serial_read */
    uint8_t n = (uint8_t)(h - t);
    if (rt_hal_rx_lost) {
        const uint8_t d = (uint8_t)(rt_hal_rx_lost_at - t);
        if (d == 0) {
            rx_reach_loss();
            return RT_HAL_SERIAL_LOST;
        }
        if (d < n) {
            n = d; /* the run ends where the bytes were lost */
        }
    }
    if ((uint8_t)(t + n) < t) {
        n = (uint8_t)(0u - t); /* the run would pass the ring's end: up to it (256 - t) */
    }
    RING_BARRIER();
    *run = &rt_hal_rx_buf[t];
    return n;
}

void rt_hal_serial_rx_consume(uint8_t n)
{
    RING_BARRIER(); /* the slots are read before they are handed back to the ISR */
    rt_hal_rx_tail = (uint8_t)(rt_hal_rx_tail + n);
}

/* With interrupts off (never the case in the generated firmware) the UDRE ISR cannot run:
 * send one byte from the ring by polling, so a full ring still drains. */
static void tx_poll_one(void)
{
    if ((SREG & (1u << SREG_I)) == 0 && (UCSR0A & (1u << UDRE0))) {
        const uint8_t t = rt_hal_tx_tail;
        if (t != rt_hal_tx_head) {
            UDR0 = rt_hal_tx_buf[t];
            rt_hal_tx_tail = (uint8_t)(t + 1u);
        }
    }
}

void rt_hal_serial_write(const uint8_t *data, uint8_t len)
{
    uint8_t h = rt_hal_tx_head;
    while (len != 0) {
        /* free slots, from one read of tail (the ISR only ever frees more) */
        uint8_t room = (uint8_t)(rt_hal_tx_tail - h - 1u);
        if (room == 0) {
            RING_BARRIER();
            rt_hal_tx_head = h; /* publish what is queued, make sure it drains, wait */
            UCSR0B = UCSRB_ON_UDRIE;
            tx_poll_one();
            continue;
        }
        /* copy the contiguous run up to the ring's end: 7 cycles a byte */
        if ((uint8_t)(h + room) < h) {
            room = (uint8_t)(0u - h); /* up to the ring's end (256 - h) */
        }
        if (room > len) {
            room = len;
        }
        len = (uint8_t)(len - room);
        h = (uint8_t)(h + room);
        uint8_t *dst = &rt_hal_tx_buf[(uint8_t)(h - room)];
        do {
            *dst++ = *data++;
        } while (--room != 0);
    }
    RING_BARRIER();
    rt_hal_tx_head = h;
    UCSR0B = UCSRB_ON_UDRIE;
}

void rt_hal_idle(uint32_t wake_us)
{
    if ((int32_t)(wake_us - micros()) <= (int32_t)RT_HAL_IDLE_GUARD_US) {
        return;
    }
    set_sleep_mode(SLEEP_MODE_IDLE);
    cli();
    if (!rx_ready()) { /* a partial frame waits for its next byte's interrupt */
        sleep_enable();
        sei();
        sleep_cpu(); /* runs before any pending interrupt: none can slip in after the check */
        sleep_disable();
    }
    sei();
}

/* The free run at head: up to the ring's end, or to the slot before tail. An empty ring
 * starts over at its beginning first (its UDRE interrupt is off then: the ISR turned it off
 * with the last byte), so a frame sent once the previous one has gone out is never split. */
uint8_t *rt_hal_serial_tx_reserve(uint8_t n)
{
    uint8_t h = rt_hal_tx_head;
    uint8_t t = rt_hal_tx_tail;
    if (t == h && h != 0) {
        const uint8_t sreg = SREG;
        cli();
        rt_hal_tx_head = rt_hal_tx_tail = 0;
        SREG = sreg;
        h = t = 0;
    }
    const uint16_t end = t > h ? (uint16_t)(t - 1u)
                               : (uint16_t)(t == 0 ? RT_HAL_SERIAL_TX_RING - 1u : RT_HAL_SERIAL_TX_RING);
    return (uint16_t)(end - h) >= n ? &rt_hal_tx_buf[h] : 0;
}

uint8_t rt_hal_serial_tx_idle(void)
{
    return (uint8_t)(rt_hal_tx_head == rt_hal_tx_tail);
}

uint8_t rt_hal_serial_tx_queued(void)
{
    return (uint8_t)(rt_hal_tx_head - rt_hal_tx_tail);
}

void rt_hal_serial_tx_commit(uint8_t k)
{
    RING_BARRIER(); /* the run is written before it is published */
    rt_hal_tx_head = (uint8_t)(rt_hal_tx_head + k); /* 8-bit index: wraps with the ring */
    UCSR0B = UCSRB_ON_UDRIE;
}

#else /* Arduino cores other than AVR: the core's Serial */

void rt_hal_idle(uint32_t wake_us)
{
    (void)wake_us;
}

void rt_hal_serial_begin(uint32_t baud)
{
    Serial.begin(baud);
}

int16_t rt_hal_serial_read(void)
{
    return (int16_t)Serial.read();
}

void rt_hal_serial_write(const uint8_t *data, uint8_t len)
{
    Serial.write(data, len);
}

uint8_t *rt_hal_serial_tx_reserve(uint8_t n)
{
    (void)n;
    return 0; /* the core's Serial has its own buffer: rt_hal_serial_write */
}

uint8_t rt_hal_serial_tx_idle(void)
{
    return (uint8_t)(Serial.availableForWrite() >= 64);
}

uint8_t rt_hal_serial_tx_queued(void)
{
    return (uint8_t)(Serial.availableForWrite() >= 64 ? 0u : 255u);
}

void rt_hal_serial_tx_commit(uint8_t k)
{
    (void)k;
}

#endif /* __AVR__ */

void rt_hal_init(void)
{
    /* Arduino's init() has already set up the timers before setup() runs. */
}

uint32_t rt_hal_micros(void)
{
    return micros();
}

uint32_t rt_hal_cycles(void)
{
    /* micros() advances in 4 us steps at 16 MHz: 64-cycle resolution (see rt_hal.h). */
    return micros() * (uint32_t)(F_CPU / 1000000UL);
}

void rt_hal_pin_output(uint8_t pin)
{
    pinMode(pin, OUTPUT);
}

void rt_hal_pwm_write(uint8_t pin, uint8_t duty)
{
    analogWrite(pin, duty);
}

void rt_hal_digital_write(uint8_t pin, uint8_t level)
{
    digitalWrite(pin, level ? HIGH : LOW);
}

#if !defined(__AVR__)
/* Arduino cores other than AVR: no GPIOR0, markers are no-ops. */
void rt_hal_mark_begin(uint8_t id)
{
    (void)id;
}

void rt_hal_mark_end(uint8_t id)
{
    (void)id;
}
#endif

#endif /* ARDUINO */
