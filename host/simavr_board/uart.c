/*
 * uart.c: the UART side of the bridge. Bytes from the host (rxq, filled by
 * pty.c) are fed into USART0 one per frame time (11 bit times, as simavr
 * counts 8N1) and only while the UART can take one: XON, its receiver on
 * (simavr silently drops bytes otherwise) and room in its input FIFO, so no
 * byte is ever dropped. A byte the host asked to corrupt (FRAMEERR) arrives
 * with a frame error. Bytes the firmware sends are queued in txq for the pty.
 */
#include "board.h"

static int uart_can_take(board_t *b)
{
	avr_t *avr = b->avr;
	if (b->xoff)
		return 0;
	if (!(avr->data[UCSR0B_ADDR] & RXEN0_MASK))
		return 0;   /* simavr silently drops bytes while the receiver is off */
	if (b->uart) {
		uart_fifo_t *f = &b->uart->input;
		if (((f->write + 1) & (uart_fifo_fifo_size - 1)) == f->read)
			return 0;
	}
	return 1;
}

static avr_cycle_count_t feed_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
	board_t *b = param;
	if (!b->rxq.len || !uart_can_take(b)) {
		b->feeding = 0;
		return 0;
	}
	uint32_t c = b->rxq.buf[b->rxq.head];
	bq_drop(&b->rxq, 1);
	if (b->rx_fed == b->fe_at) {
		c |= UART_INPUT_FE;   /* simavr sets FE0 when this byte reaches UDR0 */
		b->fe_at = UINT64_MAX;
	}
	b->rx_fed++;
	b->next_feed = avr->cycle + b->frame_cycles;
	avr_raise_irq(b->uart_irq + UART_IRQ_INPUT, c);
	if (!b->rxq.len || !uart_can_take(b)) {
		b->feeding = 0;
		return 0;
	}
	(void)when;
	return b->next_feed;
}

void feeder_kick(board_t *b)
{
	avr_t *avr = b->avr;
	if (b->feeding || !b->rxq.len || !uart_can_take(b))
		return;
	uint64_t delay = b->next_feed > avr->cycle ? b->next_feed - avr->cycle : 0;
	b->feeding = 1;
	avr_cycle_timer_register(avr, delay, feed_timer, b);
}

static void uart_out_hook(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	board_t *b = param;
	uint8_t c = (uint8_t)value;
	if (bq_push(&b->txq, &c, 1) < 0)
		logmsg("out of memory queueing TX byte");
	b->tx_bytes++;
}

static void uart_xon_hook(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)value;
	board_t *b = param;
	b->xoff = 0;
	feeder_kick(b);
}

static void uart_xoff_hook(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	board_t *b = param;
	if (value) {
		if (!b->xoff)
			b->xoff_events++;
		b->xoff = 1;
	}
}

static void ucsrb_hook(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)value;
	feeder_kick((board_t *)param);
}

static avr_uart_t *find_uart0(avr_t *avr)
{
	for (avr_io_t *io = avr->io_port; io; io = io->next)
		if (io->kind && !strcmp(io->kind, "uart") && ((avr_uart_t *)io)->name == '0')
			return (avr_uart_t *)io;
	return NULL;
}

/* find USART0 and hook its output, flow control and UCSR0B; -1 if there is none */
int uart_bridge_install(board_t *b)
{
	avr_t *avr = b->avr;
	b->uart_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), 0);
	b->uart = find_uart0(avr);
	if (!b->uart_irq)
		return -1;
	avr_irq_register_notify(b->uart_irq + UART_IRQ_OUTPUT, uart_out_hook, b);
	avr_irq_register_notify(b->uart_irq + UART_IRQ_OUT_XON, uart_xon_hook, b);
	avr_irq_register_notify(b->uart_irq + UART_IRQ_OUT_XOFF, uart_xoff_hook, b);
	avr_irq_t *ucsrb = avr_iomem_getirq(avr, UCSR0B_ADDR, NULL, AVR_IOMEM_IRQ_ALL);
	if (ucsrb)
		avr_irq_register_notify(ucsrb, ucsrb_hook, b);
	return 0;
}
