/*
 * arssmc-board: an emulated Arduino Mega ADK (ATmega2560 at 16 MHz) for the
 * host-in-the-loop rig, built on libsimavr 1.6 (board.h lists its files).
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
 * main.c: the command line, the set-up (firmware, boot loader, pty, UART
 * bridge, pin and probe hooks), the READY line, the command loop (the CPU
 * only runs inside RUN/REALTIME) and a clean exit. The process exits 0 on
 * QUIT, stdin EOF, SIGTERM/SIGINT/SIGHUP and when its parent dies; 2 when
 * the set-up fails (after an "ERR <reason>" line instead of READY).
 */
#include "board.h"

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

	const char *why = pins_parse(b, pwm_arg, dir_arg);
	if (why) {
		fatal_ready(b->ctl, "%s", why);
		return 2;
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
		why = boot_load(b, boot_arg);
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

	if (uart_bridge_install(b) < 0) {
		fatal_ready(b->ctl, "%s", "no USART0 in this simavr core");
		return 2;
	}
	pins_install(b);
	regions_install(b);
	board_io_install(b);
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
