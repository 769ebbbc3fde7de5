"""Pin validation of the generator (codegen/arssmc_codegen/pins.py): every error names its field."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from arssmc.core.errors import SpecError
from arssmc.core.spec import Board, WheelPins, load_spec
from arssmc_codegen.pins import (PWM_PINS, TIMER0_FREQUENCY_HZ, plan_pins, timer_frequencies)


PAPER = Path(__file__).resolve().parents[1] / "profiles" / "paper.toml"


@pytest.fixture(scope="module")
def board() -> Board:
    return load_spec(PAPER).board


def with_wheel(board: Board, i: int, pwm=None, dirs=None, freq=None) -> Board:
    wheels = list(board.wheels)
    w = wheels[i]
    wheels[i] = WheelPins(pwm=w.pwm if pwm is None else pwm, dir=w.dir if dirs is None else tuple(dirs))
    return replace(board, wheels=tuple(wheels),
                   pwm_frequency_hz=board.pwm_frequency_hz if freq is None else freq)


def expect(board: Board, field: str, *words: str) -> SpecError:
    with pytest.raises(SpecError) as info:
        plan_pins(board)
    err = info.value
    assert err.field == field, str(err)
    assert str(err).startswith(field + ":")
    for w in words:
        assert w in str(err), (w, str(err))
    return err


def test_paper_board_plan(board):
    plan = plan_pins(board)
    assert [w.pwm_pin for w in plan.wheels] == [2, 3, 5, 6]
    assert [(w.timer, w.channel) for w in plan.wheels] == [(3, "B"), (3, "C"), (3, "A"), (4, "A")]
    assert [t.timer for t in plan.timers] == [3, 4]
    for t in plan.timers:
        assert t.prescaler == 64 and t.cs_bits == 0b011 and t.configurable
        assert t.frequency_hz == pytest.approx(490.196, abs=1e-3)
    assert plan.timers[0].wheels == (0, 1, 2)


def test_timer_frequencies_of_the_datasheet():
    # F_CPU / (510 N), phase-correct 8-bit
    assert [round(f, 1) for f in timer_frequencies(1).values()] == [31372.5, 3921.6, 490.2, 122.5, 30.6]
    assert [round(f, 1) for f in timer_frequencies(2).values()] == [
        31372.5, 3921.6, 980.4, 490.2, 245.1, 122.5, 30.6]
    assert list(timer_frequencies(0).values()) == [TIMER0_FREQUENCY_HZ]


def test_every_mega_pwm_pin_is_known():
    assert sorted(PWM_PINS) == [*range(2, 14), 44, 45, 46]


def test_pwm_pin_without_timer(board):
    expect(with_wheel(board, 1, pwm=22 + 10), "board.wheels[1].pwm", "pin 32", "no PWM output",
           "2, 3, 4")


def test_pwm_pin_on_serial0(board):
    expect(with_wheel(board, 0, pwm=1), "board.wheels[0].pwm", "Serial0", "TX0")
    expect(with_wheel(board, 0, pwm=0), "board.wheels[0].pwm", "Serial0", "RX0")


def test_direction_pin_on_serial0(board):
    expect(with_wheel(board, 3, dirs=(0,)), "board.wheels[3].dir", "Serial0")
    expect(with_wheel(board, 3, dirs=(30, 1)), "board.wheels[3].dir[1]", "Serial0")


def test_pin_out_of_range(board):
    expect(with_wheel(board, 2, dirs=(70,)), "board.wheels[2].dir", "2..69", "70")
    expect(with_wheel(board, 2, pwm=-3), "board.wheels[2].pwm", "2..69")


def test_pin_used_twice(board):
    err = expect(with_wheel(board, 1, pwm=2), "board.wheels[1].pwm", "pin 2", "board.wheels[0].pwm")
    assert "already used" in str(err)
    expect(with_wheel(board, 2, dirs=(22,)), "board.wheels[2].dir", "board.wheels[0].dir")
    expect(with_wheel(board, 0, dirs=(5,)), "board.wheels[2].pwm", "pin 5", "board.wheels[0].dir")
    expect(with_wheel(board, 1, dirs=(40, 40)), "board.wheels[1].dir[1]", "pin 40")


def test_timer0_pins_fixed_frequency(board):
    err = expect(with_wheel(board, 3, pwm=13), "board.wheels[3].pwm", "timer 0", "millis",
                 "976.6 Hz", "board.pwm_frequency_hz")
    assert "490" in str(err)
    # at timer 0's own frequency pins 4 and 13 are accepted, and setup() leaves timer 0 alone
    b = replace(board, wheels=(WheelPins(4, (22,)), WheelPins(13, (23,)), WheelPins(11, (24,)),
                               WheelPins(12, (25,))), pwm_frequency_hz=976.5625)
    with pytest.raises(SpecError) as info:  # timer 1 cannot make 976.6 Hz
        plan_pins(b)
    assert info.value.field == "board.pwm_frequency_hz" and "timer 1" in str(info.value)
    # timer 2 makes 980.4 Hz: 0.4 % off 976.6 Hz, within 1 %
    b = replace(b, wheels=(WheelPins(4, (22,)), WheelPins(13, (23,)), WheelPins(9, (24,)),
                           WheelPins(10, (25,))))
    plan = plan_pins(b)
    t0 = [t for t in plan.timers if t.timer == 0][0]
    assert not t0.configurable and t0.wheels == (0, 1)
    t2 = [t for t in plan.timers if t.timer == 2][0]
    assert t2.prescaler == 32 and t2.cs_bits == 0b011


def test_frequency_the_timer_cannot_make(board):
    err = expect(replace(board, pwm_frequency_hz=1000.0), "board.pwm_frequency_hz", "1000 Hz",
                 "timer 3", "31372.5", "3921.6", "490.2", "122.5", "30.6", "1 %")
    assert "980.4" not in str(err)  # timer 3 has no prescaler 32
    plan_pins(replace(board, pwm_frequency_hz=3921.6))
    plan_pins(replace(board, pwm_frequency_hz=31372.5 * 1.009))  # within 1 %
    expect(replace(board, pwm_frequency_hz=31372.5 * 1.02), "board.pwm_frequency_hz")


def test_timer_conflict_named(board):
    """Wheels on one timer must share its frequency (per-wheel frequencies)."""
    with pytest.raises(SpecError) as info:
        plan_pins(board, frequencies_hz=(490.2, 3921.6, 490.2, 490.2))
    err = info.value
    assert err.field == "board.wheels[1].pwm"
    assert "timer 3 conflict" in str(err) and "pin 3" in str(err) and "pin 2" in str(err)
    # wheels on different timers may differ
    plan = plan_pins(board, frequencies_hz=(490.2, 490.2, 490.2, 3921.6))
    assert {t.timer: t.prescaler for t in plan.timers} == {3: 64, 4: 8}


def test_two_direction_pins(board):
    plan = plan_pins(with_wheel(board, 0, dirs=(30, 31)))
    assert plan.wheels[0].dir_pins == (30, 31)


def test_pin_errors_surface_through_build_model():
    from arssmc_codegen.model import build_model
    spec = load_spec(PAPER)
    bad = replace(spec, board=with_wheel(spec.board, 2, pwm=50))
    with pytest.raises(SpecError) as info:
        build_model(bad)
    assert info.value.field == "board.wheels[2].pwm"
