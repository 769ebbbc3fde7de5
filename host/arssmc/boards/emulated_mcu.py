"""The emulated ATmega2560 and its Mega ADK board: fixed facts the host side relies on.

Contract: constants only (no imports of the project, no side effects): the CPU clock, the
pins whose PWM the harness decodes, the interrupt vectors an Arduino firmware runs, how
simavr's cycle accounting of an interrupt differs from the MCU's, and where the Mega ADK's
own boot loader and fuses come from. :mod:`arssmc.timing` and the rig convert cycles with
these.
"""

from __future__ import annotations

import os
from pathlib import Path

F_CPU = 16_000_000
"""CPU clock of the emulated ATmega2560 in Hz (the Mega ADK's crystal)."""

PWM_PINS = (2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 44, 45, 46)
"""Arduino Mega pins whose PWM duty the harness can recover."""

ARDUINO_AVR_DIR = Path(os.environ.get("ARSSMC_ARDUINO_AVR_DIR") or "/usr/share/arduino/hardware/arduino/avr")
"""Arduino AVR core tree (Debian package arduino-core-avr; ``$ARSSMC_ARDUINO_AVR_DIR`` overrides)."""
MEGA_ADK_BOOTLOADER = ARDUINO_AVR_DIR / "bootloaders" / "stk500v2" / "stk500boot_v2_mega2560.hex"
"""The boot loader ``boards.txt`` names for the Mega ADK (megaADK.bootloader.file)."""
MEGA_ADK_FUSES = (0xFF, 0xD8, 0xFD)
"""Low, high, extended fuses of the Mega ADK (boards.txt): BOOTRST programmed, 4096-word boot
section at byte 0x3E000."""

ISR_HW_OVERHEAD_CYCLES = 10
"""Cycles to add to a measured ISR duration (vector entry to the start of RETI) for the
ATmega2560's real cost: 5 of interrupt response (3-byte PC push and jump) and 5 of RETI."""

SLEEP_WAKE_CYCLES = 5
"""Extra interrupt response when the interrupt wakes the CPU from a sleep mode (ATmega2560
datasheet: +5 cycles; IDLE mode has no start-up time). The firmware sleeps in IDLE between
periods (rt_hal_idle), and simavr does not charge it: arssmc.timing adds it to every ISR
outside the step and the decoding, an upper bound (some of them interrupt the polling loop)."""

SIMAVR_ISR_SHORTFALL_CYCLES = 5
"""Cycles per interrupt by which simavr's timeline is shorter than the ATmega2560's: simavr
charges 5 for response + RETI together (a ``sei; nop; nop; cli`` region with one empty ISR
takes 12 cycles in simavr, 17 on the MCU; hil_tests/test_timing_emulated.py), the MCU 10. A
marked region that an ISR ran in is this much longer on the real MCU per ISR."""

SIMAVR_ISR_CHARGE_CYCLES = ISR_HW_OVERHEAD_CYCLES - SIMAVR_ISR_SHORTFALL_CYCLES
"""Cycles simavr charges per interrupt for response + RETI (5): on simavr's timeline they lie
inside a region an ISR ran in, but outside the ISR's measured duration (vector entry to the
start of RETI). The ``sei; nop; nop; cli`` region above: 12 = 4 of its own code + the empty
ISR's 3 + 5."""

VECTOR_NAMES = {23: "TIMER0_OVF", 25: "USART0_RX", 26: "USART0_UDRE", 27: "USART0_TX"}
"""ATmega2560 vector numbers of the interrupts an Arduino firmware normally runs."""
