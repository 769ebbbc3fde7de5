/* rt_failsafe.cpp -- input watchdog, see rt_failsafe.h. */
#include "rt_failsafe.h"

void rt_failsafe_init(rt_failsafe *fs, uint16_t timeout_periods)
{
    fs->timeout_periods = timeout_periods == 0u ? 1u : timeout_periods;
    fs->missed = 0;
    fs->fed = 0;
    fs->state = RT_FS_DISARMED;
}

void rt_failsafe_arm(rt_failsafe *fs)
{
    fs->missed = 0;
    fs->fed = 0;
    fs->state = RT_FS_ARMED;
}

void rt_failsafe_disarm(rt_failsafe *fs)
{
    fs->missed = 0;
    fs->fed = 0;
    fs->state = RT_FS_DISARMED;
}

void rt_failsafe_feed(rt_failsafe *fs)
{
    fs->fed = 1;
}

uint8_t rt_failsafe_tick(rt_failsafe *fs)
{
    const uint8_t fed = fs->fed;
    fs->fed = 0;
    if (fs->state != RT_FS_ARMED) {
        return fs->state;
    }
    if (fed) {
        fs->missed = 0;
    } else if (fs->missed < 0xFFFFu) {
        fs->missed++;
    }
    if (fs->missed >= fs->timeout_periods) {
        fs->state = RT_FS_TRIPPED;
    }
    return fs->state;
}

uint8_t rt_failsafe_state(const rt_failsafe *fs)
{
    return fs->state;
}

uint16_t rt_failsafe_missed(const rt_failsafe *fs)
{
    return fs->missed;
}
