/*
 * arssmc-board: an emulated Arduino Mega ADK (ATmega2560 at 16 MHz) for the
 * host-in-the-loop rig, built on libsimavr 1.6.
 *
 * Usage:
 *   arssmc-board [--baud N] [--pwm P,P,..] [--dir P,P,..] [--max-cycles N]
 *                [--pairs N] [--batch N] [--paint ADDR] [--profile PC,..]
 *                [--snap ID] [--verbose N] firmware.elf
 *   arssmc-board --bootloader HEX [--fuses L,H,E] [--reset-on-open] [...] [firmware.elf]
 *
 *   --baud N        line rate for pacing host bytes (default 115200)
 *   --pwm P,..      Arduino Mega pins 2..13, 44..46 whose duty is reported
 *   --dir P,..      Arduino Mega digital pins 0..69 whose PORT bit is reported
 *   --max-cycles N  safety cap on emulated cycles (state "capped" once reached)
 *   --pairs N       keep up to N completed region occurrences for PAIRS
 *   --batch N       simavr run_cycle_limit (1 = stock, one instruction per call)
 *   --paint ADDR    stack painting: fill data addresses ADDR..RAMEND with
 *                   0xA5 before the CPU first runs and at every reset (pass
 *                   the firmware's end of .bss/.noinit, e.g. __heap_start)
 *   --profile PC,.. time every call of the functions at these byte
 *                   addresses (at most 8; needs --batch 1)
 *   --snap ID       at every begin of region ID, record the cumulative ISR and
 *                   call counters (for SNAPS; buffer size as --pairs, 4096 if 0)
 *   --verbose N     simavr log level on stderr (default 2 = errors; at most 200
 *                   simavr messages are printed)
 *   --bootloader HEX  put this boot loader image (Intel hex) into flash and
 *                   reset into it as the fuses say; the application section is
 *                   erased (0xFF) unless a firmware ELF is given too. The Mega
 *                   ADK's: Arduino's stk500v2/stk500boot_v2_mega2560.hex
 *   --fuses L,H,E   fuse bytes (default the Mega ADK's 0xFF,0xD8,0xFD: BOOTRST
 *                   programmed, boot section 4096 words at byte 0x3E000)
 *   --max-lag-us N  REALTIME: when the emulator has fallen more than N us behind
 *                   the wall clock (a starved host), go on from there instead of
 *                   running fast to catch up, as a real board's clock never runs
 *                   fast (0 = always catch up; reply: reanchors=, lost_s=)
 *   --reset-on-open reset the MCU whenever another process opens the pty, as
 *                   the Mega's USB bridge does on the DTR pulse of an open
 *                   (a pty has no modem lines; the open is seen with inotify)
 *
 * The board
 *   - bridges USART0 to a pseudo-terminal of its own (one per process);
 *     bytes from the host are fed at the line's frame time (11 bit times per
 *     byte, as simavr counts 8N1) and only while the UART says XON (and its
 *     receiver is on), so no byte is ever dropped; bytes the firmware sends go
 *     to the pty;
 *   - recovers the PWM duty of Arduino Mega pins 2..13 and 44..46 from timer
 *     and port registers (simavr does not toggle phase-correct PWM pins);
 *   - reports the level of digital "direction" pins from their PORT bits;
 *   - time-stamps code regions the firmware marks through GPIOR0
 *     (v = 1..127 begins region v, 0x80|v ends it, 0 is ignored; the
 *     firmware must not use GPIOR0 for anything else).
 *
 * Control channel: text lines on stdin, exactly one reply line per command
 * on stdout (flushed). Diagnostics go to stderr only; stdout is reserved for
 * replies (simavr's own printf output is redirected to stderr).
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
 *
 * A region's duration is end stamp minus begin stamp, where the begin stamp is
 * the cycle at which the begin-marker instruction completed and the end stamp
 * the cycle at which the end-marker instruction started: exactly the cycles
 * spent between the two marker writes (interrupts included).
 *
 * ISR runs inside a region occurrence (PAIRS <isr_cycles>, <isr_count>): an
 * ISR run belongs to every occurrence that was open when the CPU entered the
 * ISR (its begin stamp at or before the entry) and is still open at the RETI;
 * regions nest, so a run inside a phase also belongs to the enclosing step.
 * Only outermost runs are counted (an ISR entered while another one runs, if
 * the firmware ever re-enables interrupts inside one, is already part of the
 * outer run's duration). <isr_cycles> sums their durations as ISR times them
 * (vector entry to the start of RETI), <isr_count> counts them; simavr charges
 * each run another 5 cycles (response + RETI) that are in the region's
 * duration but not in <isr_cycles>, so the region's own code took
 *   (end - begin) - <isr_cycles> - 5 * <isr_count>
 * cycles. Runs are attributed by their entry context, as the ISR command's
 * c0 is: a run that began before an occurrence opened is not counted in it
 * (only an ISR writing GPIOR0 itself could open or end a region mid-run), and
 * no ISR is entered between a begin marker and its stamp (simavr completes
 * the instruction and runs its cycle timers, which stamp the begin, before it
 * services interrupts), so every outermost run counted in c0 is counted in
 * the occurrences open at its entry.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <poll.h>
#include <sys/inotify.h>
#include <sys/ioctl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>
#include <sim_irq.h>
#include <sim_cycle_timers.h>
#include <sim_hex.h>
#include <avr_uart.h>
#include <avr_extint.h>

#define BOARD_F_CPU 16000000u
#define BOARD_MCU "atmega2560"
#define CHUNK_CYCLES 16000u        /* I/O service interval inside a slice: 1 ms */
#define MAX_PINS 32
#define N_REGIONS 128
#define GPIOR0_ADDR 0x3E           /* data address of I/O 0x1E */
#define UCSR0B_ADDR 0xC1
#define RXEN0_MASK 0x10
#define TX_DRAIN_IDLE_MS 250       /* give up draining when the host reads nothing */
#define TX_VISIBLE_MS 100          /* longest wait for written bytes to reach the slave */
#define N_TTY_FULL 4095            /* a full line-discipline read buffer (Linux N_TTY) */
#define RX_WAIT_MS 2000            /* longest wait for bytes the host says it wrote */
#define STACK_PATTERN 0xA5         /* --paint fill byte */
#define N_VECTORS 64
#define MAX_PROFILE 8
#define SPL_ADDR 0x5D
#define SPH_ADDR 0x5E
/* Arduino Mega ADK fuses and lock bits (boards.txt: megaADK.bootloader.*) */
#define MEGA_ADK_LFUSE 0xFF
#define MEGA_ADK_HFUSE 0xD8        /* BOOTSZ = 4096 words, BOOTRST programmed */
#define MEGA_ADK_EFUSE 0xFD
#define MEGA_ADK_LOCK 0x0F

/* ------------------------------------------------------------------ */
/* byte queue (grows, never drops)                                     */

typedef struct {
	uint8_t *buf;
	size_t head, len, cap;
} bq_t;

static int bq_reserve(bq_t *q, size_t extra)
{
	if (q->head + q->len + extra <= q->cap)
		return 0;
	if (q->head > 0) {
		memmove(q->buf, q->buf + q->head, q->len);
		q->head = 0;
		if (q->len + extra <= q->cap)
			return 0;
	}
	size_t ncap = q->cap ? q->cap : 4096;
	while (ncap < q->len + extra)
		ncap *= 2;
	uint8_t *nb = realloc(q->buf, ncap);
	if (!nb)
		return -1;
	q->buf = nb;
	q->cap = ncap;
	return 0;
}

static int bq_push(bq_t *q, const uint8_t *d, size_t n)
{
	if (bq_reserve(q, n) < 0)
		return -1;
	memcpy(q->buf + q->head + q->len, d, n);
	q->len += n;
	return 0;
}

