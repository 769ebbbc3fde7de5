"""Motor-driver pins of the Arduino Mega ADK (ATmega2560): validation and the PWM timer plan.

``plan_pins(board) -> PinPlan`` checks the ``[[board.wheels]]`` wiring of a spec at generate
time and works out what the firmware must set up. Every problem raises
:class:`arssmc.core.errors.SpecError` naming the field (``board.wheels[2].pwm``,
``board.wheels[0].dir[1]``, ``board.pwm_frequency_hz``) and saying what was expected.

Rules (facts of the ATmega2560 and of the Arduino ``mega`` variant, ``pins_arduino.h``):

- Mega pins are 0..69; 0 and 1 are Serial0 (RX0/TX0), the link to the host: never usable.
- A PWM pin must be driven by a timer output compare channel. On the Mega these are pins
  2-13 and 44-46 (table :data:`PWM_PINS`: pin -> (timer, channel)).
- No pin may be used twice (across wheels, and PWM vs direction pins).
- Timer 0 (pins 4 and 13) also runs ``millis()``/``micros()``: its prescaler must stay at 64,
  so its PWM runs at 976.6 Hz (fast PWM, set by Arduino's ``init()``) and cannot change.
- Timers 1, 3, 4, 5 (16-bit) and 2 (8-bit) run 8-bit phase-correct PWM as set by ``init()``;
  their frequency is ``F_CPU / (510 N)`` for a prescaler ``N`` the timer offers (timer 2 has
  two more prescalers than the others). The spec's frequency must be within 1 % of one of
  them; the error lists the valid ones.
- All wheels on one timer share its frequency (one prescaler per timer). The spec has a single
  ``board.pwm_frequency_hz``, so this holds by construction, but :func:`plan_pins` accepts one
  frequency per wheel and names the conflict if two wheels on one timer ask for different ones.

The plan lists, per used timer, the ``TCCRnB`` clock-select bits the generated ``setup()``
writes after ``init()`` (mode bits are left as ``init()`` made them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from arssmc.core.errors import SpecError

F_CPU_HZ = 16_000_000
N_PINS = 70  # Mega digital pins 0..69 (A0..A15 are 54..69)
SERIAL0_PINS = {0: "RX0", 1: "TX0"}
FREQ_TOLERANCE = 0.01
MILLIS_TIMER = 0

# pin -> (timer, channel), from variants/mega/pins_arduino.h digital_pin_to_timer_PGM
PWM_PINS: dict[int, tuple[int, str]] = {
    2: (3, "B"), 3: (3, "C"), 4: (0, "B"), 5: (3, "A"), 6: (4, "A"), 7: (4, "B"),
    8: (4, "C"), 9: (2, "B"), 10: (2, "A"), 11: (1, "A"), 12: (1, "B"), 13: (0, "A"),
    44: (5, "C"), 45: (5, "B"), 46: (5, "A"),
}

# timer -> {prescaler: clock-select bits CSn2..0}
_CS_16BIT = {1: 0b001, 8: 0b010, 64: 0b011, 256: 0b100, 1024: 0b101}
TIMER_PRESCALERS: dict[int, dict[int, int]] = {
    1: _CS_16BIT, 3: _CS_16BIT, 4: _CS_16BIT, 5: _CS_16BIT,
    2: {1: 0b001, 8: 0b010, 32: 0b011, 64: 0b100, 128: 0b101, 256: 0b110, 1024: 0b111},
}
TIMER0_PRESCALER = 64
TIMER0_FREQUENCY_HZ = F_CPU_HZ / (TIMER0_PRESCALER * 256)  # fast PWM: 976.5625 Hz


@dataclass(frozen=True)
class WheelPinPlan:
    """One wheel's driver pins: PWM output (timer channel) and 1-2 direction pins."""

    wheel: int  # 0..3
    pwm_pin: int
    timer: int
    channel: str  # "A" | "B" | "C"
    dir_pins: tuple[int, ...]


@dataclass(frozen=True)
class TimerPlan:
    """One PWM timer used by the wheels and the clock select the firmware writes."""

    timer: int
    mode: str  # "phase-correct 8-bit" or "fast 8-bit (millis, unchanged)"
    prescaler: int
    cs_bits: int  # CSn2..CSn0 of TCCRnB
    frequency_hz: float
    configurable: bool  # False for timer 0: the firmware leaves it as init() set it
    wheels: tuple[int, ...]


@dataclass(frozen=True)
class PinPlan:
    wheels: tuple[WheelPinPlan, ...]
    timers: tuple[TimerPlan, ...]  # sorted by timer number


def timer_frequencies(timer: int) -> dict[int, float]:
    """``{prescaler: PWM frequency in Hz}`` of ``timer`` in the mode Arduino's init() sets."""
    if timer == MILLIS_TIMER:
        return {TIMER0_PRESCALER: TIMER0_FREQUENCY_HZ}
    return {n: F_CPU_HZ / (510.0 * n) for n in sorted(TIMER_PRESCALERS[timer])}


def _fmt_hz(f: float) -> str:
    return f"{f:.1f}"


