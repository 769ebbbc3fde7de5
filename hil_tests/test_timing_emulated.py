"""arssmc timing on the emulated ATmega2560: the harness's measuring aids, then the default profile.

The first tests drive the harness's stack painting, interrupt accounting, call profiling and
region snapshots with the fixture firmware (``fixtures/board_fixture.c``, whose cycle counts
are known exactly). The rest run ``timing_report`` on the default profile for a few seconds of
each trajectory and check its figures against the firmware's own telemetry and the ELF.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from arssmc.boards.emulated import EmulatedBoard
from arssmc.boards.emulated_elf import elf_symbols, stack_paint_address
from arssmc.boards.simavr_harness import EmulatorError

pytestmark = pytest.mark.emulator

TIMER0_ISR_CYCLES = 36  # fixture's TIMER0_OVF: vector jmp 3 + 5 push 10 + in/eor 2 + 2 lds 4 + adiw 2 + 2 sts 4 + 5 pop 10 + out 1
RET_CYCLES = 5  # RET with a 3-byte PC
TIMER0_PERIOD = 16384  # fixture: timer 0 /64, 8-bit
DURATION_S = 4.0  # of each trajectory in the report tests
DIAG_WIRE_B = 59  # a DIAG frame on the wire (protocol.toml: 52-byte body)
OFFSET_RANGE = (64, 160)  # cycles: code between the step/telemetry markers and the micros() samples


def test_stack_painting_gives_the_high_water_mark_and_repaints_at_reset(fixture_elf):
    paint = stack_paint_address(fixture_elf)
    syms = elf_symbols(fixture_elf)
    assert paint == max(syms["_end"], syms["__bss_end"]) & 0xFFFF
    with EmulatedBoard(fixture_elf, stack_paint_from=paint) as board:
        board.open_serial()
        board.run_cycles(20 * 16000)
        mark = board.stack()
        assert mark.from_addr == paint and mark.ramend == 0x21FF
        assert 3 <= mark.used_bytes < 64  # main's return address, tx/ISR frames
        assert mark.lowest_addr + mark.used_bytes == 0x2200
        assert mark.free_bytes == mark.lowest_addr - paint
        board.reset()
        assert board.stack().used_bytes == 0  # repainted by the reset
        board.run_cycles(20 * 16000)
        assert board.stack().used_bytes == mark.used_bytes  # the same program, the same depth
        assert board.stack(0x2000).from_addr == 0x2000
    with EmulatedBoard(fixture_elf) as board:
        board.run_cycles(1000)
        with pytest.raises(EmulatorError, match="--paint"):
            board.stack()


def test_interrupt_accounting_is_cycle_exact(fixture_elf):
    with EmulatedBoard(fixture_elf) as board:
        port = board.open_serial()
        res = board.run_cycles(40 * TIMER0_PERIOD)
        isr = board.interrupts()
        t0 = isr[23]  # TIMER0_OVF
        assert t0.count in (res.cycle // TIMER0_PERIOD - 1, res.cycle // TIMER0_PERIOD)  # the last may be due
        assert t0.max_cycles == TIMER0_ISR_CYCLES and t0.sum_cycles == TIMER0_ISR_CYCLES * t0.count
        assert t0.in_region_count + t0.in_call_count + t0.idle_count == t0.count
        assert 25 not in isr  # nothing received yet
        port.write(b"0123456789")
        for _ in range(100):  # the fixture stalls reception 20 ms in every 50
            board.run_cycles(16000)
        rx = board.interrupts()[25]  # USART0_RX, one per byte
        assert rx.count == 10 and rx.sum_cycles == rx.max_cycles * 10  # one straight code path


RETI_FIXTURE = r"""
#include <avr/io.h>
#include <avr/interrupt.h>
ISR(TIMER0_OVF_vect, ISR_NAKED) { __asm__ __volatile__("reti"); }
int main(void)
{
    TCCR0B = _BV(CS00);
    TIMSK0 = _BV(TOIE0);
    for (;;) {
        while (!(TIFR0 & _BV(TOV0)))
            ;
        /* begin; sei; nop (runs before the pending ISR); ISR = jmp + reti; nop; cli; end */
        __asm__ __volatile__("ldi r24, 1\n\tldi r25, 0x81\n\tout %[g], r24\n\tsei\n\tnop\n\tnop\n\t"
                             "cli\n\tout %[g], r25\n\t" :: [g] "I"(_SFR_IO_ADDR(GPIOR0)) : "r24", "r25");
    }
}
"""


def _build_fixture(tmp_path, name: str, source: str, *defines: str):
    """``source`` compiled for the ATmega2560 (-Os) into ``tmp_path/name.elf``; skips without avr-gcc."""
    avr_gcc = shutil.which("avr-gcc")
    if avr_gcc is None:
        pytest.skip("avr-gcc is not installed")
    src = tmp_path / f"{name}.c"
    src.write_text(source)
    elf = tmp_path / f"{name}.elf"
    subprocess.run([avr_gcc, "-mmcu=atmega2560", "-Os", *defines, "-o", str(elf), str(src)], check=True)
    return elf


def test_simavr_charges_5_cycles_of_interrupt_response_and_reti(tmp_path):
    from arssmc.boards.emulated_mcu import ISR_HW_OVERHEAD_CYCLES, SIMAVR_ISR_SHORTFALL_CYCLES

    elf = _build_fixture(tmp_path, "reti", RETI_FIXTURE)
    with EmulatedBoard(elf) as board:
        board.run_cycles(20000)
        region = board.regions()[1]
        isr = board.interrupts()[23]
    assert region.min_cycles == region.max_cycles and abs(region.count - isr.count) <= 1 and isr.count > 10
    assert isr.max_cycles == 3  # the vector's JMP: entry to the start of RETI
    # sei 1 + nop 1 + (the vector's jmp 3) + nop 1 + cli 1 = 7, plus simavr's response + RETI;
    # the ATmega2560 spends 5 + 5 on those
    assert region.max_cycles - 7 == ISR_HW_OVERHEAD_CYCLES - SIMAVR_ISR_SHORTFALL_CYCLES == 5


NESTED_FIXTURE = r"""
#include <avr/io.h>
#include <avr/interrupt.h>
ISR(TIMER0_OVF_vect, ISR_NAKED) { __asm__ __volatile__("reti"); }
int main(void)
{
    TCCR0B = _BV(CS00);
    TIMSK0 = TIMER0_IRQ ? _BV(TOIE0) : 0;
    for (;;) {
        while (!(TIFR0 & _BV(TOV0)))
            ;
        /* begin 2; begin 1; sei; nop; (the pending ISR: jmp + reti); nop; cli; end 1; end 2 */
        __asm__ __volatile__("ldi r22, 2\n\tldi r23, 0x82\n\tldi r24, 1\n\tldi r25, 0x81\n\t"
                             "out %[g], r22\n\tout %[g], r24\n\tsei\n\tnop\n\tnop\n\tcli\n\t"
                             "out %[g], r25\n\tout %[g], r23\n\t"
                             :: [g] "I"(_SFR_IO_ADDR(GPIOR0)) : "r22", "r23", "r24", "r25");
        TIFR0 = _BV(TOV0);  /* without the interrupt: clear the flag by hand */
    }
}
"""


@pytest.mark.parametrize("irq", [1, 0], ids=["with-isr", "without-isr"])
def test_isr_runs_inside_each_region_occurrence_are_exact(tmp_path, irq):
    """Region 1 = ``sei; nop; nop; cli`` (4 cycles of code), region 2 = region 1 plus its end
    marker and region 1's begin marker (6). With the timer-0 interrupt on, the empty ISR
    (its vector's JMP, 3 cycles) runs inside both, and simavr adds 5 for response + RETI:
    the pairs carry that run, and the net cycles are the code's alone, as without it."""
    from arssmc.boards.emulated_mcu import SIMAVR_ISR_CHARGE_CYCLES
    from arssmc.boards.harness_replies import RegionPair

    elf = _build_fixture(tmp_path, "nested", NESTED_FIXTURE, f"-DTIMER0_IRQ={irq}")
    with EmulatedBoard(elf, record_pairs=1000) as board:
        board.run_cycles(20000)
        pairs = board.region_pairs()
        isr = board.interrupts().get(23)
    assert SIMAVR_ISR_CHARGE_CYCLES == 5
    inner = [p for p in pairs if p.region == 1]
    outer = [p for p in pairs if p.region == 2]
    assert len(inner) > 10 and len(outer) in (len(inner), len(inner) - 1)  # the slice may end between
    # each outer occurrence completes right after its inner one
    assert all(o.begin < i.begin and i.end < o.end for i, o in zip(inner, outer))
    isr_cycles, isr_count = (3, 1) if irq else (0, 0)
    assert set(inner) == {RegionPair(1, p.begin, p.end, isr_cycles, isr_count) for p in inner}
    assert {p.cycles for p in inner} == {4 + irq * (3 + 5)} and {p.net_cycles for p in inner} == {4}
    assert {(p.cycles, p.isr_cycles, p.isr_count) for p in outer} == {(6 + irq * 8, isr_cycles, isr_count)}
    assert {p.net_cycles for p in outer} == {6}
    if irq:  # every run began inside the regions; the last may have ended before the slice did
        assert isr.max_cycles == 3 and isr.in_region_count == isr.count
        assert isr.count - sum(p.isr_count for p in inner) in (0, 1)
    else:
        assert isr is None


def test_call_profiling_times_every_call(fixture_elf):
    pc = elf_symbols(fixture_elf)["fixture_just_return"]
    with pytest.raises(ValueError, match="batch"):
        EmulatedBoard(fixture_elf, profile_pcs=[pc], batch_cycles=1000)
    with EmulatedBoard(fixture_elf, profile_pcs=[pc]) as board:
        board.open_serial()
        board.run_cycles(5 * 16000)
        c = board.calls()[pc]
        assert (c.count, c.min_cycles, c.max_cycles, c.sum_cycles) == (1, RET_CYCLES, RET_CYCLES, RET_CYCLES)
        assert c.outside_count == 0  # called inside region 2


def test_snapshots_at_each_region_begin(fixture_elf):
    with EmulatedBoard(fixture_elf, snap_region=3, record_pairs=1000) as board:
        board.open_serial()
        board.run_cycles(30 * TIMER0_PERIOD)
        snaps = board.snapshots()
        begins = [p.begin for p in board.region_pairs() if p.region == 3]
        assert [s.cycle for s in snaps] == begins and len(snaps) >= 25
        counts = [s.isr_in_region_count + s.isr_idle_count + s.isr_in_call_count for s in snaps]
        assert all(b - a == 1 for a, b in zip(counts, counts[1:]))  # one timer-0 ISR per tick
        assert board.snapshots() == []  # emptied
        assert board.snaps_dropped == 0


# ---------------------------------------------------------------------------- the default profile
@pytest.fixture(scope="module")
def report(tmp_path_factory, mega_spec):
    from arssmc.timing.report import timing_report

    return timing_report(mega_spec, duration_s=DURATION_S, jobs=2,
                         work_dir=tmp_path_factory.mktemp("timing"), log=lambda msg: None)


@pytest.fixture(scope="module")
def emulator_run(tmp_path_factory, mega_spec):
    from arssmc.timing.emulator import measure_emulated

    return measure_emulated(mega_spec, "arssmc", "I", DURATION_S, tmp_path_factory.mktemp("timing-run"))


def _frames_left_at_the_end(spec) -> int:
    """TELEMETRY frames a run may end with still on the UART: the last one, and those queued
    behind a DIAG frame when the profile sends DIAG (a DIAG longer than a TELEMETRY frame
    delays two)."""
    return 1 + (-(-DIAG_WIRE_B // 49) if spec.board.telemetry_diag_every else 0)


def test_firmware_step_time_matches_the_emulator_within_its_resolution(emulator_run, report, mega_spec):
    from arssmc.timing.cycles import MICROS_RESOLUTION_CYCLES as RES

    r = emulator_run
    n = r.fw_step_cycles.size
    assert abs(n - r.step_cycles.size) <= _frames_left_at_the_end(mega_spec) and n >= DURATION_S * 200
    assert np.all(r.fw_step_cycles % RES == 0)  # micros() x 16
    d = r.fw_step_cycles - r.emu_fw_interval[:n]
    offset = -np.median(d[d >= np.median(d) - RES])  # stated: 64..160 cycles, the code around the samples
    assert OFFSET_RANGE[0] <= offset <= OFFSET_RANGE[1]
    resid = d + offset
    max_isr = report["cpu"]["interrupts"]["max_isr_cycles_hw"]
    assert np.all(resid < RES + 24)  # the offset is estimated; micros() has a 2-cycle branch
    assert np.all(resid > -RES - 24 - 2 * max_isr)  # an ISR between a marker and a sample
    # most steps have no ISR in the ~100 cycles around the two timer samples
    assert np.mean(np.abs(resid) < RES) >= 0.7
    for traj, fw in report["firmware"]["trajectories"].items():
        assert fw["cross_check"]["ok"], (traj, fw["cross_check"])
        assert OFFSET_RANGE[0] <= fw["cross_check"]["offset_cycles"] <= OFFSET_RANGE[1]


def test_steps_phases_and_overruns(emulator_run, report, mega_spec):
    r = emulator_run
    phase_sum = sum(r.phases[name] for name in r.phases)
    assert np.all(r.step_cycles >= phase_sum)
    assert r.running.sum() >= DURATION_S * 200 - 5
    assert np.all(r.phases["law"][r.running] > 0) and np.all(r.phases["telemetry"] > 0)
    # the firmware's interval ends where the telemetry phase begins
    assert np.all(r.emu_fw_interval <= r.step_cycles - r.phases["telemetry"])
    for traj, fw in report["firmware"]["trajectories"].items():
        assert fw["fw_overruns"] == 0 and fw["emulator_schedule"]["overruns"] == 0, traj
        assert fw["emulator_schedule"]["slips"] == 0
        assert fw["slips_check"] == {"firmware": 0, "emulator": 0, "steps": fw["telemetry_frames"],
                                     "ok": True}, traj
        assert fw["pairs_dropped"] == 0 and fw["unmatched_steps"] <= _frames_left_at_the_end(mega_spec)
    step = report["cpu"]["step"]
    assert step["max"] == max(t["max"] for t in step["per_trajectory"].values())


def test_net_of_interrupts_agrees_with_the_interrupt_accounting(emulator_run, report):
    from arssmc.boards.emulated_mcu import SIMAVR_ISR_CHARGE_CYCLES, SIMAVR_ISR_SHORTFALL_CYCLES

    r = emulator_run
    for name in r.phases:
        assert np.all(r.phases_net[name] <= r.phases[name]) and np.all(r.phases_net[name] >= 0), name
    # per board period, the snapshots count the ISR runs in the step (5 hw cycles each)
    ok = np.isfinite(r.step_isr_hw)
    count = np.rint(r.step_isr_hw[ok] / SIMAVR_ISR_SHORTFALL_CYCLES).astype(np.int64)
    taken_out = (r.step_cycles - r.step_net_cycles)[ok]
    longest = max(s["max"] for s in r.isr.values())
    assert np.all(taken_out[count == 0] == 0) and np.mean(count > 0) > 0.5  # most steps have ISRs
    assert np.all(taken_out >= count * SIMAVR_ISR_CHARGE_CYCLES)
    assert np.all(taken_out <= count * (longest + SIMAVR_ISR_CHARGE_CYCLES))
    core, core_net = report["cpu"]["core"], report["cpu"]["core"]["net"]
    assert core_net["max"] <= core["max"] and core_net["count"] == core["count"]
    assert report["cpu"]["core"]["meets_target"] == (core_net["max"] <= 16_000)


def test_interrupt_load_matches_the_traffic(report, mega_spec):
    v = report["cpu"]["interrupts"]["vectors"]
    assert v["USART0_RX"]["per_period"] == pytest.approx(23, abs=1)  # one per POSE_ONLY byte
    every = mega_spec.board.telemetry_diag_every
    sent = 49 + (DIAG_WIRE_B / every if every else 0.0)  # one per TELEMETRY and DIAG byte
    assert v["USART0_UDRE"]["per_period"] == pytest.approx(sent, abs=1.5)
    # the driver's ISRs (rt_hal_uart_isr.S), exact: response 5 + jmp 3 + body to reti inclusive
    # RX: 45, 46 for a 0x00 (it also notes the ring index after it); one 0x00 per 23-byte POSE_ONLY
    assert v["USART0_RX"]["max_cycles_hw"] == 46
    assert 45 < v["USART0_RX"]["mean_cycles_hw"] < 45 + 1 / 22
    assert v["USART0_UDRE"]["max_cycles_hw"] == 37  # the last byte of a frame turns UDRIE off
    assert 35 < v["USART0_UDRE"]["mean_cycles_hw"] < 35 + 2 / 40  # 35 for the others
    assert v["TIMER0_OVF"]["per_period"] == pytest.approx(5e-3 / 1.024e-3, abs=0.1)
    b = report["cpu"]["budget"]
    # poll_serial outside the step, per period (ISRs inside its calls included): 1,961 mean in
    # this run with 23-byte POSE_ONLY frames (2,912 with 39-byte POSE); 3,543 over full runs
    # before the firmware slept between periods (the ISRs that landed in empty polls now land in
    # the sleep), 5,776 before whole-frame decoding
    assert b["decode_measured"] and 1500 < b["decode_outside_cycles"]["mean"] < 2300
    assert b["empty_poll_cycles"] == 24  # poll_serial with no complete frame: rx_ready() only
    assert b["busy_cycles"] > b["worst_step_cycles"]


def test_lean_serial_path_replaces_hardware_serial(report, emulator_run, mega_spec):
    """The firmware's USART0 vectors are the runtime's own (rt_hal_uart_isr.S); Arduino's
    HardwareSerial/Print are not linked; the telemetry phase (pack, CRC + COBS, ring copy)
    stays within its measured cost in the periods that send no DIAG (2,114 cycles worst with
    this firmware; Arduino's Serial path took 8,407); a DIAG period also frames the DIAG."""
    syms = elf_symbols(emulator_run.build["elf"])
    assert not [k for k in syms if "HardwareSerial" in k or "Print" in k or k == "Serial"]
    for vec in ("__vector_25", "__vector_26"):  # USART0 RX complete, data register empty
        assert syms[vec] != syms["__bad_interrupt"]
    assert {"rt_hal_rx_buf", "rt_hal_tx_buf"} <= set(syms)
    # the ISRs address a ring slot as (hi8(ring), index): each ring starts at a multiple of 256
    assert syms["rt_hal_rx_buf"] % 256 == 0 and syms["rt_hal_tx_buf"] % 256 == 0
    tel = emulator_run.phases["telemetry"]
    every = mega_spec.board.telemetry_diag_every
    assert np.mean(tel > 2_300) <= (1.0 / every if every else 0.0) + 0.002  # only DIAG periods
    assert tel.max() <= 6_000  # a DIAG period (52-byte body): 5,065 cycles worst over whole trajectories I and II
    # GPIOR1/GPIOR2 (I/O 0x2a/0x2b, data 0x4a/0x4b) belong to the UART ISRs, which keep r30/r31
    # there: no other code of the firmware touches them
    dis = subprocess.run(["avr-objdump", "-d", emulator_run.build["elf"]], capture_output=True,
                         text=True, check=True).stdout
    users, func = set(), None
    for line in dis.splitlines():
        if line.endswith(">:"):
            func = line.split("<", 1)[1][:-2]
            continue
        ins = line.split("\t")
        if len(ins) >= 3 and ins[2].strip() in ("in", "out", "sbi", "cbi", "sbic", "sbis", "lds", "sts"):
            ops = [o.strip() for o in ins[3].split(";")[0].split(",")]
            if {"0x2a", "0x2b", "0x004A", "0x004B"} & set(ops):
                users.add(func)
    assert users == {"__vector_25", "__vector_26"}, users


def test_memory_figures_come_from_the_elf_and_the_painted_stack(report, emulator_run):
    from arssmc_codegen import pio

    mem = report["memory"]
    flash, ram = pio.elf_memory_usage(emulator_run.build["elf"])
    assert (emulator_run.build["flash_bytes"], emulator_run.build["ram_bytes"]) == (flash, ram)
    assert mem["flash_bytes"] >= flash and mem["static_ram_bytes"] >= ram
    # 61 B in this run since TELEMETRY is packed in place (116 B with a struct on the stack)
    assert 32 <= mem["stack_high_water_bytes"] <= 1024
    # the static bound covers paths the runs never took (HELLO_REQUEST): never below the mark
    assert mem["stack_high_water_bytes"] <= mem["stack_static_bound_bytes"] <= 2048
    assert mem["stack_worst_bytes"] == mem["stack_static_bound_bytes"]
    assert mem["ram_total_bytes"] == mem["static_ram_bytes"] + mem["stack_worst_bytes"]
    assert mem["sram_bytes"] == 8192 and mem["ram_free_bytes"] > 4096
    assert mem["su"]["functions"] > 20 and not mem["su"]["unbounded"]


def test_default_profile_is_feasible(report):
    v = report["verdict"]
    others = [c for c in v["checks"] if c["name"] != "cpu" and not c["ok"]]
    assert not others, others  # serial, memory, sampled-data, chatter, counters, runs
    sd = report["sampled_data"]["trajectories"]
    assert all(a["ok"] and a["margin"] >= 20 for t in sd.values() for a in t["axes"].values())
    cpu = next(c for c in v["checks"] if c["name"] == "cpu")
    assert cpu["ok"], cpu
    assert v["verdict"] == "FEASIBLE"
    # the spec's budget (70 %) holds, with room: at most 50 % worst case over the whole
    # trajectories I and II
    assert report["cpu"]["budget"]["utilisation"] <= 0.5


def test_timing_measures_a_user_trajectory_and_sweeps_over_it(tmp_path, monkeypatch, capsys, mega_spec):
    import json
    from pathlib import Path

    from arssmc import cli
    from arssmc.timing import emulator

    circle = Path(__file__).resolve().parents[1] / "examples" / "trajectories" / "circle_linear.toml"
    monkeypatch.setattr(emulator, "DEFAULT_WORK_DIR", tmp_path / "build")
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["timing", "--spec", "mega-adk", "--trajectory", str(circle), "--duration", "3",
                   "--sweep", "--json", "t.json"])
    out = capsys.readouterr().out
    assert rc == 0 and "verdict: FEASIBLE" in out
    doc = json.loads((tmp_path / "t.json").read_text())
    t = str(circle)
    assert doc["trajectories"] == [t] and list(doc["firmware"]["trajectories"]) == [t]
    run = doc["runs"][t]
    assert run["emulator"]["state"] == "ok" and run["emulator_periods"] == 601  # 3 s at 200 Hz
    assert run["link"]["telemetry_frames"] >= 599 and doc["firmware"]["trajectories"][t]["fw_overruns"] == 0
    built = emulator.project_dir(mega_spec, "arssmc", t, tmp_path / "build")
    assert [d for d in (tmp_path / "build").iterdir()] == [built]  # one build: the trajectory's
    rows = {r["rate_hz"]: r for r in doc["sweep"]["rates"]}
    assert rows[200.0]["feasible"] and rows[200.0]["model_ok"] and 0 < rows[200.0]["mu_over_limit"] < 1
    assert doc["sweep"]["highest_feasible_hz"] >= 200.0