static uint8_t *bq_tail_space(bq_t *q, size_t want)
{
	if (bq_reserve(q, want) < 0)
		return NULL;
	return q->buf + q->head + q->len;
}

static void bq_drop(bq_t *q, size_t n)
{
	q->head += n;
	q->len -= n;
	if (!q->len)
		q->head = 0;
}

/* ------------------------------------------------------------------ */
/* Arduino Mega pin map (variants/mega/pins_arduino.h)                 */

/* data-space address of PORTx for the port letters used by the Mega */
static uint16_t port_addr(char port)
{
	switch (port) {
	case 'A': return 0x22;
	case 'B': return 0x25;
	case 'C': return 0x28;
	case 'D': return 0x2B;
	case 'E': return 0x2E;
	case 'F': return 0x31;
	case 'G': return 0x34;
	case 'H': return 0x102;
	case 'J': return 0x105;
	case 'K': return 0x108;
	case 'L': return 0x10B;
	}
	return 0;
}

/* digital pin -> port letter and bit, pins 0..69 */
static const char *const mega_pins[70] = {
	"E0", "E1", "E4", "E5", "G5", "E3", "H3", "H4", "H5", "H6",   /* 0-9 */
	"B4", "B5", "B6", "B7", "J1", "J0", "H1", "H0", "D3", "D2",   /* 10-19 */
	"D1", "D0", "A0", "A1", "A2", "A3", "A4", "A5", "A6", "A7",   /* 20-29 */
	"C7", "C6", "C5", "C4", "C3", "C2", "C1", "C0", "D7", "G2",   /* 30-39 */
	"G1", "G0", "L7", "L6", "L5", "L4", "L3", "L2", "L1", "L0",   /* 40-49 */
	"B3", "B2", "B1", "B0", "F0", "F1", "F2", "F3", "F4", "F5",   /* 50-59 */
	"F6", "F7", "K0", "K1", "K2", "K3", "K4", "K5", "K6", "K7",   /* 60-69 */
};

typedef struct {
	int is16;
	uint16_t tccra, tccrb;
	uint16_t ocr[3];   /* low byte address of OCRnA/B/C (8-bit timers: the register) */
	uint16_t icr;      /* low byte of ICRn, 0 for 8-bit timers */
} timer_desc_t;

static const timer_desc_t timers[6] = {
	[0] = { 0, 0x44, 0x45, { 0x47, 0x48, 0 }, 0 },
	[1] = { 1, 0x80, 0x81, { 0x88, 0x8A, 0x8C }, 0x86 },
	[2] = { 0, 0xB0, 0xB1, { 0xB3, 0xB4, 0 }, 0 },
	[3] = { 1, 0x90, 0x91, { 0x98, 0x9A, 0x9C }, 0x96 },
	[4] = { 1, 0xA0, 0xA1, { 0xA8, 0xAA, 0xAC }, 0xA6 },
	[5] = { 1, 0x120, 0x121, { 0x128, 0x12A, 0x12C }, 0x126 },
};

/* PWM pin -> timer and channel (digital_pin_to_timer_PGM) */
static int pwm_pin_timer(int pin, int *timer, int *channel)
{
	static const struct { int pin, timer, ch; } map[] = {
		{ 2, 3, 1 }, { 3, 3, 2 }, { 4, 0, 1 }, { 5, 3, 0 }, { 6, 4, 0 },
		{ 7, 4, 1 }, { 8, 4, 2 }, { 9, 2, 1 }, { 10, 2, 0 }, { 11, 1, 0 },
		{ 12, 1, 1 }, { 13, 0, 0 }, { 44, 5, 2 }, { 45, 5, 1 }, { 46, 5, 0 },
	};
	for (size_t i = 0; i < sizeof(map) / sizeof(map[0]); i++)
		if (map[i].pin == pin) {
			*timer = map[i].timer;
			*channel = map[i].ch;
			return 0;
		}
	return -1;
}

/* ------------------------------------------------------------------ */
/* board state                                                         */

typedef struct {
	int pin;
	int timer, ch;
	uint16_t port;
	uint8_t mask;
	double duty;
	uint64_t changed;      /* cycle of the last change, 0 = never */
} pwm_pin_t;

typedef struct {
	int pin;
	uint16_t port;
	uint8_t mask;
	int level;
	uint64_t changed;
} dir_pin_t;

typedef struct {
	int open;
	uint64_t begin;
	uint64_t isr_cycles, isr_count;   /* outermost ISR runs inside the open occurrence */
	uint64_t count, last, min, max, sum;
	uint64_t wcount, wmin, wmax, wsum;
} region_t;

/* one completed region occurrence (PAIRS) */
typedef struct {
	uint8_t id;
	uint64_t begin, end;
	uint64_t isr_cycles, isr_count;
} pair_t;

/* one interrupt vector's accounting (ISR command) */
typedef struct {
	uint64_t count, sum, max;
	uint64_t ctx_count[3], ctx_sum[3];   /* 0 in a region, 1 in a profiled call, 2 idle */
	uint64_t begin;
	int running, ctx;
	int outermost;                       /* entered while no other ISR ran */
} isr_acct_t;

typedef struct {
	struct board_t *b;
	uint8_t vec;
} isr_hook_t;

/* one --profile function */
typedef struct {
	uint32_t pc;                /* byte address of its entry */
	int active, outside;
	uint16_t sp0;               /* SP right after the CALL */
	uint64_t begin;
	uint64_t count, sum, min, max;
	uint64_t ocount, osum, omin, omax;
} prof_t;

/* totals at a region begin (--snap) */
typedef struct {
	uint64_t cycle, pcount, psum;
	uint64_t ctx_count[3], ctx_sum[3];
} snap_t;

typedef struct board_t {
	avr_io_t io;                /* our own "module": its reset() runs on every MCU reset */
	avr_t *avr;
	elf_firmware_t fw;
	FILE *ctl;                  /* reply channel (the original stdout) */

	int ptm, pts;               /* pty master, and a slave fd we keep open */
	char pty_path[128];
	int reset_on_open;          /* --reset-on-open: an open of the pty resets the MCU */
	int ino_fd;                 /* inotify watch on the pty slave (IN_OPEN), -1 = none */
	uint64_t opens;             /* opens of the pty seen (each one reset the MCU) */

	/* --bootloader */
	int boot;                   /* a boot loader image is in flash */
	uint32_t boot_pc;           /* reset vector from the fuses (byte address) */
	uint32_t boot_lo, boot_hi;  /* byte range the image occupies */
	uint8_t fuse[3];            /* low, high, extended */

	uint32_t baud;
	uint64_t frame_cycles;
	uint64_t max_cycles;        /* 0 = no cap */
	avr_cycle_count_t batch;    /* run_cycle_limit: cycles per avr_run() call, 1 = stock */

	/* UART bridge */
	avr_irq_t *uart_irq;        /* UART_IRQ_COUNT irqs of USART0 */
	avr_uart_t *uart;           /* the USART0 module, for its FIFO fill (may be NULL) */
	bq_t rxq;                   /* host -> board, not yet fed */
	bq_t txq;                   /* board -> host, not yet written to the pty */
	int xoff;
	int feeding;                /* feed timer armed */
	uint64_t next_feed;         /* earliest cycle the next byte may be fed */
	uint64_t rx_host, rx_fed, tx_bytes, xoff_events;
	uint64_t fe_at;             /* feed index of a byte given a frame error (UINT64_MAX: none) */
	uint64_t tx_written;        /* bytes written to the pty master */

	/* pins */
	pwm_pin_t pwm[MAX_PINS];
	int n_pwm;
	dir_pin_t dir[MAX_PINS];
	int n_dir;

	/* regions */
	region_t reg[N_REGIONS];
	uint64_t unmatched;
	int begin_pending;          /* region id whose begin stamp is due */
	pair_t *pairs;
	size_t pairs_cap, pairs_len;
	uint64_t pairs_dropped;

	/* stack painting, interrupt and call accounting */
	int paint;                  /* --paint given */
	uint16_t paint_from;
	isr_acct_t isr[N_VECTORS];
	isr_hook_t isr_hooks[N_VECTORS];
	prof_t prof[MAX_PROFILE];
	int n_prof;
	uint64_t isr_ctx_count[3], isr_ctx_sum[3];   /* over all vectors */
	int isr_depth;              /* ISR runs entered and not yet returned */
	int snap_id;                /* --snap region id, 0 = off */
	snap_t *snaps;
	size_t snaps_cap, snaps_len;
	uint64_t snaps_dropped;

	/* slice control */
	int stop;
	int was_sleeping;
	int in_run;
	int interrupted;            /* the last REALTIME slice was ended by a command */
	uint64_t max_lag_us;        /* --max-lag-us: REALTIME never catches up more than this */
	uint64_t reanchors;         /* REALTIME pacing re-anchored after falling behind */
	double lost_s;              /* wall time given up that way */
	uint64_t chunk_end;         /* the stop timer's cycle while in_run */
	uint64_t target;            /* absolute end of the last slice (no drift) */
	int capped;
	uint64_t resets;
	pid_t ppid;                 /* parent at start */
	int orphan;                 /* the parent has gone: quit */
	double busy_s;              /* wall time spent executing (no pacing, no waits) */
	double wall_run_s;
	uint64_t cycles_run;
} board_t;

