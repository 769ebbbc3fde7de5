/*
 * arssmc_rt.h -- umbrella header of the arssmc runtime (library "arssmc_rt").
 *
 * The runtime is the hand-written part of every generated firmware: serial framing
 * (COBS + CRC-16), the link layer with its counters, the failsafe watchdog and the
 * hardware abstraction. C++ compiled in a C style: no exceptions, no heap, no
 * Arduino.h outside src/rt_hal_arduino.cpp, every public name prefixed rt_.
 *
 * Not included here: rt_app.h (the board application: link, commands, scheduler, fail-safe,
 * telemetry, entry points) and rt_motors_hal.h (motor writes by the HAL's pin calls), which
 * the generated main.cpp includes into its own translation unit (static functions on the
 * spec's constants and motor writes); ctl_reftable.h and ctl_reftable_eval.h, the reference
 * table's record and evaluator, which the generated reference.h includes into the control
 * core (their names, as ctl_fastfp.S's, prefixed ctl_ like the core's).
 *
 * Version lock: generated code checks
 *     #if ARSSMC_RT_VERSION != N
 *     #error "arssmc runtime version mismatch: regenerate the project"
 *     #endif
 * Bump ARSSMC_RT_VERSION whenever a declaration in these headers changes meaning.
 */
#ifndef ARSSMC_RT_H
#define ARSSMC_RT_H

#define ARSSMC_RT_VERSION 1

#include "rt_crc16.h"
#include "rt_cobs.h"
#include "rt_link.h"
#include "rt_failsafe.h"
#include "rt_hal.h"

#endif /* ARSSMC_RT_H */
