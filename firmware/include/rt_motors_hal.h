/*
 * rt_motors_hal.h -- the motor outputs through the HAL's pin calls: a board without
 * register-level writes of its own (the host build) includes it in place of them.
 *
 * Contract: included once, by the generated src/main.cpp, after its pin tables (config.h's
 * CTL_PWM_PINS, CTL_DIR_PINS_A, CTL_DIR_PINS_B; CTL_PIN_NONE: no pin B)
 *   static const uint8_t kPwmPins[4], kDirPinsA[4], kDirPinsB[4];
 * it defines the two writes rt_app.h needs besides pwm_setup():
 *   static void motors_write(const uint8_t duty[4], uint8_t dir_bits);  bit i set: wheel i
 *       reverses (pin A high, pin B low), duty[i] on its PWM pin
 *   static void motors_off(void);                                        every duty 0
 */
#ifndef RT_MOTORS_HAL_H
#define RT_MOTORS_HAL_H

#include <stdint.h>

#include "config.h"
#include "rt_hal.h"

static void motors_write(const uint8_t duty[4], uint8_t dir_bits)
{
    for (uint8_t i = 0; i < 4; ++i) {
        const uint8_t reverse = (uint8_t)((dir_bits >> i) & 1u);
        rt_hal_digital_write(kDirPinsA[i], reverse);
        if (kDirPinsB[i] != CTL_PIN_NONE) {
            rt_hal_digital_write(kDirPinsB[i], (uint8_t)!reverse);
        }
        rt_hal_pwm_write(kPwmPins[i], duty[i]);
    }
}

static void motors_off(void)
{
    for (uint8_t i = 0; i < 4; ++i) {
        rt_hal_pwm_write(kPwmPins[i], 0);
    }
}

#endif /* RT_MOTORS_HAL_H */
