/* rt_hal_arduino.cpp -- rt_hal on the Arduino core (the only file that includes Arduino.h). */
#ifdef ARDUINO

#include <Arduino.h>

#include "rt_hal.h"

void rt_hal_init(void)
{
    /* Arduino's init() has already set up the timers before setup() runs. */
}

void rt_hal_serial_begin(uint32_t baud)
{
    Serial.begin(baud);
}

int16_t rt_hal_serial_read(void)
{
    return (int16_t)Serial.read();
}

void rt_hal_serial_write(const uint8_t *data, uint8_t len)
{
    Serial.write(data, len);
}

uint32_t rt_hal_micros(void)
{
    return micros();
}

uint32_t rt_hal_cycles(void)
{
    /* micros() advances in 4 us steps at 16 MHz: 64-cycle resolution (see rt_hal.h). */
    return micros() * (uint32_t)(F_CPU / 1000000UL);
}

void rt_hal_pin_output(uint8_t pin)
{
    pinMode(pin, OUTPUT);
}

void rt_hal_pwm_write(uint8_t pin, uint8_t duty)
{
    analogWrite(pin, duty);
}

void rt_hal_digital_write(uint8_t pin, uint8_t level)
{
    digitalWrite(pin, level ? HIGH : LOW);
}

#if !defined(__AVR__)
/* Arduino cores other than AVR: no GPIOR0, markers are no-ops. */
void rt_hal_mark_begin(uint8_t id)
{
    (void)id;
}

void rt_hal_mark_end(uint8_t id)
{
    (void)id;
}
#endif

#endif /* ARDUINO */