static volatile sig_atomic_t g_signal;

static void on_signal(int sig)
{
	g_signal = sig;
}

static double now_s(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void logmsg(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fputs("arssmc-board: ", stderr);
	vfprintf(stderr, fmt, ap);
	fputc('\n', stderr);
	va_end(ap);
}

static int g_log_level = LOG_ERROR;

#define LOG_MAX_MESSAGES 200    /* simavr messages passed to stderr; the rest are counted */
static uint64_t g_log_count;

/* simavr's messages, at most LOG_MAX_MESSAGES of them: a program running through erased
 * flash (0xFFFF words) would otherwise log every word */
static void avr_logger(avr_t *avr, const int level, const char *fmt, va_list ap)
{
	(void)avr;
	if (level > g_log_level)
		return;
	if (++g_log_count <= LOG_MAX_MESSAGES)
		vfprintf(stderr, fmt, ap);
	else if (g_log_count == LOG_MAX_MESSAGES + 1)
		fputs("arssmc-board: further simavr messages suppressed\n", stderr);
}

/* ------------------------------------------------------------------ */
/* PWM and direction pins                                              */

static uint16_t rd16(avr_t *avr, uint16_t lo)
{
	return (uint16_t)(avr->data[lo] | (avr->data[lo + 1] << 8));
}

/*
 * Duty of one channel from the current timer registers: mode-aware TOP,
 * phase-correct duty = OCR/TOP, fast PWM duty = (OCR+1)/(TOP+1), inverted for
 * COM = 3. With the channel disconnected (COM = 0/1) the pin is a plain port
 * pin (Arduino's analogWrite(0/255) does digitalWrite): duty = PORT bit.
 * Non-PWM waveform modes with the channel connected give NaN.
 */
static double pwm_compute(avr_t *avr, const pwm_pin_t *p)
{
	const timer_desc_t *t = &timers[p->timer];
	uint8_t a = avr->data[t->tccra], b = avr->data[t->tccrb];
	int com = (a >> (6 - 2 * p->ch)) & 3;
	if (com < 2)
		return (avr->data[p->port] & p->mask) ? 1.0 : 0.0;

	uint32_t ocr, top;
	int fast;
	if (t->is16) {
		int wgm = (a & 3) | (((b >> 3) & 3) << 2);
		ocr = rd16(avr, t->ocr[p->ch]);
		switch (wgm) {
		case 1: fast = 0; top = 0xFF; break;
		case 2: fast = 0; top = 0x1FF; break;
		case 3: fast = 0; top = 0x3FF; break;
		case 5: fast = 1; top = 0xFF; break;
		case 6: fast = 1; top = 0x1FF; break;
		case 7: fast = 1; top = 0x3FF; break;
		case 8: case 10: fast = 0; top = rd16(avr, t->icr); break;
		case 9: case 11: fast = 0; top = rd16(avr, t->ocr[0]); break;
		case 14: fast = 1; top = rd16(avr, t->icr); break;
		case 15: fast = 1; top = rd16(avr, t->ocr[0]); break;
		default: return NAN;
		}
	} else {
		int wgm = (a & 3) | (((b >> 3) & 1) << 2);
		ocr = avr->data[t->ocr[p->ch]];
		switch (wgm) {
		case 1: fast = 0; top = 0xFF; break;
		case 3: fast = 1; top = 0xFF; break;
		case 5: fast = 0; top = avr->data[t->ocr[0]]; break;
		case 7: fast = 1; top = avr->data[t->ocr[0]]; break;
		default: return NAN;
		}
	}
	double d;
	if (fast) {
		if (ocr > top)
			ocr = top;
		d = (double)(ocr + 1) / (double)(top + 1);
	} else {
		if (top == 0)
			d = 0.0;
		else if (ocr >= top)
			d = 1.0;
		else
			d = (double)ocr / (double)top;
	}
	return com == 3 ? 1.0 - d : d;
}

static int same_duty(double a, double b)
{
	if (isnan(a) || isnan(b))
		return isnan(a) && isnan(b);
	return a == b;
}

static void pins_update(board_t *b)
{
	avr_t *avr = b->avr;
	for (int i = 0; i < b->n_pwm; i++) {
		double d = pwm_compute(avr, &b->pwm[i]);
		if (!same_duty(d, b->pwm[i].duty)) {
			b->pwm[i].duty = d;
			b->pwm[i].changed = avr->cycle;
		}
	}
	for (int i = 0; i < b->n_dir; i++) {
		int l = (avr->data[b->dir[i].port] & b->dir[i].mask) ? 1 : 0;
		if (l != b->dir[i].level) {
			b->dir[i].level = l;
			b->dir[i].changed = avr->cycle;
		}
	}
}

/*
 * Register-access hook. simavr raises these IRQs on reads too, so the value
 * is ignored and the derived state is recomputed from the registers. Of the
 * 16-bit OCR/ICR registers only the low-byte address is hooked: the compiler
 * writes the high byte first, and the new value counts once the low byte is
 * written, as the hardware latches it (no half-written duty is reported).
 */
static void reg_hook(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)value;
	pins_update((board_t *)param);
}

static void hook_addr(board_t *b, uint16_t addr)
{
	avr_irq_t *irq = avr_iomem_getirq(b->avr, addr, NULL, AVR_IOMEM_IRQ_ALL);
	if (!irq) {
		logmsg("cannot hook register 0x%03x", addr);
		return;
	}
	/* avr_irq_register_notify ignores a duplicate (notify, param) pair */
	avr_irq_register_notify(irq, reg_hook, b);
}

/* ------------------------------------------------------------------ */
/* regions (GPIOR0 markers)                                            */

static void snap_take(struct board_t *b);

/* a new occurrence of region id begins at cycle `begin` */
static void region_open(board_t *b, int id, uint64_t begin)
{
	region_t *r = &b->reg[id];
	r->open = 1;
	r->begin = begin;
	r->isr_cycles = r->isr_count = 0;
	if (id == b->snap_id && b->snaps)
		snap_take(b);
}

static avr_cycle_count_t region_begin_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
	(void)when;
	board_t *b = param;
	int id = b->begin_pending;
	b->begin_pending = 0;
	if (id > 0)
		region_open(b, id, avr->cycle);   /* the marker instruction has completed */
	return 0;
}

