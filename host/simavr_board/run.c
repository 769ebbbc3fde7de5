/*
 * run.c: running the CPU. A slice runs to an absolute cycle target in chunks
 * of CHUNK_CYCLES (1 ms), servicing the pty, watching for the parent's exit
 * and, when paced to the wall clock (REALTIME), for a command that ends the
 * slice early; a slice ends at the first instruction boundary at or after its
 * target. Targets are laid end to end (slice_target), so slices do not drift.
 * Also the board set-up simavr's reset would undo (board_configure) and what
 * every MCU reset does to the board's state (board_io_reset, run as the last
 * I/O module's reset).
 */
#include "board.h"

const char *state_name(board_t *b)
{
	if (b->capped)
		return "capped";
	switch (b->avr->state) {
	case cpu_Sleeping: return "sleeping";
	case cpu_Crashed: return "crashed";
	case cpu_Done: return "done";
	case cpu_Stopped: return "stopped";
	case cpu_Limbo: return "limbo";
	default: return "running";
	}
}

static int halted(avr_t *avr)
{
	return avr->state == cpu_Done || avr->state == cpu_Crashed ||
		avr->state == cpu_Stopped || avr->state == cpu_Limbo;
}

static avr_cycle_count_t stop_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
	(void)when;
	board_t *b = param;
	b->stop = 1;
	if (avr->state == cpu_Sleeping) {
		/* keep simavr from sleeping on past the slice end in this same
		 * avr_run() call; the state is restored after the slice */
		b->was_sleeping = 1;
		avr->state = cpu_Stopped;
	}
	return 0;
}

/* has the process that started us gone? (checked once per chunk: no orphans) */
static int parent_gone(board_t *b)
{
	if (!b->orphan && getppid() != b->ppid) {
		b->orphan = 1;
		logmsg("parent process gone, stopping");
	}
	return b->orphan;
}

/* sleeping never blocks: lockstep runs as fast as it can, REALTIME paces itself */
static void sleep_hook(avr_t *avr, avr_cycle_count_t how_long)
{
	(void)avr;
	(void)how_long;
}

/* execute up to the absolute cycle `end` (at most one CHUNK_CYCLES) */
static void run_chunk(board_t *b, uint64_t end)
{
	avr_t *avr = b->avr;
	b->stop = 0;
	b->was_sleeping = 0;
	b->chunk_end = end;
	b->in_run = 1;
	avr_cycle_timer_register(avr, end - avr->cycle, stop_timer, b);
	double tb = now_s();
	while (!b->stop && avr->cycle < end) {
		int s = avr_run(avr);
		if (b->n_prof)
			prof_step(b);
		if (s == cpu_Done || s == cpu_Crashed)
			break;
	}
	b->in_run = 0;
	b->busy_s += now_s() - tb;
	avr_cycle_timer_cancel(avr, stop_timer, b);
	if (b->was_sleeping) {
		avr->state = cpu_Sleeping;
		b->was_sleeping = 0;
	}
}

/* is a control command (or EOF) waiting on stdin? */
static int stdin_ready(void)
{
	struct pollfd p = { .fd = STDIN_FILENO, .events = POLLIN };
	return poll(&p, 1, 0) > 0 && (p.revents & (POLLIN | POLLHUP | POLLERR));
}

/*
 * Run until the absolute cycle `target`. With `realtime`, pace to the wall
 * clock and report the worst lag in *lag_max_us.
 */
