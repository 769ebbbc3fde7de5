/*
 * rt_failsafe.h -- input watchdog of the control loop.
 *
 * States: DISARMED (after init and STOP: motors off), ARMED (driving), TRIPPED
 * (no valid pose for too long: motors off, latched until the next START).
 *
 *   rt_failsafe_init(&fs, n)  n = timeout in control periods (0 is treated as 1)
 *   on START:                 rt_failsafe_arm(&fs)      -> ARMED, clears a trip
 *   on STOP:                  rt_failsafe_disarm(&fs)   -> DISARMED
 *   on every accepted POSE:   rt_failsafe_feed(&fs)
 *   once per control period:  st = rt_failsafe_tick(&fs)
 *
 * Only START arms: feeding never arms nor clears a trip. While armed, a period in which
 * no pose arrived counts as missed; the n-th consecutive missed period trips. A pose
 * fed in a period resets the count (feed, then tick, in the same period: not missed).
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
    uint16_t timeout_periods; /* trip on this many consecutive missed periods */
    uint16_t missed;          /* consecutive periods without a pose, while armed */
    uint8_t fed;              /* a pose arrived since the last tick */
    uint8_t state;            /* RT_FS_* */
} rt_failsafe;

void rt_failsafe_init(rt_failsafe *fs, uint16_t timeout_periods);
void rt_failsafe_arm(rt_failsafe *fs);
void rt_failsafe_disarm(rt_failsafe *fs);
void rt_failsafe_feed(rt_failsafe *fs);
/* Advance one control period; returns the state after it (RT_FS_*). */
uint8_t rt_failsafe_tick(rt_failsafe *fs);
/* Current state without advancing. */
uint8_t rt_failsafe_state(const rt_failsafe *fs);
/* Consecutive periods without a pose while armed (0 when the last period had one). */
uint16_t rt_failsafe_missed(const rt_failsafe *fs);

#ifdef __cplusplus
}
#endif

#endif /* RT_FAILSAFE_H */
