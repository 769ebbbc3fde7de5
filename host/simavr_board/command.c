/*
 * command.c: the control channel. Text lines on stdin, exactly one reply line
 * per command on the reply channel (the original stdout, flushed; simavr's own
 * printf output goes to stderr with everything else diagnostic).
 *
 *   at start      READY pty=<path> pid=<pid> f_cpu=16000000 baud=<b>
 *                       frame_cycles=<n> pwm=<pins> dir=<pins> max_cycles=<n>
 *                       batch=<n> [boot_pc=<a> boot_end=<a> fuses=<l,h,e>]
 *                       reset_on_open=<0|1>
 *                 then the CPU is HELD until the first RUN/REALTIME.
 *   RUN <cycles> [rx=<total>]
 *                 run <cycles> more; slices are laid end to end on absolute
 *                 targets (a slice ends at the first instruction boundary at
 *                 or after its target, the next one is shorter by as much).
 *                 rx=<total>: the host has written <total> bytes to the pty
 *                 since start; wait (bounded) until all came through first.
 *                 Reply:
 *                 OK cycle=<n> state=<s> pwm=<d,..> dir=<0101..>
 *                    pwm_changed=<c,..> dir_changed=<c,..> rxq=<n> txq=<n>
 *                    rx_total=<n> tx_total=<n>
 *                 (duties printed with %.17g, "nan" for a connected channel in
 *                 a non-PWM mode; *_changed = cycle of the last change, 0 =
 *                 never; rxq = host bytes not yet fed, txq = bytes not yet on
 *                 the pty; *_total = bytes through the pty since start). Every
 *                 byte the firmware sent in the slice is readable on the pty
 *                 when the reply is written.
 *   REALTIME <s> [rx=<total>]
 *                 run <s> emulated seconds paced to the wall clock; reply as
 *                 RUN plus wall_s=<f> lag_max_us=<n> interrupted=<0|1>
 *                 opens=<n> reanchors=<n> lost_s=<f> (see --max-lag-us; totals
 *                 since start). The next command line ends the slice early
 *                 (interrupted=1; send STOP for that)
 *   STOP          OK cycle=<n> opens=<n> (no-op; ends a running REALTIME)
 *   FLASH <addr> <len>
 *                 OK addr=<a> len=<n> data=<hex>: flash bytes (byte addresses)
 *   REGIONS       OK regions=<k> unmatched=<u> [<id>:<count>:<last>:<min>:<max>:
 *                 <sum>:<wcount>:<wmin>:<wmax>:<wsum> ...]  (w* = since the
 *                 previous REGIONS; the window is reset)
 *   PAIRS         OK pairs=<k> dropped=<d> [<id>:<begin>:<end>:<isr_cycles>:
 *                 <isr_count> ...] (needs --pairs N; the buffer is emptied):
 *                 every region occurrence completed since the previous PAIRS,
 *                 in order of completion: its begin and end stamps, and the
 *                 ISR runs that took place inside it (see below)
 *   RESET         avr_reset (the pty stays, the cycle count is not rewound),
 *                 reply OK cycle=<n> resets=<k>
 *   STATS         OK cycle=<n> state=<s> key=value ... counters
 *   STACK [lo]    OK from=<lo> lowest=<a> ramend=<r> used=<n>: the lowest
 *                 address at or above <lo> (default: the --paint address)
 *                 whose byte is no longer the paint pattern 0xA5, and
 *                 used = ramend - lowest + 1 (0 if untouched): the stack's
 *                 high-water mark since start or the last reset (a pushed
 *                 byte that happens to equal 0xA5 at the very bottom would
 *                 be missed)
 *   ISR           OK vectors=<k> [<vec>:<count>:<sum>:<max>:<c0>:<s0>:<c1>:
 *                 <s1>:<c2>:<s2> ...]  per interrupt vector taken since
 *                 start: count, total and longest duration in cycles, from
 *                 the vector entry to the start of its RETI (simavr charges
 *                 5 cycles for interrupt response and RETI together; the
 *                 ATmega2560 takes 5 + 5). c0/s0: entries while a GPIOR0
 *                 region was open, c1/s1: outside regions during a profiled
 *                 call, c2/s2: neither (count and cycles)
 *   CALLS         OK calls=<k> [<pc>:<count>:<sum>:<min>:<max>:<ocount>:
 *                 <osum>:<omin>:<omax> ...]  per --profile function: calls
 *                 completed since start, cycles from the end of the CALL to
 *                 the end of the RET (interrupts included); o* = the calls
 *                 that began while no GPIOR0 region was open
 *   SNAPS         OK snaps=<k> dropped=<d> [<cycle>:<pcount>:<psum>:<c0>:<s0>:
 *                 <c1>:<s1>:<c2>:<s2> ...]  (needs --snap ID; emptied): at each
 *                 begin of region ID, the totals so far of the profiled calls
 *                 that began outside regions (count, cycles) and of the ISRs
 *                 per context as in ISR (summed over vectors)
 *   FRAMEERR N    OK rx_fed=<k>: the received byte of feed index N (0-based,
 *                 counting every byte fed to USART0 since start; N >= k) arrives
 *                 with a frame error (FE0 set with it, as a broken stop bit
 *                 gives); one such byte pending at a time
 *   QUIT          OK bye, then exit 0
 * Errors reply "ERR <reason>". <s> is running|sleeping|crashed|done|capped.
 * The process also exits 0 on stdin EOF, SIGTERM/SIGINT/SIGHUP (a running
 * slice stops within 1 ms of emulated time) and when its parent dies.
 */
