/*
 * avr_selftest_mcu.c -- simavr metadata of avr_selftest.cpp (C: the simavr header uses
 * C99 designated initializers that C++11 rejects). The .mmcu section tells simavr the
 * MCU and clock and makes GPIOR1 the console register.
 */
#include <avr/io.h>

#include <avr/avr_mcu_section.h>

AVR_MCU(F_CPU, "atmega2560");
AVR_MCU_SIMAVR_CONSOLE(&GPIOR1);
