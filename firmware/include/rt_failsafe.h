/*
 * rt_failsafe.h -- input watchdog of the control loop, on board time.
 *
 * States: DISARMED (after init and STOP: motors off), ARMED (driving), TRIPPED
 * (no valid pose for too long: motors off, latched until the next START).
 *
 *   rt_failsafe_init(&fs, t)      t = timeout in microseconds of board time (0 is treated as 1)
 *   on START:                     rt_failsafe_arm(&fs, now_us)  -> ARMED, clears a trip
 *   on STOP:                      rt_failsafe_disarm(&fs)       -> DISARMED
 *   on every accepted POSE:       rt_failsafe_feed(&fs)
 *   at every period start:        st = rt_failsafe_tick(&fs, start_us)
 *
 * Only START arms: feeding never arms nor clears a trip. A tick that sees a pose fed since the
 * previous tick stamps it with its own time; otherwise, while armed, a tick at least timeout_us
 * after the last stamp (or after arming) trips (a stamp later than now_us, as an arming inside
 * the period, counts as no time passed). The clock is the board's (rt_hal_micros at the
 * period start), not a count of periods that ran: periods skipped by a late start count with
 * their time. With a period h and timeout n h, poses arriving every period never trip and the
 * n-th period start without one trips, as a count of n missed periods would.
 * The caller must write zero to the motors unless the tick returned RT_FS_ARMED, and
 * report RT_FS_TRIPPED as the FAILSAFE status flag.
 */
#ifndef RT_FAILSAFE_H
#define RT_FAILSAFE_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum {
    RT_FS_DISARMED = 0,
    RT_FS_ARMED = 1,
    RT_FS_TRIPPED = 2
};

typedef struct {
    uint32_t timeout_us; /* trip this long after the last stamped pose */
    uint32_t last_us;    /* stamp of the last pose (or of arming) */
    uint8_t fed;         /* a pose arrived since the last tick */
    uint8_t state;       /* RT_FS_* */
} rt_failsafe;

void rt_failsafe_init(rt_failsafe *fs, uint32_t timeout_us);
void rt_failsafe_arm(rt_failsafe *fs, uint32_t now_us);
void rt_failsafe_disarm(rt_failsafe *fs);

static inline void rt_failsafe_feed(rt_failsafe *fs)
{
    fs->fed = 1;
}

/* Advance to board time now_us; returns the state after it (RT_FS_*). Inline: it runs at
 * every period start. */
static inline uint8_t rt_failsafe_tick(rt_failsafe *fs, uint32_t now_us)
{
    if (fs->state == RT_FS_ARMED) {
        if (fs->fed) {
            fs->fed = 0;
            fs->last_us = now_us;
        } else if ((int32_t)(now_us - fs->last_us) >= (int32_t)fs->timeout_us) {
            fs->state = RT_FS_TRIPPED;
        }
    }
    return fs->state;
}

/* Current state without advancing. */
static inline uint8_t rt_failsafe_state(const rt_failsafe *fs)
{
    return fs->state;
}
/* Board time since the last stamped pose (or arming), at now_us. */
uint32_t rt_failsafe_quiet_us(const rt_failsafe *fs, uint32_t now_us);

#ifdef __cplusplus
}
#endif

#endif /* RT_FAILSAFE_H */