#include "board.h"

static void reply_slice(board_t *b, const char *extra)
{
	FILE *o = b->ctl;
	fprintf(o, "OK cycle=%" PRIu64 " state=%s pwm=", (uint64_t)b->avr->cycle, state_name(b));
	for (int i = 0; i < b->n_pwm; i++) {
		if (isnan(b->pwm[i].duty))
			fprintf(o, "%snan", i ? "," : "");
		else
			fprintf(o, "%s%.17g", i ? "," : "", b->pwm[i].duty);
	}
	fputs(" dir=", o);
	for (int i = 0; i < b->n_dir; i++)
		fputc(b->dir[i].level ? '1' : '0', o);
	fputs(" pwm_changed=", o);
	for (int i = 0; i < b->n_pwm; i++)
		fprintf(o, "%s%" PRIu64, i ? "," : "", b->pwm[i].changed);
	fputs(" dir_changed=", o);
	for (int i = 0; i < b->n_dir; i++)
		fprintf(o, "%s%" PRIu64, i ? "," : "", b->dir[i].changed);
	fprintf(o, " rxq=%zu txq=%zu rx_total=%" PRIu64 " tx_total=%" PRIu64 "%s%s\n",
		b->rxq.len, b->txq.len, b->rx_host, b->tx_written, extra ? " " : "", extra ? extra : "");
	fflush(o);
}

void reply(board_t *b, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vfprintf(b->ctl, fmt, ap);
	va_end(ap);
	fputc('\n', b->ctl);
	fflush(b->ctl);
}

static void cmd_stats(board_t *b)
{
	uint32_t cpb = b->uart ? (uint32_t)b->uart->cycles_per_byte : 0;
	double mhz = b->busy_s > 0 ? b->cycles_run / b->busy_s / 1e6 : 0.0;
	reply(b, "OK cycle=%" PRIu64 " state=%s rx_host=%" PRIu64 " rx_fed=%" PRIu64
		" rxq=%zu tx_bytes=%" PRIu64 " txq=%zu xoff=%d xoff_events=%" PRIu64
		" frame_cycles=%" PRIu64 " uart_cycles_per_byte=%u resets=%" PRIu64
		" tx_total=%" PRIu64 " cycles_run=%" PRIu64 " busy_s=%.6f wall_run_s=%.6f emu_mhz=%.3f",
		(uint64_t)b->avr->cycle, state_name(b), b->rx_host, b->rx_fed, b->rxq.len,
		b->tx_bytes, b->txq.len, b->xoff, b->xoff_events, b->frame_cycles, cpb,
		b->resets, b->tx_written, b->cycles_run, b->busy_s, b->wall_run_s, mhz);
}

