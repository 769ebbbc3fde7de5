/*
 * pty.c: the pseudo-terminal side of the bridge (one pty per process; the
 * harness keeps a slave fd of its own open so the master never sees a
 * hang-up). pty_service moves bytes between the master and the queues;
 * pty_drain, before a reply, gets every byte the firmware sent onto the pty
 * and waits until it is readable on the slave; pty_wait_rx waits (bounded)
 * for the bytes the host says it wrote. With --reset-on-open, an open of the
 * slave by another process resets the MCU, as the Mega's USB bridge does on
 * the DTR pulse of an open (a pty has no modem lines: the open is seen with
 * inotify).
 */
#include "board.h"

int pty_open(board_t *b)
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

/* read everything the host wrote into the receive queue; write what we can of the output */
void pty_service(board_t *b)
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

int slave_inq(board_t *b)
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
void pty_drain(board_t *b, int inq0, uint64_t written0)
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
void pty_wait_rx(board_t *b, uint64_t rx_total)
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
