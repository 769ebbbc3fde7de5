/*
 * probes.c: the measuring aids besides regions, and their replies.
 *   - stack painting (--paint ADDR): data addresses ADDR..RAMEND hold 0xA5
 *     before the CPU first runs and after every reset; STACK reports the
 *     lowest address that lost the pattern (the stack's high-water mark);
 *   - interrupt accounting (always on, ISR): per vector, every ISR run from
 *     its entry to the start of its RETI, split by what it interrupted (an
 *     open region, a profiled call, neither); outermost runs are also given
 *     to the open region occurrences (region_add_isr);
 *   - call profiling (--profile PC,.., needs --batch 1, CALLS): after every
 *     instruction, a call begins when the PC reaches a profiled entry and
 *     ends when SP rises above its value right after the CALL;
 *   - snapshots (--snap ID, SNAPS): at every begin of region ID, the running
 *     totals of the profiled calls made outside regions and of the ISR runs
 *     per context.
 */
#include "board.h"

static int prof_any_active(board_t *b)
{
	for (int i = 0; i < b->n_prof; i++)
		if (b->prof[i].active)
			return 1;
	return 0;
}

void stack_paint(board_t *b)
{
	avr_t *avr = b->avr;
	if (!b->paint)
		return;
	for (uint32_t a = b->paint_from; a <= avr->ramend; a++)
		avr->data[a] = STACK_PATTERN;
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

void snap_take(board_t *b)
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

void isr_hooks_install(board_t *b)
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
void prof_step(board_t *b)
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

void cmd_stack(board_t *b, const char *arg)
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

void cmd_isr(board_t *b)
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

void cmd_snaps(board_t *b)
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

void cmd_calls(board_t *b)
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
