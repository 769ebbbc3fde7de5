/* rt_hal_uart_isr.S -- the USART0 interrupt handlers of the AVR serial driver (rt_hal_arduino.cpp).
 *
 * In assembler so they do as little as possible. They use only instructions that leave SREG
 * alone (lds/sts, ld/st with Z+, ldi, in/out, push/pop, cpse, sbrc, rjmp/rcall/ret), so SREG
 * is not saved at all; r30/r31 are saved in GPIOR1/GPIOR2 (reserved for this driver, see
 * rt_hal.h; the handlers do not nest, so they share them), r24 on the stack. The rings are
 * 256 bytes, each aligned to 256: a slot's address is (hi8(ring), index), so `st Z+` / `ld Z+`
 * both move the byte and advance the index, and the index wraps 255 -> 0 by itself (only r30
 * is stored back; the carry into r31 at the wrap does not matter).
 * The driver's rings and indices are defined here too (used by rt_hal_arduino.cpp by these
 * names), which also makes the linker take this object out of the library archive; the ring
 * sizes come from rt_hal.h. Cycle counts (ATmega2560, from the vector table's jmp to reti
 * inclusive; the CPU adds 5 of interrupt response) are in rt_hal.h. On other targets this
 * file assembles to nothing.
 */
#if defined(__AVR__) && defined(ARDUINO)

#include <avr/io.h>
#include "rt_hal.h"

#define UCSRB_ON ((1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0))

#if RT_HAL_SERIAL_RX_RING != 256 || RT_HAL_SERIAL_TX_RING != 256
#error "the ISRs need 256-byte rings (8-bit indices that wrap by themselves)"
#endif

    .section .bss.rt_hal_uart, "aw", @nobits
    .global __do_clear_bss                 /* .bss is zeroed by the startup code */
    .global rt_hal_rx_head, rt_hal_rx_tail, rt_hal_rx_lost, rt_hal_rx_lost_at, rt_hal_rx_lost_end
    .global rt_hal_tx_head, rt_hal_tx_tail, rt_hal_rx_zero_end
rt_hal_rx_head:    .skip 1                 /* next slot the RX ISR fills */
rt_hal_rx_tail:    .skip 1                 /* next slot the reader takes */
rt_hal_rx_lost:    .skip 1                 /* 0, or 1: a loss is recorded at rt_hal_rx_lost_at */
rt_hal_rx_lost_at: .skip 1                 /* ring index of the first loss not yet reached */
rt_hal_rx_lost_end: .skip 1                /* ring index of the latest loss */
rt_hal_rx_zero_end: .skip 1                /* the slot after the last 0x00 stored */
rt_hal_tx_head:    .skip 1                 /* next slot the writer fills */
rt_hal_tx_tail:    .skip 1                 /* next slot the UDRE ISR sends */

    .section .bss.rt_hal_uart_rings, "aw", @nobits
    .p2align 8                             /* the section, so each ring, starts at a multiple of 256 */
    .global rt_hal_rx_buf, rt_hal_tx_buf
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
 * are read before UDR0 (valid until it is read). 45 cycles all in, 46 for a 0x00 (emulator). */
    .global USART0_RX_vect
    .type USART0_RX_vect, @function
USART0_RX_vect:
    out _SFR_IO_ADDR(GPIOR1), r30
    out _SFR_IO_ADDR(GPIOR2), r31
    push r24
    lds r30, _SFR_MEM_ADDR(UCSR0A)
    sbrc r30, FE0
    rjmp .Lrx_error
    sbrc r30, DOR0
    rjmp .Lrx_error
    lds r24, _SFR_MEM_ADDR(UDR0)
.Lrx_store:                             /* r24 = the byte */
    lds r30, rt_hal_rx_head
    ldi r31, hi8(rt_hal_rx_buf)
    st Z+, r24                          /* r30 = head + 1 (mod 256) */
    lds r31, rt_hal_rx_tail
    cpse r30, r31
    rjmp .Lrx_kept
    rcall .Lrx_record_loss              /* ring full: the byte is lost, head stays */
    rjmp .Lrx_done
.Lrx_kept:
    sts rt_hal_rx_head, r30
    ldi r31, 0                          /* (r1 need not be 0 here) */
    cpse r24, r31
    rjmp .Lrx_done
    sts rt_hal_rx_zero_end, r30
.Lrx_done:
    pop r24
    in r31, _SFR_IO_ADDR(GPIOR2)
    in r30, _SFR_IO_ADDR(GPIOR1)
    reti
.Lrx_error:                             /* frame error or data overrun (r30 = UCSR0A): record */
    rcall .Lrx_record_loss              /* the loss at head, then drop the byte (FE) or keep */
    lds r24, _SFR_MEM_ADDR(UDR0)        /* it (DOR); read it in any case: clears RXC0 */
    sbrc r30, FE0
    rjmp .Lrx_done
    rjmp .Lrx_store
/* Every loss is recorded: rt_hal_rx_lost_end = head always; rt_hal_rx_lost_at = head and
 * rt_hal_rx_lost = 1 too unless a loss is already pending (the reader has not reached it
 * yet: the first is kept, and the reader drops everything from it to the latest one).
 * Clobbers r31 only. */
.Lrx_record_loss:
    lds r31, rt_hal_rx_head
    sts rt_hal_rx_lost_end, r31
    lds r31, rt_hal_rx_lost
    sbrc r31, 0
    ret
    lds r31, rt_hal_rx_head
    sts rt_hal_rx_lost_at, r31
    ldi r31, 1
    sts rt_hal_rx_lost, r31
    ret
    .size USART0_RX_vect, . - USART0_RX_vect

/* USART0 data register empty: send tx_buf[tail]; the ring then empty, turn this interrupt
 * off (UCSR0B written whole; the writer sets UDRIE0 again after publishing bytes). 35 cycles
 * all in, 37 when it turns the interrupt off (emulator). */
    .global USART0_UDRE_vect
    .type USART0_UDRE_vect, @function
USART0_UDRE_vect:
    out _SFR_IO_ADDR(GPIOR1), r30
    out _SFR_IO_ADDR(GPIOR2), r31
    push r24
    lds r30, rt_hal_tx_tail
    ldi r31, hi8(rt_hal_tx_buf)
    ld r24, Z+                          /* r30 = tail + 1 (mod 256) */
    sts _SFR_MEM_ADDR(UDR0), r24
    sts rt_hal_tx_tail, r30
    lds r31, rt_hal_tx_head
    cpse r30, r31
    rjmp 1f
    ldi r24, UCSRB_ON
    sts _SFR_MEM_ADDR(UCSR0B), r24
1:  pop r24
    in r31, _SFR_IO_ADDR(GPIOR2)
    in r30, _SFR_IO_ADDR(GPIOR1)
    reti
    .size USART0_UDRE_vect, . - USART0_UDRE_vect

#endif /* __AVR__ && ARDUINO */
