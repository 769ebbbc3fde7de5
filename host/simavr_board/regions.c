/*
 * regions.c: code regions the firmware marks through GPIOR0 (v = 1..127
 * begins region v, 0x80|v ends it, 0 is ignored; the firmware must not use
 * GPIOR0 for anything else): their durations, statistics (REGIONS) and the
 * record of every completed occurrence (PAIRS, --pairs N).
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
#include "board.h"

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

int region_any_open(board_t *b)
{
	if (b->begin_pending)
		return 1;
	for (int i = 1; i < N_REGIONS; i++)
		if (b->reg[i].open)
			return 1;
	return 0;
}

/* an outermost ISR run entered at `entry` and lasting `d` cycles has returned:
 * it belongs to every occurrence open since before its entry */
void region_add_isr(board_t *b, uint64_t entry, uint64_t d)
{
	for (int i = 1; i < N_REGIONS; i++) {
		region_t *r = &b->reg[i];
		if (r->open && r->begin <= entry) {
			r->isr_cycles += d;
			r->isr_count++;
		}
	}
}

void regions_install(board_t *b)
{
	avr_register_io_write(b->avr, GPIOR0_ADDR, gpior0_write, b);
}

void cmd_regions(board_t *b)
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

void cmd_pairs(board_t *b)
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