static void cmd_reset(board_t *b)
{
	avr_t *avr = b->avr;
	avr_reset(avr);             /* calls board_io_reset */
	b->target = avr->cycle;
	b->capped = 0;
	pty_service(b);
	reply(b, "OK cycle=%" PRIu64 " resets=%" PRIu64, (uint64_t)avr->cycle, b->resets);
}

/* returns 1 to quit */
int command(board_t *b, char *line)
{
	char *cmd = strtok(line, " \t\r");
	char *arg = strtok(NULL, " \t\r");
	char *opt = strtok(NULL, " \t\r");
	char *opt_raw = opt;
	if (!cmd)
		return 0;
	if (cmd && !strcmp(cmd, "FLASH"))
		opt = NULL;   /* FLASH <addr> <len>: the third token is its length */
	if (opt) {
		char *endp = NULL;
		if (strncmp(opt, "rx=", 3) || (strtoull(opt + 3, &endp, 10), !endp || *endp)) {
			reply(b, "ERR bad option %s", opt);
			return 0;
		}
		pty_wait_rx(b, strtoull(opt + 3, NULL, 10));
	}
	if (!strcmp(cmd, "RUN")) {
		char *endp = NULL;
		unsigned long long n = arg ? strtoull(arg, &endp, 10) : 0;
		if (!arg || !endp || *endp) {
			reply(b, "ERR RUN needs a cycle count");
			return 0;
		}
		b->target = slice_target(b, n);
		run_to(b, b->target, 0, NULL);
		reply_slice(b, NULL);
	} else if (!strcmp(cmd, "REALTIME")) {
		char *endp = NULL;
		double s = arg ? strtod(arg, &endp) : -1;
		if (!arg || !endp || *endp || !(s >= 0)) {
			reply(b, "ERR REALTIME needs seconds >= 0");
			return 0;
		}
		double lag = 0, t0 = now_s();
		b->interrupted = 0;
		b->target = slice_target(b, (uint64_t)llround(s * BOARD_F_CPU));
		run_to(b, b->target, 1, &lag);
		if (b->interrupted)
			b->target = b->avr->cycle;   /* the next slice starts from here */
		char extra[128];
		snprintf(extra, sizeof(extra), "wall_s=%.6f lag_max_us=%.0f interrupted=%d opens=%" PRIu64
			" reanchors=%" PRIu64 " lost_s=%.6f",
			now_s() - t0, lag, b->interrupted, b->opens, b->reanchors, b->lost_s);
		reply_slice(b, extra);
	} else if (!strcmp(cmd, "STOP")) {
		reply(b, "OK cycle=%" PRIu64 " opens=%" PRIu64, (uint64_t)b->avr->cycle, b->opens);
	} else if (!strcmp(cmd, "FLASH")) {
		cmd_flash(b, arg, opt_raw);
	} else if (!strcmp(cmd, "REGIONS")) {
		cmd_regions(b);
	} else if (!strcmp(cmd, "PAIRS")) {
		cmd_pairs(b);
	} else if (!strcmp(cmd, "RESET")) {
		cmd_reset(b);
	} else if (!strcmp(cmd, "STATS")) {
		cmd_stats(b);
	} else if (!strcmp(cmd, "STACK")) {
		cmd_stack(b, arg);
	} else if (!strcmp(cmd, "ISR")) {
		cmd_isr(b);
	} else if (!strcmp(cmd, "CALLS")) {
		cmd_calls(b);
	} else if (!strcmp(cmd, "SNAPS")) {
		cmd_snaps(b);
	} else if (!strcmp(cmd, "FRAMEERR")) {
		char *endp = NULL;
		unsigned long long n = arg ? strtoull(arg, &endp, 10) : 0;
		if (!arg || !endp || *endp || n < b->rx_fed) {
			reply(b, "ERR FRAMEERR needs a feed index >= %" PRIu64, b->rx_fed);
			return 0;
		}
		b->fe_at = n;
		reply(b, "OK rx_fed=%" PRIu64, b->rx_fed);
	} else if (!strcmp(cmd, "QUIT")) {
		reply(b, "OK bye");
		return 1;
	} else {
		reply(b, "ERR unknown command %s", cmd);
	}
	return 0;
}