static void region_end(board_t *b, int id, uint64_t end)
{
	region_t *r = &b->reg[id];
	if (!r->open) {
		b->unmatched++;
		return;
	}
	r->open = 0;
	uint64_t d = end - r->begin;
	r->last = d;
	r->sum += d;
	if (!r->count || d < r->min)
		r->min = d;
	if (!r->count || d > r->max)
		r->max = d;
	r->count++;
	r->wsum += d;
	if (!r->wcount || d < r->wmin)
		r->wmin = d;
	if (!r->wcount || d > r->wmax)
		r->wmax = d;
	r->wcount++;
	if (b->pairs_cap) {
		if (b->pairs_len < b->pairs_cap) {
			b->pairs[b->pairs_len].id = (uint8_t)id;
			b->pairs[b->pairs_len].begin = r->begin;
			b->pairs[b->pairs_len].end = end;
			b->pairs[b->pairs_len].isr_cycles = r->isr_cycles;
			b->pairs[b->pairs_len].isr_count = r->isr_count;
			b->pairs_len++;
		} else {
			b->pairs_dropped++;
		}
	}
}

/* write-only hook on GPIOR0 (no simavr module owns this register) */
static void gpior0_write(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
	board_t *b = param;
	avr->data[addr] = v;
	int id = v & 0x7F;
	if (!id)
		return;
	if (v & 0x80) {
		if (b->begin_pending == id) {
			/* begin and end in consecutive instructions cannot happen, but be safe */
			avr_cycle_timer_cancel(avr, region_begin_timer, b);
			b->begin_pending = 0;
			region_open(b, id, avr->cycle);
		}
		region_end(b, id, avr->cycle);   /* the marker instruction starts now */
	} else {
		if (b->begin_pending)   /* a previous begin is still waiting for its instruction to finish */
			region_open(b, b->begin_pending, avr->cycle);
		b->begin_pending = id;
		avr_cycle_timer_register(avr, 0, region_begin_timer, b);
	}
}

/* ------------------------------------------------------------------ */
/* stack painting, interrupt and call accounting                       */

static int region_any_open(board_t *b)
{
	if (b->begin_pending)
		return 1;
	for (int i = 1; i < N_REGIONS; i++)
		if (b->reg[i].open)
			return 1;
	return 0;
}

static int prof_any_active(board_t *b)
{
	for (int i = 0; i < b->n_prof; i++)
		if (b->prof[i].active)
			return 1;
	return 0;
}

static void stack_paint(board_t *b)
{
	avr_t *avr = b->avr;
	if (!b->paint)
		return;
	for (uint32_t a = b->paint_from; a <= avr->ramend; a++)
		avr->data[a] = STACK_PATTERN;
}

/* an outermost ISR run entered at `entry` and lasting `d` cycles has returned:
 * it belongs to every occurrence open since before its entry */
static void region_add_isr(board_t *b, uint64_t entry, uint64_t d)
{
	for (int i = 1; i < N_REGIONS; i++) {
		region_t *r = &b->reg[i];
		if (r->open && r->begin <= entry) {
			r->isr_cycles += d;
			r->isr_count++;
		}
	}
}

/* the RUNNING irq of one vector: 1 when the CPU enters it, 0 at its RETI */
static void isr_hook(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	isr_hook_t *h = param;
	board_t *b = h->b;
	isr_acct_t *a = &b->isr[h->vec];
	uint64_t now = b->avr->cycle;
	if (value) {
		if (a->running)
			return;
		a->running = 1;
		a->begin = now;
		a->ctx = region_any_open(b) ? 0 : prof_any_active(b) ? 1 : 2;
		a->outermost = b->isr_depth == 0;
		b->isr_depth++;
		return;
	}
	if (!a->running)
		return;
	a->running = 0;
	b->isr_depth--;
	uint64_t d = now - a->begin;
	if (a->outermost)
		region_add_isr(b, a->begin, d);
	a->count++;
	a->sum += d;
	if (d > a->max)
		a->max = d;
	a->ctx_count[a->ctx]++;
	a->ctx_sum[a->ctx] += d;
	b->isr_ctx_count[a->ctx]++;
	b->isr_ctx_sum[a->ctx] += d;
}

static void snap_take(board_t *b)
{
	if (b->snaps_len >= b->snaps_cap) {
		b->snaps_dropped++;
		return;
	}
	snap_t *s = &b->snaps[b->snaps_len++];
	s->cycle = b->avr->cycle;
	s->pcount = s->psum = 0;
	for (int i = 0; i < b->n_prof; i++) {
		s->pcount += b->prof[i].ocount;
		s->psum += b->prof[i].osum;
	}
	for (int c = 0; c < 3; c++) {
		s->ctx_count[c] = b->isr_ctx_count[c];
		s->ctx_sum[c] = b->isr_ctx_sum[c];
	}
}

static void isr_hooks_install(board_t *b)
{
	avr_int_table_p t = &b->avr->interrupts;
	for (int i = 0; i < t->vector_count; i++) {
		avr_int_vector_t *v = t->vector[i];
		if (!v || v->vector >= N_VECTORS)
			continue;
		b->isr_hooks[v->vector].b = b;
		b->isr_hooks[v->vector].vec = v->vector;
		avr_irq_register_notify(v->irq + AVR_INT_IRQ_RUNNING, isr_hook, &b->isr_hooks[v->vector]);
	}
}

static uint16_t sp_get(avr_t *avr)
{
	return (uint16_t)(avr->data[SPL_ADDR] | (avr->data[SPH_ADDR] << 8));
}

/* after every instruction (--batch 1): enter/leave the profiled functions */
static void prof_step(board_t *b)
{
	avr_t *avr = b->avr;
	for (int i = 0; i < b->n_prof; i++) {
		prof_t *p = &b->prof[i];
		if (!p->active) {
			if (avr->pc == p->pc) {
				p->active = 1;
				p->sp0 = sp_get(avr);
				p->begin = avr->cycle;
				p->outside = !region_any_open(b);
			}
			continue;
		}
		if (sp_get(avr) <= p->sp0)
			continue;
		p->active = 0;   /* its RET has popped the return address */
		uint64_t d = avr->cycle - p->begin;
		if (!p->count || d < p->min)
			p->min = d;
		if (d > p->max)
			p->max = d;
		p->count++;
		p->sum += d;
		if (p->outside) {
			if (!p->ocount || d < p->omin)
				p->omin = d;
			if (d > p->omax)
				p->omax = d;
			p->ocount++;
			p->osum += d;
		}
	}
}

/* ------------------------------------------------------------------ */
/* UART bridge                                                         */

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

static void feeder_kick(board_t *b)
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

/* ------------------------------------------------------------------ */
/* pty                                                                 */

static int pty_open(board_t *b)
{
	b->ptm = posix_openpt(O_RDWR | O_NOCTTY);
	if (b->ptm < 0)
		return -1;
	if (grantpt(b->ptm) < 0 || unlockpt(b->ptm) < 0)
		return -1;
	if (ptsname_r(b->ptm, b->pty_path, sizeof(b->pty_path)) != 0)
		return -1;
	/* keep one slave fd open so the master never sees a hang-up while the
	 * host (re)opens the port; this process never reads from it */
	b->pts = open(b->pty_path, O_RDWR | O_NOCTTY);
	if (b->pts < 0)
		return -1;
	struct termios tio;
	if (tcgetattr(b->pts, &tio) == 0) {
		cfmakeraw(&tio);
		cfsetispeed(&tio, B115200);
		cfsetospeed(&tio, B115200);
		tcsetattr(b->pts, TCSANOW, &tio);
	}
	int fl = fcntl(b->ptm, F_GETFL);
	fcntl(b->ptm, F_SETFL, fl | O_NONBLOCK);
	if (b->reset_on_open) {
		/* watched after our own slave fd is open: only other processes' opens count */
		b->ino_fd = inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
		if (b->ino_fd < 0 || inotify_add_watch(b->ino_fd, b->pty_path, IN_OPEN) < 0)
			return -1;
	}
	return 0;
}