def _check_pin(field: str, pin: object) -> int:
    if isinstance(pin, bool) or not isinstance(pin, int):
        raise SpecError(field, f"expected a Mega pin number 2..{N_PINS - 1}, got {pin!r}")
    if pin in SERIAL0_PINS:
        raise SpecError(field, f"pin {pin} is Serial0 {SERIAL0_PINS[pin]} (the host link); "
                               f"expected a pin 2..{N_PINS - 1}")
    if not 0 <= pin < N_PINS:
        raise SpecError(field, f"expected a Mega pin number 2..{N_PINS - 1}, got {pin}")
    return pin


def plan_pins(board, frequencies_hz: Sequence[float] | None = None) -> PinPlan:
    """Validate ``board.wheels`` (a :class:`arssmc.core.spec.Board`) and plan the PWM timers.

    ``frequencies_hz`` gives one PWM frequency per wheel (default: ``board.pwm_frequency_hz``
    for all). Raises :class:`SpecError` naming the offending field.
    """
    wheels = tuple(board.wheels)
    if len(wheels) != 4:
        raise SpecError("board.wheels", f"expected 4 [[board.wheels]] entries, got {len(wheels)}")
    freqs = tuple(frequencies_hz) if frequencies_hz is not None else (board.pwm_frequency_hz,) * 4
    if len(freqs) != 4:
        raise ValueError(f"frequencies_hz: expected 4 values, got {len(freqs)}")

    used: dict[int, str] = {}  # pin -> field that took it

    def take(field: str, pin: int) -> None:
        if pin in used:
            raise SpecError(field, f"pin {pin} is already used by {used[pin]}; expected each pin once")
        used[pin] = field

    plans = []
    for i, w in enumerate(wheels):
        base = f"board.wheels[{i}]"
        pwm = _check_pin(f"{base}.pwm", w.pwm)
        if pwm not in PWM_PINS:
            raise SpecError(f"{base}.pwm", f"pin {pwm} has no PWM output on the ATmega2560; expected "
                                           f"one of {', '.join(str(p) for p in sorted(PWM_PINS))}")
        take(f"{base}.pwm", pwm)
        dirs = tuple(w.dir)
        if not 1 <= len(dirs) <= 2:
            raise SpecError(f"{base}.dir", f"expected 1 or 2 direction pins, got {len(dirs)}")
        for k, d in enumerate(dirs):
            field = f"{base}.dir" if len(dirs) == 1 else f"{base}.dir[{k}]"
            take(field, _check_pin(field, d))
        timer, channel = PWM_PINS[pwm]
        plans.append(WheelPinPlan(wheel=i, pwm_pin=pwm, timer=timer, channel=channel, dir_pins=dirs))

    # one frequency per timer; each must be one the timer can make
    freq_field = "board.pwm_frequency_hz"
    by_timer: dict[int, list[int]] = {}
    for p in plans:
        by_timer.setdefault(p.timer, []).append(p.wheel)
    timers = []
    for timer in sorted(by_timer):
        ws = by_timer[timer]
        first = ws[0]
        for w in ws[1:]:
            if abs(freqs[w] - freqs[first]) > FREQ_TOLERANCE * freqs[first]:
                raise SpecError(
                    f"board.wheels[{w}].pwm",
                    f"timer {timer} conflict: pin {plans[w].pwm_pin} (wheel {w + 1}) asks for "
                    f"{_fmt_hz(freqs[w])} Hz but pin {plans[first].pwm_pin} (wheel {first + 1}) on the "
                    f"same timer asks for {_fmt_hz(freqs[first])} Hz; wheels on one timer share "
                    f"its frequency")
        want = freqs[first]
        options = timer_frequencies(timer)
        if timer == MILLIS_TIMER:
            if abs(want - TIMER0_FREQUENCY_HZ) > FREQ_TOLERANCE * TIMER0_FREQUENCY_HZ:
                pins = ", ".join(str(plans[w].pwm_pin) for w in ws)
                raise SpecError(
                    f"board.wheels[{first}].pwm",
                    f"pin {pins} is on timer 0, which also runs millis()/micros(): its PWM "
                    f"frequency is fixed at {_fmt_hz(TIMER0_FREQUENCY_HZ)} Hz, but "
                    f"{freq_field} is {want:g} Hz; use another PWM pin or "
                    f"{freq_field} = {TIMER0_FREQUENCY_HZ:g}")
            timers.append(TimerPlan(timer, "fast 8-bit (millis, unchanged)", TIMER0_PRESCALER,
                                    0b011, TIMER0_FREQUENCY_HZ, False, tuple(ws)))
            continue
        match = [n for n, f in options.items() if abs(want - f) <= FREQ_TOLERANCE * f]
        if not match:
            valid = ", ".join(_fmt_hz(f) for f in sorted(options.values(), reverse=True))
            pins = ", ".join(str(plans[w].pwm_pin) for w in ws)
            raise SpecError(
                freq_field,
                f"{want:g} Hz cannot be made by timer {timer} (pin {pins}) in 8-bit phase-correct "
                f"PWM; expected one of {valid} Hz (within 1 %)")
        n = match[0]
        timers.append(TimerPlan(timer, "phase-correct 8-bit", n, TIMER_PRESCALERS[timer][n],
                                options[n], True, tuple(ws)))
    return PinPlan(wheels=tuple(plans), timers=tuple(timers))
