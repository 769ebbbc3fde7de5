/* rt_hal_uart_isr.S -- the USART0 interrupt handlers of the AVR serial driver (rt_hal_arduino.cpp).
 *
 * In assembler so they save only what they use (r24, r30, r31 and SREG; no r0/r1/RAMPZ as a
 * compiled ISR saves). The driver's rings and indices are defined here too (used by
 * rt_hal_arduino.cpp by these names), which also makes the linker take this object out of
 * the library archive; the ring sizes come from rt_hal.h. Cycle counts (ATmega2560, from the vector table's jmp
 * to reti inclusive; the CPU adds 5 of interrupt response) are in rt_hal.h. On other targets
 * this file assembles to nothing.
 */
#if defined(__AVR__) && defined(ARDUINO)

#include <avr/io.h>
#include "rt_hal.h"

#define RX_MASK (RT_HAL_SERIAL_RX_RING - 1)
#define TX_MASK (RT_HAL_SERIAL_TX_RING - 1)
#define UCSRB_ON ((1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0))

#if (RT_HAL_SERIAL_RX_RING & RX_MASK) || RT_HAL_SERIAL_RX_RING > 128 || \
    (RT_HAL_SERIAL_TX_RING & TX_MASK) || RT_HAL_SERIAL_TX_RING > 128
#error "ring sizes must be powers of two up to 128"
#endif

    .section .bss.rt_hal_uart, "aw", @nobits
    .global __do_clear_bss                 /* .bss is zeroed by the startup code */
    .global rt_hal_rx_head, rt_hal_rx_tail, rt_hal_rx_lost, rt_hal_rx_lost_at
    .global rt_hal_tx_head, rt_hal_tx_tail, rt_hal_rx_buf, rt_hal_tx_buf, rt_hal_rx_zero_end
rt_hal_rx_head:    .skip 1                 /* next slot the RX ISR fills */
rt_hal_rx_tail:    .skip 1                 /* next slot the reader takes */
rt_hal_rx_lost:    .skip 1                 /* 1: a loss is recorded at rt_hal_rx_lost_at */
rt_hal_rx_lost_at: .skip 1
rt_hal_rx_zero_end: .skip 1                /* the slot after the last 0x00 stored */
rt_hal_tx_head:    .skip 1                 /* next slot the writer fills */
rt_hal_tx_tail:    .skip 1                 /* next slot the UDRE ISR sends */
rt_hal_rx_buf:     .skip RT_HAL_SERIAL_RX_RING
rt_hal_tx_buf:     .skip RT_HAL_SERIAL_TX_RING
    .type rt_hal_rx_buf, @object
    .size rt_hal_rx_buf, RT_HAL_SERIAL_RX_RING
    .type rt_hal_tx_buf, @object
    .size rt_hal_tx_buf, RT_HAL_SERIAL_TX_RING

    .section .text.rt_hal_uart_isr, "ax", @progbits

/* USART0 receive complete. The byte goes into slot head (always free: one slot is kept
 * empty); head advances unless it would then equal tail (ring full: the byte is lost and
 * the loss recorded); a stored 0x00 (a frame delimiter) also sets rt_hal_rx_zero_end to the
 * new head, so the reader knows a frame is complete without looking at the bytes. FE0/DOR0
 * are read before UDR0 (valid until it is read). */
    .global USART0_RX_vect
    .type USART0_RX_vect, @function
USART0_RX_vect:
    push r24
    in r24, _SFR_IO_ADDR(SREG)
    push r24
    push r30
    push r31
    lds r24, _SFR_MEM_ADDR(UCSR0A)
    andi r24, (1 << FE0) | (1 << DOR0)
    brne .Lrx_error
    lds r24, _SFR_MEM_ADDR(UDR0)
.Lrx_store:                             /* r24 = the byte */
    lds r30, rt_hal_rx_head
    ldi r31, 0
    subi r30, lo8(-(rt_hal_rx_buf))
    sbci r31, hi8(-(rt_hal_rx_buf))
    st Z, r24
    subi r30, lo8(rt_hal_rx_buf)        /* back to the index (low-byte arithmetic) */
    inc r30
    andi r30, RX_MASK
    lds r31, rt_hal_rx_tail
    cp r30, r31
    breq .Lrx_full
    sts rt_hal_rx_head, r30
    tst r24
    brne .Lrx_done
    sts rt_hal_rx_zero_end, r30
.Lrx_done:
    pop r31
    pop r30
    pop r24
    out _SFR_IO_ADDR(SREG), r24
    pop r24
    reti
.Lrx_error:                             /* frame error or data overrun: record the loss at */
    rcall .Lrx_record_loss              /* head, then drop the byte (FE) or keep it (DOR) */
    andi r24, (1 << FE0)
    lds r24, _SFR_MEM_ADDR(UDR0)        /* read it in any case: clears RXC0 */
    brne .Lrx_done
    rjmp .Lrx_store
.Lrx_full:                              /* the byte is lost */
    rcall .Lrx_record_loss
    rjmp .Lrx_done
/* rt_hal_rx_lost_at = head, rt_hal_rx_lost = 1, unless a loss is already pending (the
 * reader has not reached it yet: keep the first). Clobbers r30; r24 and flags kept. */
.Lrx_record_loss:
    in r31, _SFR_IO_ADDR(SREG)
    lds r30, rt_hal_rx_lost
    tst r30
    brne 1f
    lds r30, rt_hal_rx_head
    sts rt_hal_rx_lost_at, r30
    ldi r30, 1
    sts rt_hal_rx_lost, r30
1:  out _SFR_IO_ADDR(SREG), r31
    ret
    .size USART0_RX_vect, . - USART0_RX_vect

/* USART0 data register empty: send tx_buf[tail]; the ring then empty, turn this interrupt
 * off (UCSR0B written whole; the writer sets UDRIE0 again after publishing bytes). */
    .global USART0_UDRE_vect
    .type USART0_UDRE_vect, @function
USART0_UDRE_vect:
    push r24
    in r24, _SFR_IO_ADDR(SREG)
    push r24
    push r30
    push r31
    lds r30, rt_hal_tx_tail
    ldi r31, 0
    subi r30, lo8(-(rt_hal_tx_buf))
    sbci r31, hi8(-(rt_hal_tx_buf))
    ld r24, Z
    sts _SFR_MEM_ADDR(UDR0), r24
    subi r30, lo8(rt_hal_tx_buf)
    inc r30
    andi r30, TX_MASK
    sts rt_hal_tx_tail, r30
    lds r24, rt_hal_tx_head
    cp r30, r24
    brne 1f
    ldi r24, UCSRB_ON
    sts _SFR_MEM_ADDR(UCSR0B), r24
1:  pop r31
    pop r30
    pop r24
    out _SFR_IO_ADDR(SREG), r24
    pop r24
    reti
    .size USART0_UDRE_vect, . - USART0_UDRE_vect

#endif /* __AVR__ && ARDUINO */
