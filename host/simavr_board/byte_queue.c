/*
 * byte_queue.c: the byte queues between the pty and USART0 (bq_t). A queue
 * grows as needed and never drops a byte: bq_push appends, bq_tail_space
 * offers room for a read() straight into the queue (the caller adds what it
 * got to len), bq_drop removes bytes from the head. Only out of memory fails
 * (-1 / NULL).
 */
#include "board.h"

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

int bq_push(bq_t *q, const uint8_t *d, size_t n)
{
	if (bq_reserve(q, n) < 0)
		return -1;
	memcpy(q->buf + q->head + q->len, d, n);
	q->len += n;
	return 0;
}

uint8_t *bq_tail_space(bq_t *q, size_t want)
{
	if (bq_reserve(q, want) < 0)
		return NULL;
	return q->buf + q->head + q->len;
}

void bq_drop(bq_t *q, size_t n)
{
	q->head += n;
	q->len -= n;
	if (!q->len)
		q->head = 0;
}
