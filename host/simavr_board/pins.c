/*
 * pins.c: the pins the harness reports (--pwm, --dir). The Arduino Mega pin
 * map (variants/mega/pins_arduino.h) gives each pin its PORT bit and each PWM
 * pin its timer channel (digital_pin_to_timer_PGM). simavr does not toggle
 * phase-correct PWM pins, so a duty is recovered from the timer registers
 * (pwm_compute); a direction pin's level is its PORT bit. pins_update
 * recomputes both on every access to a register they depend on (hooked by
 * pins_install) and records the cycle of each change.
 */
#include "board.h"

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

void pins_update(board_t *b)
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

/* --pwm and --dir: the pins to report, in order; returns NULL or the error */
const char *pins_parse(board_t *b, const char *pwm_arg, const char *dir_arg)
{
	static char why[256];
	int pins[MAX_PINS];
	int n = parse_pins(pwm_arg, pins, MAX_PINS);
	if (n < 0) {
		snprintf(why, sizeof(why), "bad --pwm list %s", pwm_arg);
		return why;
	}
	for (int i = 0; i < n; i++) {
		pwm_pin_t *p = &b->pwm[b->n_pwm++];
		p->pin = pins[i];
		if (pwm_pin_timer(pins[i], &p->timer, &p->ch) < 0 ||
				(!timers[p->timer].is16 && p->ch > 1)) {
			snprintf(why, sizeof(why), "pin in --pwm is not a PWM pin: %s", pwm_arg);
			return why;
		}
		p->port = port_addr(mega_pins[p->pin][0]);
		p->mask = (uint8_t)(1u << (mega_pins[p->pin][1] - '0'));
	}
	n = parse_pins(dir_arg, pins, MAX_PINS);
	if (n < 0) {
		snprintf(why, sizeof(why), "bad --dir list %s", dir_arg);
		return why;
	}
	for (int i = 0; i < n; i++) {
		dir_pin_t *p = &b->dir[b->n_dir++];
		p->pin = pins[i];
		p->port = port_addr(mega_pins[p->pin][0]);
		p->mask = (uint8_t)(1u << (mega_pins[p->pin][1] - '0'));
	}
	return NULL;
}

/* hook the registers the reported pins depend on, and take their first values */
void pins_install(board_t *b)
{
	avr_t *avr = b->avr;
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
}
