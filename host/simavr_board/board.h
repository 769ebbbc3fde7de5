/*
 * board.h: what the files of the arssmc-board harness share: the includes, the
 * limits and register addresses, the board state (board_t) and the functions one
 * file offers the others. Every .c file of the harness includes it first.
 *
 * The harness is an emulated Arduino Mega ADK (ATmega2560 at 16 MHz) on libsimavr
 * 1.6 for the host-in-the-loop rig. The board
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
 * Files, one concern each:
 *   main.c        command line, set-up, READY, the command loop, exit
 *   command.c     the control channel: parsing a command line, every reply
 *   run.c         running slices (lockstep and paced), MCU configuration and reset
 *   uart.c        feeding host bytes into USART0 and collecting its output
 *   pty.c         the pseudo-terminal: service, drain, publication, reset on open
 *   pins.c        Arduino Mega pin map, PWM duty and direction pin decoding
 *   regions.c     GPIOR0-marked code regions: stamps, statistics, occurrences
 *   probes.c      stack painting, ISR accounting, call profiling, snapshots
 *   boot.c        the boot loader image, fuses, and reading flash back
 *   byte_queue.c  the growing byte queues of the UART bridge
 *   util.c        wall clock, signal flag, diagnostics on stderr
 */
#ifndef ARSSMC_BOARD_H
#define ARSSMC_BOARD_H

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
/* byte queue (grows, never drops): byte_queue.c                       */

typedef struct {
	uint8_t *buf;
	size_t head, len, cap;
} bq_t;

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

/* ------------------------------------------------------------------ */
/* util.c                                                              */

extern volatile sig_atomic_t g_signal;   /* the signal that ends the process, 0 = none */
extern int g_log_level;                  /* simavr log level (--verbose) */
void on_signal(int sig);
double now_s(void);
void logmsg(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void avr_logger(avr_t *avr, const int level, const char *fmt, va_list ap);

/* byte_queue.c */
int bq_push(bq_t *q, const uint8_t *d, size_t n);
uint8_t *bq_tail_space(bq_t *q, size_t want);
void bq_drop(bq_t *q, size_t n);

/* pins.c */
const char *pins_parse(board_t *b, const char *pwm_arg, const char *dir_arg);
void pins_install(board_t *b);
void pins_update(board_t *b);

/* regions.c */
void regions_install(board_t *b);
int region_any_open(board_t *b);
void region_add_isr(board_t *b, uint64_t entry, uint64_t d);
void cmd_regions(board_t *b);
void cmd_pairs(board_t *b);

/* probes.c */
void stack_paint(board_t *b);
void isr_hooks_install(board_t *b);
void prof_step(board_t *b);
void snap_take(board_t *b);
void cmd_stack(board_t *b, const char *arg);
void cmd_isr(board_t *b);
void cmd_calls(board_t *b);
void cmd_snaps(board_t *b);

/* uart.c */
int uart_bridge_install(board_t *b);
void feeder_kick(board_t *b);

/* pty.c */
int pty_open(board_t *b);
void pty_service(board_t *b);
int slave_inq(board_t *b);
void pty_drain(board_t *b, int inq0, uint64_t written0);
void pty_wait_rx(board_t *b, uint64_t rx_total);

/* run.c */
const char *state_name(board_t *b);
void run_to(board_t *b, uint64_t target, int realtime, double *lag_max_us);
uint64_t slice_target(board_t *b, uint64_t n);
void board_configure(board_t *b);
void board_io_install(board_t *b);

/* boot.c */
const char *boot_load(board_t *b, const char *path);
void cmd_flash(board_t *b, const char *a_arg, const char *n_arg);

/* command.c */
void reply(board_t *b, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
int command(board_t *b, char *line);

#endif /* ARSSMC_BOARD_H */