/*
 * --reset-on-open: the Mega ADK's USB bridge pulses the MCU's reset when the host opens
 * the port (DTR). A pty has no modem lines, so the open itself is the trigger: an
 * inotify IN_OPEN on the slave. Bytes still queued either way belong to the previous
 * connection and are dropped, as the host's open flushes its own buffers.
 */
static void open_reset_check(board_t *b)
{
	if (b->ino_fd < 0)
		return;
	char buf[4096] __attribute__((aligned(__alignof__(struct inotify_event))));
	int opened = 0;
	for (;;) {
		ssize_t n = read(b->ino_fd, buf, sizeof(buf));
		if (n <= 0)
			break;
		for (ssize_t off = 0; off < n;) {
			const struct inotify_event *ev = (const struct inotify_event *)(buf + off);
			if (ev->mask & IN_OPEN)
				opened++;
			off += (ssize_t)sizeof(*ev) + ev->len;
		}
	}
	if (!opened)
		return;
	b->opens += (uint64_t)opened;
	uint8_t junk[4096];
	ssize_t n;
	while ((n = read(b->ptm, junk, sizeof(junk))) > 0)
		b->rx_host += (uint64_t)n;   /* taken from the pty, never fed */
	bq_drop(&b->rxq, b->rxq.len);
	bq_drop(&b->txq, b->txq.len);
	avr_reset(b->avr);          /* calls board_io_reset */
	b->avr->state = cpu_Running;
}

/* read everything the host wrote; write what we can; returns -1 on fatal */
static void pty_service(board_t *b)
{
	open_reset_check(b);
	for (;;) {
		uint8_t *dst = bq_tail_space(&b->rxq, 4096);
		if (!dst)
			break;
		ssize_t n = read(b->ptm, dst, 4096);
		if (n > 0) {
			b->rxq.len += (size_t)n;
			b->rx_host += (uint64_t)n;
			continue;
		}
		if (n < 0 && errno == EINTR)
			continue;
		break;   /* EAGAIN, or EIO when no slave is open (cannot happen: we hold one) */
	}
	while (b->txq.len) {
		ssize_t n = write(b->ptm, b->txq.buf + b->txq.head, b->txq.len);
		if (n > 0) {
			bq_drop(&b->txq, (size_t)n);
			b->tx_written += (uint64_t)n;
			continue;
		}
		if (n < 0 && errno == EINTR)
			continue;
		break;
	}
	if (b->rxq.len)
		feeder_kick(b);
}

static int slave_inq(board_t *b)
{
	int n = 0;
	if (ioctl(b->pts, FIONREAD, &n) < 0)
		return -1;
	return n;
}

/*
 * A write to the master reaches the slave's input queue a little later (the
 * kernel pushes it from a work queue). Wait until the bytes written during
 * this slice are readable on the slave (even through FIONREAD, pyserial's
 * in_waiting), so the host reading right after the reply sees all of them.
 * poll() on a tty with no visible input runs the pending push synchronously;
 * with input already visible we wait for the queue to reach its target. The
 * wait ends early when the queue shrinks or is empty after such a flush: a
 * reader is consuming concurrently, and then there is nothing to guarantee.
 */
static void pty_publish(board_t *b, int inq0, uint64_t written0)
{
	if (inq0 < 0)
		return;
	uint64_t want = (uint64_t)inq0 + (b->tx_written - written0);
	if (!want)
		return;
	double t0 = now_s();
	int last = -1;
	for (;;) {
		struct pollfd p = { .fd = b->pts, .events = POLLIN };
		poll(&p, 1, 0);
		int q = slave_inq(b);
		if (q < 0 || (uint64_t)q >= want || q == 0 || q < last || q >= N_TTY_FULL)
			return;
		last = q;
		if ((now_s() - t0) * 1000.0 > TX_VISIBLE_MS) {
			logmsg("pty: %d of %" PRIu64 " bytes visible after %d ms", q, want, TX_VISIBLE_MS);
			return;
		}
		struct timespec ts = { 0, 20000 };
		nanosleep(&ts, NULL);
	}
}

/* before a reply: get every TX byte onto the pty, unless the host stops reading */
static void pty_drain(board_t *b, int inq0, uint64_t written0)
{
	double idle_since = now_s();
	pty_service(b);
	while (b->txq.len && !g_signal) {
		size_t before = b->txq.len;
		struct pollfd p = { .fd = b->ptm, .events = POLLOUT };
		poll(&p, 1, 20);
		pty_service(b);
		if (b->txq.len < before)
			idle_since = now_s();
		else if ((now_s() - idle_since) * 1000.0 > TX_DRAIN_IDLE_MS)
			break;
	}
	pty_publish(b, inq0, written0);
}

/*
 * Lockstep input: the host says how many bytes it has written in total; wait
 * (bounded) until they have all come out of the master, so the slice sees
 * them regardless of the kernel's delivery latency.
 */
static void pty_wait_rx(board_t *b, uint64_t rx_total)
{
	double t0 = now_s();
	pty_service(b);
	while (b->rx_host < rx_total && !g_signal) {
		if ((now_s() - t0) * 1000.0 > RX_WAIT_MS) {
			logmsg("pty: host announced %" PRIu64 " bytes, got %" PRIu64, rx_total, b->rx_host);
			break;
		}
		struct pollfd p = { .fd = b->ptm, .events = POLLIN };
		poll(&p, 1, 10);
		pty_service(b);
	}
}

/* ------------------------------------------------------------------ */
/* running                                                             */

static const char *state_name(board_t *b)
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
static void run_to(board_t *b, uint64_t target, int realtime, double *lag_max_us)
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

/* ------------------------------------------------------------------ */
/* replies                                                             */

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

static void reply(board_t *b, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vfprintf(b->ctl, fmt, ap);
	va_end(ap);
	fputc('\n', b->ctl);
	fflush(b->ctl);
}

static void cmd_regions(board_t *b)
{
	FILE *o = b->ctl;
	int k = 0;
	for (int i = 1; i < N_REGIONS; i++)
		if (b->reg[i].count)
			k++;
	fprintf(o, "OK regions=%d unmatched=%" PRIu64, k, b->unmatched);
	for (int i = 1; i < N_REGIONS; i++) {
		region_t *r = &b->reg[i];
		if (!r->count)
			continue;
		fprintf(o, " %d:%" PRIu64 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64
			":%" PRIu64 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64,
			i, r->count, r->last, r->min, r->max, r->sum,
			r->wcount, r->wcount ? r->wmin : 0, r->wcount ? r->wmax : 0, r->wsum);
		r->wcount = r->wmin = r->wmax = r->wsum = 0;
	}
	fputc('\n', o);
	fflush(o);
}