void run_to(board_t *b, uint64_t target, int realtime, double *lag_max_us)
{
	avr_t *avr = b->avr;
	double t0 = now_s();
	uint64_t c0 = avr->cycle;
	int inq0 = slave_inq(b);
	uint64_t written0 = b->tx_written;

	if (b->max_cycles && target > b->max_cycles) {
		target = b->max_cycles;
		b->capped = 1;
	}
	while (avr->cycle < target && !g_signal) {
		if (halted(avr) && !(realtime && b->reset_on_open)) {
			/* a halted board still lets time pass */
			avr->cycle = target;
			break;
		}
		uint64_t end = avr->cycle + CHUNK_CYCLES;
		if (end > target)
			end = target;
		pty_service(b);
		if (parent_gone(b))
			break;
		if (realtime && stdin_ready()) {
			b->interrupted = 1;   /* a command ends a realtime slice early */
			break;
		}
		if (halted(avr))
			avr->cycle = end;   /* paced time passes until a port open resets the CPU */
		else
			run_chunk(b, end);
		if (realtime) {
			for (;;) {
				double ahead = (double)(avr->cycle - c0) / BOARD_F_CPU - (now_s() - t0);
				if (ahead <= 0) {
					if (-ahead * 1e6 > *lag_max_us)
						*lag_max_us = -ahead * 1e6;
					if (b->max_lag_us && -ahead * 1e6 > b->max_lag_us) {
						/* fell behind: go on from here rather than run fast */
						t0 -= ahead;
						b->lost_s -= ahead;
						b->reanchors++;
					}
					break;
				}
				/* wait, but pick up host bytes as they come */
				struct pollfd p[3] = {
					{ .fd = b->ptm, .events = POLLIN },
					{ .fd = STDIN_FILENO, .events = POLLIN },
					{ .fd = b->ino_fd, .events = POLLIN },
				};
				struct timespec ts = { (time_t)ahead, (long)((ahead - (time_t)ahead) * 1e9) };
				ppoll(p, b->ino_fd >= 0 ? 3 : 2, &ts, NULL);
				pty_service(b);
				if (g_signal || (p[1].revents & (POLLIN | POLLHUP)))
					break;
			}
		}
	}
	pty_drain(b, inq0, written0);
	b->wall_run_s += now_s() - t0;
	b->cycles_run += avr->cycle - c0;
}

/* board set-up that has to be (re)applied after avr_init and avr_reset */
void board_configure(board_t *b)
{
	avr_t *avr = b->avr;
	avr->sleep = sleep_hook;
	/* simavr's own batching (avr_run_one runs on until the next cycle timer or
	 * a pending interrupt); avr_cycle_timer_reset() puts it back to 1 */
	avr->run_cycle_limit = b->batch;
	for (int n = 0; n < 8; n++)
		avr_extint_set_strict_lvl_trig(avr, (uint8_t)n, 0);
	uint32_t flags = 0;
	if (avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags) == 0) {
		flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
		avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	} else {
		logmsg("cannot read USART0 flags");
	}
}

/*
 * Runs inside every avr_reset(): the RESET command and the watchdog's. The
 * reset has cleared all cycle timers (ours too) and the I/O registers; the
 * cycle count goes on (simavr does not rewind it).
 */
static void board_io_reset(avr_io_t *io)
{
	board_t *b = (board_t *)io;
	avr_t *avr = b->avr;
	b->feeding = 0;
	b->xoff = 0;
	b->next_feed = avr->cycle;
	b->begin_pending = 0;
	for (int i = 0; i < N_REGIONS; i++)
		b->reg[i].open = 0;
	for (int v = 0; v < N_VECTORS; v++)
		b->isr[v].running = 0;   /* an ISR cut short by the reset never returns */
	b->isr_depth = 0;
	for (int i = 0; i < b->n_prof; i++)
		b->prof[i].active = 0;
	stack_paint(b);
	board_configure(b);
	pins_update(b);
	b->resets++;
	if (b->in_run && b->chunk_end > avr->cycle)
		avr_cycle_timer_register(avr, b->chunk_end - avr->cycle, stop_timer, b);
	if (b->rxq.len)
		feeder_kick(b);   /* normally the firmware's RXEN write restarts it */
}

/*
 * Slices are laid end to end on absolute targets: a slice that ended a few
 * cycles late (instructions are not divisible) makes the next one shorter.
 */
uint64_t slice_target(board_t *b, uint64_t n)
{
	uint64_t t = b->target + n;
	if (t < b->target)
		t = UINT64_MAX;
	return t;
}

/*
 * avr_register_io() puts a module at the head of the list, and avr_reset() runs the
 * modules' reset callbacks in list order: ours would run first and the core modules'
 * resets would then undo board_configure() (the external-interrupt module turns strict
 * level triggering back on: a low INTn pin is then polled every cycle). At the tail it
 * runs last.
 */
static void io_register_last(avr_t *avr, avr_io_t *io)
{
	io->avr = avr;
	io->next = NULL;
	avr_io_t **tail = &avr->io_port;
	while (*tail)
		tail = &(*tail)->next;
	*tail = io;
}

/* our own I/O "module": its reset() runs on every MCU reset, after the core modules' */
void board_io_install(board_t *b)
{
	b->io.kind = "arssmc-board";
	b->io.reset = board_io_reset;
	io_register_last(b->avr, &b->io);
}
