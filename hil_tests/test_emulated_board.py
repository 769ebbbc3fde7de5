"""The emulated board (simavr harness + Python driver) against a fixture firmware.

The fixture ``hil_tests/fixtures/board_fixture.c`` is plain C for the ATmega2560; its
header comment lists what it does and the exact cycle counts asserted here.
"""

from __future__ import annotations

import random
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from arssmc.boards.emulated import EmulatedBoard
from arssmc.boards.emulated_mcu import F_CPU
from arssmc.boards.simavr_harness import EmulatorError, harness_path

pytestmark = pytest.mark.emulator

FIXTURES = Path(__file__).parent / "fixtures"
HELLO = b"HELLO arssmc fixture\r\n"
PWM_PINS = (2, 3, 4, 5, 6, 7, 8, 44, 45, 46)
DIR_PINS = (22, 23, 24, 25, 26, 27, 28, 29)
SLICE = 80_000  # 5 ms, one 200 Hz control period
CHANGE_CYCLE = 20 * 16384  # timer-0 overflow 20: the fixture changes its outputs


def board_for(elf: Path, **kw) -> EmulatedBoard:
    kw.setdefault("pwm_pins", PWM_PINS)
    kw.setdefault("dir_pins", DIR_PINS)
    return EmulatedBoard(elf, **kw)


def run_until(board: EmulatedBoard, port, want: int, max_slices: int = 400) -> bytes:
    """Run 5 ms slices until `want` bytes came back (or the budget is spent)."""
    got = bytearray()
    for _ in range(max_slices):
        board.run_cycles(SLICE)
        got += port.read(65536)
        if len(got) >= want:
            break
    return bytes(got)


def test_hello_arrives_intact_because_the_cpu_is_held(fixture_elf):
    with board_for(fixture_elf) as board:
        time.sleep(0.2)  # the held CPU prints nothing while the host is slow to open
        port = board.open_serial()
        assert board.stats()["cycle"] == "0"
        res = board.run_cycles(SLICE)
        assert res.state == "running"
        assert res.cycle >= SLICE
        assert port.in_waiting == len(HELLO)  # visible as soon as the reply is in
        assert port.read(4096) == HELLO  # all of it, right after the slice


def test_echo_burst_is_complete_and_in_order(fixture_elf):
    burst = random.Random(1234).randbytes(2000)
    with board_for(fixture_elf) as board:
        port = board.open_serial()
        assert run_until(board, port, len(HELLO)) == HELLO
        port.write(burst)
        echoed = run_until(board, port, len(burst))
        assert len(echoed) == len(burst)
        assert echoed == burst
        stats = board.stats()
        assert int(stats["rx_fed"]) == len(burst)
        assert int(stats["rxq"]) == 0
        # the fixture stops reading for 20 ms in every 50: the FIFO filled up, the
        # harness saw XOFF and held the bytes back instead of dropping them
        assert int(stats["xoff_events"]) >= 1


