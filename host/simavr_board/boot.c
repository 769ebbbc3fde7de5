/*
 * boot.c: the boot loader and flash. boot_load puts a boot loader image
 * (--bootloader HEX, Intel hex) into flash with the fuses (--fuses, default
 * the Mega ADK's) and lock bits, and makes the MCU reset into the boot section
 * the fuses select; FLASH reads flash back as a programmer would.
 */
#include "board.h"

/*
 * The boot loader image (Intel hex) into flash, and the reset vector the fuses give:
 * high fuse bit 0 (BOOTRST) programmed (0) -> reset into the boot section, whose size
 * BOOTSZ1:0 (bits 2:1) selects: 00 = 4096 words at byte 0x3E000, 01 = 2048, 10 = 1024,
 * 11 = 512 (ATmega2560 datasheet, boot loader parameters). Returns NULL or the error.
 */
const char *boot_load(board_t *b, const char *path)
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

/* FLASH <addr> <len>: the flash bytes as hex (byte addresses, the read-back of a
 * programmer) */
void cmd_flash(board_t *b, const char *a_arg, const char *n_arg)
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
