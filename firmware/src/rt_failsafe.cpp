/* rt_failsafe.cpp -- input watchdog, see rt_failsafe.h. */
#include "rt_failsafe.h"

void rt_failsafe_init(rt_failsafe *fs, uint32_t timeout_us)
{
    fs->timeout_us = timeout_us == 0u ? 1u : timeout_us;
    fs->last_us = 0;
    fs->fed = 0;
    fs->state = RT_FS_DISARMED;
}

void rt_failsafe_arm(rt_failsafe *fs, uint32_t now_us)
{
    fs->last_us = now_us;
    fs->fed = 0;
    fs->state = RT_FS_ARMED;
}

void rt_failsafe_disarm(rt_failsafe *fs)
{
    fs->fed = 0;
    fs->state = RT_FS_DISARMED;
}

uint32_t rt_failsafe_quiet_us(const rt_failsafe *fs, uint32_t now_us)
{
    return (uint32_t)(now_us - fs->last_us);
}