def test_input_is_paced_at_the_frame_time(fixture_elf):
    with board_for(fixture_elf) as board:
        port = board.open_serial()
        run_until(board, port, len(HELLO))
        port.write(b"x" * 200)
        res = board.run_cycles(SLICE)  # 80000 cycles hold at most 53 frames of 1528
        frame = int(board.ready["frame_cycles"])
        assert frame == -(-F_CPU * 11 // 115200)
        assert res.rx_total == 200
        fed = 200 - res.rx_pending
        assert 0 < fed <= SLICE // frame + 1


def test_pwm_duties_and_direction_pins(fixture_elf):
    with board_for(fixture_elf) as board:
        res = board.run_cycles(10 * 16000)  # 10 ms: boot values
        assert res.pwm_duties == (
            64 / 255,      # pin 2, OC3B phase correct
            128 / 255,     # pin 3, OC3C
            101 / 256,     # pin 4, OC0B fast PWM: (OCR + 1) / 256
            200 / 255,     # pin 5, OC3A
            1 / 255,       # pin 6, OC4A
            1.0,           # pin 7, analogWrite(255): channel off, PORT bit 1
            0.0,           # pin 8, analogWrite(0): channel off, PORT bit 0
            0.0,           # pin 44, OC5C never connected, PORT bit 0
            600 / 800,     # pin 45, OC5B, TOP = ICR5 = 800 (16-bit writes)
            200 / 800,     # pin 46, OC5A
        )
        assert res.dir_levels == (1, 0, 1, 0, 0, 1, 0, 1)  # PORTA = 0xA5
        assert all(0 < c < 10 * 16000 for c in res.pwm_changed[:6])
        assert res.pwm_changed[6] == res.pwm_changed[7] == 0  # pins 8, 44 stayed at 0

        res = board.run_cycles(20 * 16000)  # to 30 ms: after the change at overflow 20
        assert res.pwm_duties[0] == 32 / 255      # pin 2
        assert res.pwm_duties[1] == 0.0           # pin 3: analogWrite(0)
        assert res.pwm_duties[6] == 1.0           # pin 8: analogWrite(255)
        assert res.pwm_duties[9] == 0x123 / 800   # pin 46: high byte first
        assert res.pwm_duties[2:6] == (101 / 256, 200 / 255, 1 / 255, 1.0)
        assert res.dir_levels == (0, 1, 0, 1, 1, 0, 1, 0)  # PORTA = 0x5A
        for i in (0, 1, 6, 9):
            assert CHANGE_CYCLE < res.pwm_changed[i] < CHANGE_CYCLE + 5000
        assert all(CHANGE_CYCLE < c < CHANGE_CYCLE + 5000 for c, lvl in
                   zip(res.dir_changed, res.dir_levels))


def test_region_cycle_counts_are_exact(fixture_elf):
    with board_for(fixture_elf, record_pairs=1000) as board:
        board.run_cycles(10 * 16000)
        regs = board.regions()
        assert (regs[1].count, regs[1].last_cycles, regs[1].min_cycles,
                regs[1].max_cycles) == (1, 302, 302, 302)  # DEC/BRNE loop
        assert (regs[2].count, regs[2].last_cycles) == (1, 10)  # CALL + RET, 3-byte PC
        assert regs[3].min_cycles == regs[3].max_cycles == 52  # STS markers
        assert regs[3].count in (7, 8)  # once per 16384-cycle overflow after the hello
        assert 4 not in regs  # begun, never ended
        assert board.unmatched_region_ends == 1

        board.run_cycles(50 * 16384)
        regs2 = board.regions()
        assert regs2[3].window_count in (49, 50, 51)
        assert regs2[3].count == regs[3].count + regs2[3].window_count
        assert regs2[3].window_min_cycles == regs2[3].window_max_cycles == 52
        assert regs2[3].sum_cycles == 52 * regs2[3].count
        assert regs2[1].window_count == 0 and regs2[1].count == 1

        pairs = board.region_pairs()
        assert [p[0] for p in pairs[:2]] == [1, 2]
        ticks = [p for p in pairs if p[0] == 3]
        assert len(ticks) == regs2[3].count
        assert all(t.cycles == 52 and (t.isr_cycles, t.isr_count) == (0, 0) for t in ticks)  # under cli
        starts = [t.begin for t in ticks]
        assert all(15000 < b2 - b1 < 18000 for b1, b2 in zip(starts, starts[1:]))
        assert board.region_pairs() == []


def test_two_instances_run_in_parallel_without_collision(fixture_elf):
    payloads = [random.Random(seed).randbytes(500) for seed in (1, 2)]
    results: dict[int, bytes] = {}
    errors: list[BaseException] = []
    boards = [board_for(fixture_elf).start() for _ in payloads]
    try:
        assert boards[0].pty_path != boards[1].pty_path
        assert boards[0].tmpdir != boards[1].tmpdir

        def work(i: int) -> None:
            try:
                port = boards[i].open_serial()
                assert run_until(boards[i], port, len(HELLO)) == HELLO
                port.write(payloads[i])
                results[i] = run_until(boards[i], port, len(payloads[i]))
            except BaseException as e:  # reported in the main thread
                errors.append(e)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert not errors, errors
        assert results == {0: payloads[0], 1: payloads[1]}
    finally:
        for b in boards:
            b.close()


def test_reset_restarts_the_firmware_and_keeps_the_pty(fixture_elf):
    with board_for(fixture_elf) as board:
        port = board.open_serial()
        assert run_until(board, port, len(HELLO)) == HELLO
        res = board.run_cycles(30 * 16000)
        assert res.pwm_duties[0] == 32 / 255
        before = res.cycle
        cycle = board.reset()
        assert cycle >= before  # time is not rewound
        res = board.run_cycles(5 * 16000)
        assert port.read(4096) == HELLO
        assert res.pwm_duties[0] == 64 / 255  # boot value again
        assert board.regions()[1].count == 2
        assert board.stats()["resets"] == "1"


def test_close_never_hangs(fixture_elf):
    # idle
    board = board_for(fixture_elf).start()
    proc = board._proc
    t0 = time.monotonic()
    board.close()
    assert time.monotonic() - t0 < 5 and proc.returncode == 0

    # in the middle of a long realtime run, with the pty held open by the host
    board = board_for(fixture_elf, mode="realtime").start()
    board.open_serial()
    proc = board._proc
    board.start_seconds(60.0)
    time.sleep(0.3)
    t0 = time.monotonic()
    board.close()
    assert time.monotonic() - t0 < 5
    assert proc.returncode is not None


def test_harness_exits_on_sigterm_and_on_stdin_eof(fixture_elf):
    exe = harness_path()
    for how in ("sigterm", "eof"):
        p = subprocess.Popen([str(exe), str(fixture_elf)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        assert p.stdout.readline().startswith(b"READY pty=")
        if how == "sigterm":
            p.send_signal(signal.SIGTERM)
        else:
            p.stdin.close()
        assert p.wait(timeout=5) == 0
        p.stdout.close()
        if p.stdin and not p.stdin.closed:
            p.stdin.close()


def test_realtime_runs_paced_to_the_wall_clock(fixture_elf):
    with board_for(fixture_elf, mode="realtime") as board:
        port = board.open_serial()
        res = board.run_seconds(0.2)
        assert res.cycle >= 0.2 * F_CPU
        assert 0.19 <= res.wall_s < 2.0
        assert port.read(4096) == HELLO


def test_max_cycles_caps_the_run(fixture_elf):
    with board_for(fixture_elf, max_cycles=100_000) as board:
        res = board.run_cycles(SLICE)
        assert res.state == "running"
        res = board.run_cycles(SLICE)
        assert res.state == "capped"
        assert 100_000 <= res.cycle < 100_010


def test_bad_arguments_raise_clear_errors(fixture_elf, tmp_path):
    with pytest.raises(ValueError, match="pwm_pins"):
        EmulatedBoard(fixture_elf, pwm_pins=(22,))
    with pytest.raises(ValueError, match="mode"):
        EmulatedBoard(fixture_elf, mode="fast")
    with pytest.raises(EmulatorError, match="elf_path"):
        EmulatedBoard(tmp_path / "missing.elf").start()
    junk = tmp_path / "junk.elf"
    junk.write_bytes(b"not an elf")
    with pytest.raises(EmulatorError, match="firmware"):
        EmulatedBoard(junk).start()


def _transcript(elf: Path, **kw) -> list:
    burst = random.Random(99).randbytes(600)
    out = []
    with board_for(elf, **kw) as board:
        port = board.open_serial()
        for i in range(80):
            if i == 3:
                port.write(burst)
            res = board.run_cycles(SLICE)
            out.append((res.cycle, res.state, res.pwm_duties, res.dir_levels,
                        res.pwm_changed, res.dir_changed, res.rx_pending, res.rx_total,
                        res.tx_total, port.read(65536)))
        out.append(sorted((k, v) for k, v in board.regions().items()))
    return out


def test_lockstep_runs_are_deterministic(fixture_elf):
    a = _transcript(fixture_elf)
    b = _transcript(fixture_elf)
    assert a == b
    assert b"".join(row[-1] for row in a[:-1]) == HELLO + random.Random(99).randbytes(600)


def test_simavr_batching_gives_the_same_transcript(fixture_elf):
    assert _transcript(fixture_elf, batch_cycles=1000) == _transcript(fixture_elf)


def test_watchdog_resets_do_not_stall_the_harness(build_fixture):
    elf = build_fixture(FIXTURES / "misbehave_fixture.c", "MISBEHAVE_WDT")
    with EmulatedBoard(elf) as board:
        port = board.open_serial()
        res = board.run_seconds(0.2)  # about 11 watchdog periods of 16 ms
        assert res.state == "running" and res.cycle >= 0.2 * F_CPU
        resets = int(board.stats()["resets"])
        assert 8 <= resets <= 13
        assert port.read(65536) == b"BOOT\r\n" * (resets + 1)


def test_a_crashed_core_is_reported_and_time_still_passes(build_fixture):
    elf = build_fixture(FIXTURES / "misbehave_fixture.c", "MISBEHAVE_CRASH")
    with EmulatedBoard(elf) as board:
        port = board.open_serial()
        res = board.run_cycles(SLICE)
        assert res.state == "crashed"
        assert port.read(4096) == b"BOOT\r\n"
        res = board.run_cycles(SLICE)
        assert (res.state, res.cycle) == ("crashed", 2 * SLICE)
        board.reset()
        assert board.run_cycles(SLICE).state == "crashed"
        assert port.read(4096) == b"BOOT\r\n"


def test_pwm_pins_of_timers_0_1_2(fixture_elf):
    with EmulatedBoard(fixture_elf, pwm_pins=(9, 10, 11, 12, 13)) as board:
        res = board.run_cycles(10 * 16000)
        assert res.pwm_duties == (50 / 255, 60 / 255, 70 / 255, 80 / 255, 91 / 256)
        assert res.dir_levels == ()
