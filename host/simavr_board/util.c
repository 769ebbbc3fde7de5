/*
 * util.c: process-wide helpers of the harness: the monotonic wall clock, the
 * flag the termination signals set (SIGTERM/SIGINT/SIGHUP end a running slice
 * within 1 ms of emulated time and then the process), and diagnostics, which
 * go to stderr only (stdout is the control channel): ours with an
 * "arssmc-board: " prefix, simavr's capped at LOG_MAX_MESSAGES.
 */
#include "board.h"

volatile sig_atomic_t g_signal;

void on_signal(int sig)
{
	g_signal = sig;
}

double now_s(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

void logmsg(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fputs("arssmc-board: ", stderr);
	vfprintf(stderr, fmt, ap);
	fputc('\n', stderr);
	va_end(ap);
}

int g_log_level = LOG_ERROR;

#define LOG_MAX_MESSAGES 200    /* simavr messages passed to stderr; the rest are counted */
static uint64_t g_log_count;

/* simavr's messages, at most LOG_MAX_MESSAGES of them: a program running through erased
 * flash (0xFFFF words) would otherwise log every word */
void avr_logger(avr_t *avr, const int level, const char *fmt, va_list ap)
{
	(void)avr;
	if (level > g_log_level)
		return;
	if (++g_log_count <= LOG_MAX_MESSAGES)
		vfprintf(stderr, fmt, ap);
	else if (g_log_count == LOG_MAX_MESSAGES + 1)
		fputs("arssmc-board: further simavr messages suppressed\n", stderr);
}