static void cmd_pairs(board_t *b)
{
	FILE *o = b->ctl;
	fprintf(o, "OK pairs=%zu dropped=%" PRIu64, b->pairs_len, b->pairs_dropped);
	for (size_t i = 0; i < b->pairs_len; i++)
		fprintf(o, " %u:%" PRIu64 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64, b->pairs[i].id,
			b->pairs[i].begin, b->pairs[i].end, b->pairs[i].isr_cycles, b->pairs[i].isr_count);
	fputc('\n', o);
	fflush(o);
	b->pairs_len = 0;
	b->pairs_dropped = 0;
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

static void cmd_stack(board_t *b, const char *arg)
{
	avr_t *avr = b->avr;
	unsigned long lo = b->paint_from;
	if (arg) {
		char *endp = NULL;
		lo = strtoul(arg, &endp, 0);
		if (!endp || *endp || lo > avr->ramend) {
			reply(b, "ERR STACK needs a data address <= %u", (unsigned)avr->ramend);
			return;
		}
	} else if (!b->paint) {
		reply(b, "ERR STACK: start the harness with --paint ADDR (or give an address)");
		return;
	}
	uint32_t a = (uint32_t)lo;
	while (a <= avr->ramend && avr->data[a] == STACK_PATTERN)
		a++;
	reply(b, "OK from=%lu lowest=%u ramend=%u used=%u", lo, (unsigned)a, (unsigned)avr->ramend,
		(unsigned)(avr->ramend + 1 - a));
}

static void cmd_isr(board_t *b)
{
	FILE *o = b->ctl;
	int k = 0;
	for (int v = 0; v < N_VECTORS; v++)
		if (b->isr[v].count)
			k++;
	fprintf(o, "OK vectors=%d", k);
	for (int v = 0; v < N_VECTORS; v++) {
		isr_acct_t *a = &b->isr[v];
		if (!a->count)
			continue;
		fprintf(o, " %d:%" PRIu64 ":%" PRIu64 ":%" PRIu64, v, a->count, a->sum, a->max);
		for (int c = 0; c < 3; c++)
			fprintf(o, ":%" PRIu64 ":%" PRIu64, a->ctx_count[c], a->ctx_sum[c]);
	}
	fputc('\n', o);
	fflush(o);
}

static void cmd_snaps(board_t *b)
{
	FILE *o = b->ctl;
	if (!b->snaps) {
		reply(b, "ERR SNAPS: start the harness with --snap ID");
		return;
	}
	fprintf(o, "OK snaps=%zu dropped=%" PRIu64, b->snaps_len, b->snaps_dropped);
	for (size_t i = 0; i < b->snaps_len; i++) {
		snap_t *s = &b->snaps[i];
		fprintf(o, " %" PRIu64 ":%" PRIu64 ":%" PRIu64, s->cycle, s->pcount, s->psum);
		for (int c = 0; c < 3; c++)
			fprintf(o, ":%" PRIu64 ":%" PRIu64, s->ctx_count[c], s->ctx_sum[c]);
	}
	fputc('\n', o);
	fflush(o);
	b->snaps_len = 0;
	b->snaps_dropped = 0;
}

static void cmd_calls(board_t *b)
{
	FILE *o = b->ctl;
	fprintf(o, "OK calls=%d", b->n_prof);
	for (int i = 0; i < b->n_prof; i++) {
		prof_t *p = &b->prof[i];
		fprintf(o, " %" PRIu32 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64
			":%" PRIu64 ":%" PRIu64 ":%" PRIu64 ":%" PRIu64, p->pc, p->count, p->sum,
			p->min, p->max, p->ocount, p->osum, p->omin, p->omax);
	}
	fputc('\n', o);
	fflush(o);
}

/* board set-up that has to be (re)applied after avr_init and avr_reset */
static void board_configure(board_t *b)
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

/* FLASH <addr> <len>: the flash bytes as hex (byte addresses, the read-back of a
 * programmer) */
static void cmd_flash(board_t *b, const char *a_arg, const char *n_arg)
{
	avr_t *avr = b->avr;
	char *e1 = NULL, *e2 = NULL;
	unsigned long a = a_arg ? strtoul(a_arg, &e1, 0) : 0;
	unsigned long n = n_arg ? strtoul(n_arg, &e2, 0) : 0;
	if (!a_arg || !n_arg || *e1 || *e2 || a > avr->flashend || n > avr->flashend + 1 - a) {
		reply(b, "ERR FLASH needs <addr> <len> within 0..%u", (unsigned)avr->flashend);
		return;
	}
	FILE *o = b->ctl;
	fprintf(o, "OK addr=%lu len=%lu data=", a, n);
	for (unsigned long i = 0; i < n; i++)
		fprintf(o, "%02x", avr->flash[a + i]);
	fputc('\n', o);
	fflush(o);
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

/*
 * Slices are laid end to end on absolute targets: a slice that ended a few
 * cycles late (instructions are not divisible) makes the next one shorter.
 */
static uint64_t slice_target(board_t *b, uint64_t n)
{
	uint64_t t = b->target + n;
	if (t < b->target)
		t = UINT64_MAX;
	return t;
}

/* returns 1 to quit */
static int command(board_t *b, char *line)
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

/* ------------------------------------------------------------------ */
/* start-up                                                            */

static int parse_pins(const char *s, int *out, int max)
{
	int n = 0;
	if (!s || !*s)
		return 0;
	char *dup = strdup(s), *save = NULL;
	for (char *tok = strtok_r(dup, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
		char *endp;
		long v = strtol(tok, &endp, 10);
		if (*endp || v < 0 || v > 69 || n >= max) {
			free(dup);
			return -1;
		}
		out[n++] = (int)v;
	}
	free(dup);
	return n;
}

static void usage(void)
{
	fprintf(stderr,
		"usage: arssmc-board [--baud N] [--pwm P,..] [--dir P,..] [--max-cycles N]\n"
		"                    [--pairs N] [--batch N] [--paint ADDR] [--profile PC,..]\n"
		"                    [--snap ID] [--verbose LEVEL] firmware.elf\n"
		"       arssmc-board --bootloader HEX [--fuses L,H,E] [--reset-on-open] [...] [firmware.elf]\n");
}

static void fatal_ready(FILE *ctl, const char *fmt, const char *arg)
{
	fprintf(ctl, "ERR ");
	fprintf(ctl, fmt, arg);
	fputc('\n', ctl);
	fflush(ctl);
	fprintf(stderr, "arssmc-board: ");
	fprintf(stderr, fmt, arg);
	fputc('\n', stderr);
}

/*
 * The boot loader image (Intel hex) into flash, and the reset vector the fuses give:
 * high fuse bit 0 (BOOTRST) programmed (0) -> reset into the boot section, whose size
 * BOOTSZ1:0 (bits 2:1) selects: 00 = 4096 words at byte 0x3E000, 01 = 2048, 10 = 1024,
 * 11 = 512 (ATmega2560 datasheet, boot loader parameters). Returns NULL or the error.
 */
static const char *boot_load(board_t *b, const char *path)
{
	static char why[256];
	avr_t *avr = b->avr;
	ihex_chunk_p chunks = NULL;
	int n = read_ihex_chunks(path, &chunks);
	if (n <= 0) {
		snprintf(why, sizeof(why), "cannot read the boot loader hex file %s", path);
		return why;
	}
	b->boot_lo = UINT32_MAX;
	b->boot_hi = 0;
	for (int i = 0; i < n; i++) {
		uint32_t lo = chunks[i].baseaddr, hi = lo + chunks[i].size;
		if (hi > avr->flashend + 1 || hi < lo) {
			free_ihex_chunks(chunks);
			snprintf(why, sizeof(why), "%s: data at 0x%05x..0x%05x is outside the flash",
				path, lo, hi);
			return why;
		}
		memcpy(avr->flash + lo, chunks[i].data, chunks[i].size);
		if (lo < b->boot_lo)
			b->boot_lo = lo;
		if (hi > b->boot_hi)
			b->boot_hi = hi;
	}
	free_ihex_chunks(chunks);
	uint8_t h = b->fuse[1];
	uint32_t words = 4096u >> ((h >> 1) & 3);
	uint32_t flash_bytes = avr->flashend + 1;
	b->boot_pc = (h & 1) ? 0 : flash_bytes - 2 * words;
	if ((h & 1) == 0 && b->boot_lo < b->boot_pc) {
		snprintf(why, sizeof(why), "%s starts at 0x%05x, below the boot section at 0x%05x "
			"the fuses give", path, b->boot_lo, b->boot_pc);
		return why;
	}
	memcpy(avr->fuse, b->fuse, 3);
	avr->lockbits = MEGA_ADK_LOCK;
	avr->reset_pc = b->boot_pc;
	avr->pc = b->boot_pc;
	avr->codeend = avr->flashend;   /* the whole flash is code (the boot section too) */
	b->boot = 1;
	return NULL;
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

static avr_uart_t *find_uart0(avr_t *avr)
{
	for (avr_io_t *io = avr->io_port; io; io = io->next)
		if (io->kind && !strcmp(io->kind, "uart") && ((avr_uart_t *)io)->name == '0')
			return (avr_uart_t *)io;
	return NULL;
}

int main(int argc, char **argv)
{
	static board_t board;
	board_t *b = &board;
	const char *elf = NULL, *pwm_arg = NULL, *dir_arg = NULL, *prof_arg = NULL, *paint_arg = NULL,
		*snap_arg = NULL, *boot_arg = NULL, *fuse_arg = NULL;
	b->baud = 115200;
	b->ptm = b->pts = b->ino_fd = -1;
	b->ppid = getppid();
	b->batch = 1;
	b->fe_at = UINT64_MAX;

	/* the reply channel is the original stdout; anything else printed to
	 * stdout (simavr's printf) goes to stderr */
	int ctl_fd = dup(STDOUT_FILENO);
	if (ctl_fd < 0 || dup2(STDERR_FILENO, STDOUT_FILENO) < 0) {
		perror("arssmc-board: dup");
		return 2;
	}
	b->ctl = fdopen(ctl_fd, "w");
	if (!b->ctl)
		return 2;

	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		const char *v = (i + 1 < argc) ? argv[i + 1] : NULL;
		if (!strcmp(a, "--baud") && v) {
			b->baud = (uint32_t)strtoul(v, NULL, 10);
			i++;
		} else if (!strcmp(a, "--pwm") && v) {
			pwm_arg = v;
			i++;
		} else if (!strcmp(a, "--dir") && v) {
			dir_arg = v;
			i++;
		} else if (!strcmp(a, "--max-cycles") && v) {
			b->max_cycles = strtoull(v, NULL, 10);
			i++;
		} else if (!strcmp(a, "--batch") && v) {
			b->batch = strtoull(v, NULL, 10);
			i++;
		} else if (!strcmp(a, "--pairs") && v) {
			b->pairs_cap = strtoull(v, NULL, 10);
			i++;
		} else if (!strcmp(a, "--paint") && v) {
			paint_arg = v;
			i++;
		} else if (!strcmp(a, "--profile") && v) {
			prof_arg = v;
			i++;
		} else if (!strcmp(a, "--snap") && v) {
			snap_arg = v;
			i++;
		} else if (!strcmp(a, "--bootloader") && v) {
			boot_arg = v;
			i++;
		} else if (!strcmp(a, "--fuses") && v) {
			fuse_arg = v;
			i++;
		} else if (!strcmp(a, "--max-lag-us") && v) {
			b->max_lag_us = strtoull(v, NULL, 10);
			i++;
		} else if (!strcmp(a, "--reset-on-open")) {
			b->reset_on_open = 1;
		} else if (!strcmp(a, "--verbose") && v) {
			g_log_level = atoi(v);
			i++;
		} else if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
			usage();
			return 0;
		} else if (a[0] == '-' || elf) {
			usage();
			fatal_ready(b->ctl, "bad argument %s", a);
			return 2;
		} else {
			elf = a;
		}
	}
	if (!elf && !boot_arg) {
		usage();
		fatal_ready(b->ctl, "%s", "no firmware given (an ELF file, or --bootloader HEX)");
		return 2;
	}
	if (fuse_arg && !boot_arg) {
		fatal_ready(b->ctl, "%s", "--fuses needs --bootloader");
		return 2;
	}
	b->fuse[0] = MEGA_ADK_LFUSE;
	b->fuse[1] = MEGA_ADK_HFUSE;
	b->fuse[2] = MEGA_ADK_EFUSE;
	if (fuse_arg) {
		unsigned l, h, e;
		char tail;
		if (sscanf(fuse_arg, "%i,%i,%i%c", (int *)&l, (int *)&h, (int *)&e, &tail) != 3 ||
				l > 0xFF || h > 0xFF || e > 0xFF) {
			fatal_ready(b->ctl, "bad --fuses %s (expected LOW,HIGH,EXT, e.g. 0xFF,0xD8,0xFD)",
				fuse_arg);
			return 2;
		}
		b->fuse[0] = (uint8_t)l;
		b->fuse[1] = (uint8_t)h;
		b->fuse[2] = (uint8_t)e;
	}
	if (b->batch < 1 || b->batch > 1000000) {
		fatal_ready(b->ctl, "%s", "--batch out of range 1..1000000");
		return 2;
	}
	if (b->baud < 300 || b->baud > 2000000) {
		fatal_ready(b->ctl, "%s", "baud out of range");
		return 2;
	}
	/* one frame = 11 bit times, as simavr counts 8N1 (start, 8 data, parity, stop) */
	b->frame_cycles = ((uint64_t)BOARD_F_CPU * 11 + b->baud - 1) / b->baud;

	int pins[MAX_PINS];
	int n = parse_pins(pwm_arg, pins, MAX_PINS);
	if (n < 0) {
		fatal_ready(b->ctl, "bad --pwm list %s", pwm_arg);
		return 2;
	}
	for (int i = 0; i < n; i++) {
		pwm_pin_t *p = &b->pwm[b->n_pwm++];
		p->pin = pins[i];
		if (pwm_pin_timer(pins[i], &p->timer, &p->ch) < 0 ||
				(!timers[p->timer].is16 && p->ch > 1)) {
			fatal_ready(b->ctl, "pin in --pwm is not a PWM pin: %s", pwm_arg);
			return 2;
		}
		p->port = port_addr(mega_pins[p->pin][0]);
		p->mask = (uint8_t)(1u << (mega_pins[p->pin][1] - '0'));
	}
	n = parse_pins(dir_arg, pins, MAX_PINS);
	if (n < 0) {
		fatal_ready(b->ctl, "bad --dir list %s", dir_arg);
		return 2;
	}
	for (int i = 0; i < n; i++) {
		dir_pin_t *p = &b->dir[b->n_dir++];
		p->pin = pins[i];
		p->port = port_addr(mega_pins[p->pin][0]);
		p->mask = (uint8_t)(1u << (mega_pins[p->pin][1] - '0'));
	}
	if (prof_arg) {
		char *dup = strdup(prof_arg), *save = NULL;
		for (char *tok = strtok_r(dup, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
			char *endp;
			unsigned long pc = strtoul(tok, &endp, 0);
			if (*endp || b->n_prof >= MAX_PROFILE || pc >= (1ul << 18)) {
				free(dup);
				fatal_ready(b->ctl, "bad --profile list %s (at most 8 byte addresses)", prof_arg);
				return 2;
			}
			b->prof[b->n_prof++].pc = (uint32_t)pc;
		}
		free(dup);
		if (b->n_prof && b->batch != 1) {
			fatal_ready(b->ctl, "%s", "--profile needs --batch 1 (it checks every instruction)");
			return 2;
		}
	}
	if (paint_arg) {
		char *endp;
		unsigned long a = strtoul(paint_arg, &endp, 0);
		if (*endp || a < 0x200 || a > 0x21FF) {
			fatal_ready(b->ctl, "bad --paint address %s (expected SRAM 0x200..0x21FF)", paint_arg);
			return 2;
		}
		b->paint = 1;
		b->paint_from = (uint16_t)a;
	}
	if (snap_arg) {
		char *endp;
		long id = strtol(snap_arg, &endp, 10);
		if (*endp || id < 1 || id >= N_REGIONS) {
			fatal_ready(b->ctl, "bad --snap region %s (expected 1..127)", snap_arg);
			return 2;
		}
		b->snap_id = (int)id;
		b->snaps_cap = b->pairs_cap ? b->pairs_cap : 4096;
		b->snaps = calloc(b->snaps_cap, sizeof(snap_t));
		if (!b->snaps) {
			fatal_ready(b->ctl, "%s", "out of memory for --snap");
			return 2;
		}
	}
	if (b->pairs_cap) {
		b->pairs = calloc(b->pairs_cap, sizeof(pair_t));
		if (!b->pairs) {
			fatal_ready(b->ctl, "%s", "out of memory for --pairs");
			return 2;
		}
	}

	struct sigaction sa;
	memset(&sa, 0, sizeof(sa));
	sa.sa_handler = on_signal;   /* no SA_RESTART: a blocking poll() returns EINTR */
	sigaction(SIGTERM, &sa, NULL);
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGHUP, &sa, NULL);
	signal(SIGPIPE, SIG_IGN);

	avr_global_logger_set(avr_logger);

	if (elf) {
		if (elf_read_firmware(elf, &b->fw) != 0) {
			fatal_ready(b->ctl, "cannot read firmware %s", elf);
			return 2;
		}
		if (b->fw.mmcu[0] && strcmp(b->fw.mmcu, BOARD_MCU))
			logmsg("firmware says mmcu=%s; running it as %s", b->fw.mmcu, BOARD_MCU);
	}
	snprintf(b->fw.mmcu, sizeof(b->fw.mmcu), "%s", BOARD_MCU);
	b->fw.frequency = BOARD_F_CPU;

	b->avr = avr_make_mcu_by_name(BOARD_MCU);
	if (!b->avr) {
		fatal_ready(b->ctl, "%s", "simavr has no " BOARD_MCU);
		return 2;
	}
	avr_t *avr = b->avr;
	avr_init(avr);
	avr->log = (uint8_t)(g_log_level & 0xF);
	if (elf)
		avr_load_firmware(avr, &b->fw);
	else
		memset(avr->flash, 0xFF, avr->flashend + 1);   /* an erased application section */
	avr->frequency = BOARD_F_CPU;
	if (boot_arg) {
		const char *why = boot_load(b, boot_arg);
		if (why) {
			fatal_ready(b->ctl, "%s", why);
			return 2;
		}
	}
	board_configure(b);

	if (pty_open(b) < 0) {
		fatal_ready(b->ctl, "cannot create a pty: %s", strerror(errno));
		return 2;
	}

	/* UART bridge */
	b->uart_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), 0);
	b->uart = find_uart0(avr);
	if (!b->uart_irq) {
		fatal_ready(b->ctl, "%s", "no USART0 in this simavr core");
		return 2;
	}
	avr_irq_register_notify(b->uart_irq + UART_IRQ_OUTPUT, uart_out_hook, b);
	avr_irq_register_notify(b->uart_irq + UART_IRQ_OUT_XON, uart_xon_hook, b);
	avr_irq_register_notify(b->uart_irq + UART_IRQ_OUT_XOFF, uart_xoff_hook, b);
	avr_irq_t *ucsrb = avr_iomem_getirq(avr, UCSR0B_ADDR, NULL, AVR_IOMEM_IRQ_ALL);
	if (ucsrb)
		avr_irq_register_notify(ucsrb, ucsrb_hook, b);

	/* register hooks for PWM/direction pins */
	for (int i = 0; i < b->n_pwm; i++) {
		const timer_desc_t *t = &timers[b->pwm[i].timer];
		hook_addr(b, t->tccra);
		hook_addr(b, t->tccrb);
		hook_addr(b, t->ocr[b->pwm[i].ch]);   /* low byte: the 16-bit latch point */
		hook_addr(b, t->ocr[0]);              /* TOP in some modes */
		if (t->icr)
			hook_addr(b, t->icr);
		hook_addr(b, b->pwm[i].port);
		hook_addr(b, (uint16_t)(b->pwm[i].port - 2)); /* PINx: writes toggle PORT */
	}
	for (int i = 0; i < b->n_dir; i++) {
		hook_addr(b, b->dir[i].port);
		hook_addr(b, (uint16_t)(b->dir[i].port - 2));
	}
	for (int i = 0; i < b->n_pwm; i++)
		b->pwm[i].duty = pwm_compute(avr, &b->pwm[i]);
	for (int i = 0; i < b->n_dir; i++)
		b->dir[i].level = (avr->data[b->dir[i].port] & b->dir[i].mask) ? 1 : 0;

	avr_register_io_write(avr, GPIOR0_ADDR, gpior0_write, b);
	b->io.kind = "arssmc-board";
	b->io.reset = board_io_reset;
	io_register_last(avr, &b->io);
	isr_hooks_install(b);
	stack_paint(b);   /* the CPU has not run yet: crt0 sets up .data/.bss below */

	{
		FILE *o = b->ctl;
		fprintf(o, "READY pty=%s pid=%d f_cpu=%u baud=%u frame_cycles=%" PRIu64 " pwm=",
			b->pty_path, (int)getpid(), BOARD_F_CPU, b->baud, b->frame_cycles);
		for (int i = 0; i < b->n_pwm; i++)
			fprintf(o, "%s%d", i ? "," : "", b->pwm[i].pin);
		fputs(" dir=", o);
		for (int i = 0; i < b->n_dir; i++)
			fprintf(o, "%s%d", i ? "," : "", b->dir[i].pin);
		fprintf(o, " max_cycles=%" PRIu64 " batch=%" PRIu64, b->max_cycles, (uint64_t)b->batch);
		if (b->boot)
			fprintf(o, " boot_pc=%" PRIu32 " boot_end=%" PRIu32 " fuses=0x%02X,0x%02X,0x%02X",
				b->boot_pc, b->boot_hi, b->fuse[0], b->fuse[1], b->fuse[2]);
		fprintf(o, " reset_on_open=%d\n", b->reset_on_open);
		fflush(o);
	}

	/* command loop; the CPU only runs inside RUN/REALTIME */
	char line[4096];
	size_t used = 0;
	int quit = 0;
	while (!quit && !g_signal && !b->orphan) {
		struct pollfd p[2] = {
			{ .fd = STDIN_FILENO, .events = POLLIN },
			{ .fd = b->ptm, .events = POLLIN | (b->txq.len ? POLLOUT : 0) },
		};
		int r = poll(p, 2, -1);
		if (r < 0) {
			if (errno == EINTR)
				continue;
			break;
		}
		if (p[1].revents)
			pty_service(b);   /* keep the kernel buffer drained; bytes wait in rxq */
		if (!(p[0].revents & (POLLIN | POLLHUP | POLLERR)))
			continue;
		ssize_t got = read(STDIN_FILENO, line + used, sizeof(line) - 1 - used);
		if (got < 0) {
			if (errno == EINTR)
				continue;
			break;
		}
		if (got == 0)
			break;   /* EOF on the control channel */
		used += (size_t)got;
		for (;;) {
			char *nl = memchr(line, '\n', used);
			if (!nl)
				break;
			*nl = 0;
			quit = command(b, line);
			size_t rest = used - (size_t)(nl + 1 - line);
			memmove(line, nl + 1, rest);
			used = rest;
			if (quit || g_signal)
				break;
		}
		if (used == sizeof(line) - 1) {
			reply(b, "ERR line too long");
			used = 0;
		}
	}
	if (g_signal)
		logmsg("signal %d, exiting", (int)g_signal);

	/* clean exit: no uart_pty_stop, just close our fds and free the core */
	if (b->ptm >= 0)
		close(b->ptm);
	if (b->pts >= 0)
		close(b->pts);
	avr_terminate(avr);
	free(avr);
	free(b->fw.flash);
	free(b->fw.eeprom);
	free(b->rxq.buf);
	free(b->txq.buf);
	free(b->pairs);
	free(b->snaps);
	fclose(b->ctl);
	return 0;
}
