"""arssmc.timing without the emulator: budgets, the sampled-data condition, .su parsing, verdict."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from arssmc import cli
from arssmc.timing import chatter, checks, cycles, emulator, link, model, report, sampled_data, sections, stack_usage, sweep, text
from arssmc.core.errors import SpecError
from arssmc.core.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]
MEGA = ROOT / "profiles" / "mega-adk.toml"
MEGA400 = ROOT / "profiles" / "mega-adk-400hz.toml"
PAPER = ROOT / "profiles" / "paper.toml"


# ---------------------------------------------------------------------------- budgets
def test_period_and_wire_sizes():
    assert cycles.period_cycles(200) == 80_000
    assert cycles.period_cycles(500) == 32_000
    sizes = link.wire_sizes()
    # payload = type 1 + seq 2 + body + crc 2; wire = payload + COBS code byte + delimiter
    assert sizes["POSE"] == 1 + 2 + 32 + 2 + 2 == 39
    assert sizes["TELEMETRY"] == 1 + 2 + 42 + 2 + 2 == 49
    assert sizes["DIAG"] == 1 + 2 + 52 + 2 + 2


def test_serial_budget_at_200_hz_115200():
    s = link.serial_budget(200, 115200)
    up, down = s["host_to_board"], s["board_to_host"]
    assert up["bytes_per_period"] == 39 and down["bytes_per_period"] == 49
    assert up["real"]["utilisation"] == pytest.approx(39 * 200 * 10 / 115200)  # 67.7 %
    assert up["simavr"]["utilisation"] == pytest.approx(39 * 200 * 11 / 115200)  # 74.5 %
    assert down["real"]["utilisation"] == pytest.approx(0.8507, abs=1e-4)  # 49 * 200 * 10 / 115200
    assert down["real"]["transfer_ms"] == pytest.approx(49 * 10 / 115200 * 1e3)
    assert s["max_rate_hz_real"] == pytest.approx(11520 / 49)  # 235 Hz: TELEMETRY limits
    assert s["max_rate_hz_simavr"] == pytest.approx(115200 / 11 / 49)
    assert up["real"]["ok"] and down["real"]["ok"]


def test_serial_budget_takes_the_pose_frame_the_rig_sends_for_the_feedback():
    from arssmc.rig import POSE_MESSAGES

    assert POSE_MESSAGES == {"pose": "POSE_ONLY", "pose_velocity": "POSE"}
    s = link.serial_budget(500, 500000, pose_message="POSE_ONLY")
    assert s["frames"]["host_to_board"] == {"POSE_ONLY": 23}
    assert s["host_to_board"]["bytes_per_period"] == 23  # 1 + 2 + 16 + 2 + 2: no tick, no velocity
    assert s["host_to_board"]["real"]["utilisation"] == pytest.approx(23 * 500 * 10 / 500000)


def test_serial_budget_counts_diag_frames_and_fails_beyond_the_line():
    s = link.serial_budget(200, 115200, diag_every=4)
    assert s["board_to_host"]["bytes_per_period"] == pytest.approx(49 + 59 / 4)
    fast = link.serial_budget(2000, 115200)
    assert not fast["board_to_host"]["real"]["ok"]
    assert fast["board_to_host"]["real"]["utilisation"] == pytest.approx(8.507, abs=1e-3)
    s500 = link.serial_budget(500, 500000)
    assert s500["board_to_host"]["real"]["utilisation"] == pytest.approx(0.49)


def test_cpu_budget_arithmetic_and_limited_rate():
    b = cycles.cpu_budget(40_000, 400, 8_000, 80_000, 0.7)
    assert b["busy_cycles"] == 48_400
    assert b["utilisation"] == pytest.approx(0.605)
    assert b["ok"] and b["margin"] == pytest.approx(0.095)
    assert not cycles.cpu_budget(50_000, 400, 8_000, 80_000, 0.7)["ok"]
    # 0.7 budget, 0.5 % of the CPU taken by timer 0, 20,000 cycles per period -> 556 Hz
    assert cycles.cpu_limited_rate(20_000, 0.005, 0.7) == pytest.approx(0.695 * 16e6 / 20_000)
    assert cycles.cpu_limited_rate(20_000, 0.8, 0.7) == 0.0


def test_valid_rates_are_the_generators():
    assert sweep._valid_rate(200) and sweep._valid_rate(500) and sweep._valid_rate(2000)
    assert not sweep._valid_rate(300)  # 3333.3 us
    assert not sweep._valid_rate(150.5)


# ---------------------------------------------------------------------------- sampled data
def test_sampled_data_limit_on_known_numbers():
    mega = load_spec(MEGA).controller.gains_for("arssmc", "I")
    # axis y of the shipped profile: delta 0.5, kd 2 -> 2*0.5/(2*0.005) = 100 at 200 Hz
    assert mega.kd[1] == 2.0 and mega.delta[1] == 0.5
    assert sampled_data.sampled_data_limit("arssmc", mega, 1, 0.005) == pytest.approx(100.0)
    assert sampled_data.sampled_data_limit("arssmc", mega, 1, 0.002) == pytest.approx(250.0)
    paper = load_spec(PAPER).controller
    g1 = paper.gains_for("arssmc", "I")
    # paper Sect. 7.1, axis y: 2 * 0.1 / (18.6 * 0.005) = 2.15 at 200 Hz, 21.5 at 2 kHz
    assert sampled_data.sampled_data_limit("arssmc", g1, 1, 0.005) == pytest.approx(0.2 / (18.6 * 0.005))
    assert sampled_data.sampled_data_limit("arssmc", g1, 1, 0.0005) == pytest.approx(21.505, abs=1e-3)
    g2 = paper.gains_for("arssmc", "II")  # the overrides: delta 0.08, kd_x 23.8
    assert sampled_data.sampled_data_limit("arssmc", g2, 0, 0.005) == pytest.approx(0.16 / (23.8 * 0.005))
    arsmc = load_spec(MEGA).controller.gains_for("arsmc", "I")
    # ARSMC: delta (2 / (kd h) - lam) = 0.5 (200 - 0.5)
    assert sampled_data.sampled_data_limit("arsmc", arsmc, 0, 0.005) == pytest.approx(0.5 * (200 - 0.5))
    assert sampled_data.sampled_data_limit("pid", None, 0, 0.005) == math.inf


def test_mu_trend_growing_capped_and_flat():
    t = np.linspace(0, 10, 1001)
    g = sampled_data.mu_trend(t, 0.5 * t)
    assert g["growing"] and g["slope_per_s"] == pytest.approx(0.5) and g["max"] == pytest.approx(5.0)
    c = sampled_data.mu_trend(t, np.minimum(t, 3.0), cap=3.0)
    assert c["at_cap"] and not c["growing"]
    f = sampled_data.mu_trend(t, np.where(t < 5, t, 5.0))
    assert not f["growing"] and f["final"] == 5.0
    assert sampled_data.mu_trend([], [])["max"] == 0.0


def test_sampled_data_axis_margin_and_outlook():
    t = np.linspace(0, 10, 101)
    a = sampled_data.sampled_data_axis(5.0, sampled_data.mu_trend(t, 0.5 * t), limit=100.0)
    assert a["ok"] and a["margin"] == pytest.approx(20.0)
    assert a["time_to_limit_s"] == pytest.approx(190.0)  # (100 - 5) / 0.5
    capped = sampled_data.sampled_data_axis(5.0, sampled_data.mu_trend(t, 0.5 * t), limit=100.0, cap=5.0)
    assert capped["cap_below_limit"] and "time_to_limit_s" not in capped
    bad = sampled_data.sampled_data_axis(287.0, {"growing": True, "slope_per_s": 1, "final": 287}, limit=2.15)
    assert not bad["ok"] and bad["margin"] < 0.01


def test_chatter_check_flags_a_period_two_oscillation():
    rate = 200.0
    n = 2000
    t = np.arange(n) / rate
    smooth = np.column_stack([np.sin(t)] * 4)
    fast_t = np.arange(10 * n) / (10 * rate)
    fast = np.column_stack([np.sin(fast_t)] * 4)
    ok = chatter.chatter_check(smooth, rate, fast, 10 * rate)
    assert ok["ok"] and ok["tv_ratio"] == pytest.approx(1.0, abs=0.05)
    alternating = smooth + 0.5 * (-1.0) ** np.arange(n)[:, None]
    bad = chatter.chatter_check(alternating, rate, fast, 10 * rate)
    assert not bad["ok"] and bad["tv_ratio"] > 10 and bad["hf_share"] > 0.5
    diverged = chatter.chatter_check(smooth, rate, fast, 10 * rate, slow_ok=False)
    assert not diverged["ok"]


def test_block_means_and_chatter_metrics():
    u = np.arange(20.0).reshape(10, 2)
    m = chatter.block_means(u, 5)
    assert m.shape == (2, 2) and m[0, 0] == pytest.approx(4.0)
    assert chatter.chatter_metrics(np.ones((100, 4)), 200)["tv_per_s"] == 0.0
    step = np.zeros((201, 1))
    step[100:] = 3.0
    assert chatter.chatter_metrics(step, 200)["tv_per_s"] == pytest.approx(3.0)  # 3 V over 1 s


# ---------------------------------------------------------------------------- .su files
SU_TEXT = """\
main.cpp:118:13:motors_off()\t3\tstatic
HardwareSerial.cpp:80:6:HardwareSerial::_tx_udr_empty_irq()\t8\tstatic
control_core.cpp:79:6:ctl_law\t63\tstatic
protocol_messages.h:111:23:arssmc_pose_check(unsigned char const*, unsigned char*)\t9\tstatic
alloca.c:3:6:uses_vla\t12\tdynamic
bounded.c:7:6:uses_small_vla\t20\tdynamic,bounded
not a stack usage line
"""


def test_parse_su_keeps_names_with_colons_and_qualifiers():
    entries = stack_usage.parse_su(SU_TEXT)
    assert len(entries) == 6
    e = entries[1]
    assert (e.file, e.line, e.function, e.bytes, e.qualifier) == (
        "HardwareSerial.cpp", 80, "HardwareSerial::_tx_udr_empty_irq()", 8, "static")
    assert entries[3].function == "arssmc_pose_check(unsigned char const*, unsigned char*)"
    assert [x.bounded for x in entries] == [True, True, True, True, False, True]


def test_load_su_and_summary(tmp_path):
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.cpp.su").write_text(SU_TEXT)
    (tmp_path / "b.c.su").write_text("b.c:1:1:big\t300\tstatic\n")
    entries = stack_usage.load_su(tmp_path)
    assert entries[0].function == "big" and entries[0].bytes == 300
    s = stack_usage.su_summary(entries, top=2)
    assert [x["function"] for x in s["largest"]] == ["big", "ctl_law"]
    assert s["unbounded"] == ["alloca.c:3:uses_vla"]
    assert s["functions"] == 7


DISASSEMBLY = """
00000100 <main>:
 100:	cf 93       	push	r28
 102:	df 93       	push	r29
 104:	cd b7       	in	r28, 0x3d	; 61
 106:	de b7       	in	r29, 0x3e	; 62
 108:	c6 57       	subi	r28, 0x76	; 118
 10a:	d1 09       	sbc	r29, r1
 10c:	0e 94 a0 00 	call	0x140	; 0x140 <leaf>
 110:	0e 94 b0 00 	call	0x160	; 0x160 <virtual_caller>
 114:	ff cf       	rjmp	.-2      	; 0x114 <main+0x14>

00000140 <leaf>:
 140:	00 d0       	rcall	.+0      	; 0x142 <leaf+0x2>
 142:	0f 92       	push	r0
 144:	08 95       	ret

00000150 <target>:
 150:	1f 93       	push	r17
 152:	08 95       	ret

00000160 <virtual_caller>:
 160:	1f 93       	push	r17
 162:	19 95       	eicall
 164:	0c 94 40 00 	jmp	0x80	; 0x80 <__tablejump2__>

00000080 <__tablejump2__>:
  80:	19 94       	eijmp

000001a0 <__vector_25>:
 1a0:	1f 92       	push	r1
 1a2:	0f 92       	push	r0
 1a4:	0e 94 a0 00 	call	0x140	; 0x140 <leaf>
 1a8:	18 95       	reti
"""


def test_static_stack_from_a_disassembly():
    funcs = stack_usage.parse_disassembly(DISASSEMBLY)
    assert funcs[0x100]["name"] == "main" and len(funcs[0x100]["insns"]) == 9
    assert stack_usage.frame_bytes(funcs[0x100]["insns"]) == 2 + 118
    assert stack_usage.frame_bytes(funcs[0x140]["insns"]) == 3 + 1  # rcall .+0 allocates a 3-byte PC
    # .data holds the word address of `target` (a vtable entry): the eicall may reach it
    r = stack_usage.static_stack(funcs, data_words=[0x150 // 2, 0x1234])
    assert r["indirect_targets"] == ["target"] and r["indirect_call_sites"] == ["virtual_caller"]
    # main 120 + max(call leaf 3 + 4, call virtual_caller 3 + (1 + 3 + 1)) = 128; + 3 main's return
    assert r["main_bytes"] == 120 + 3 + 5 + 3
    assert r["isr_bytes"] == 2 + 3 + 4 + 3 and r["worst_isr"] == "__vector_25"
    assert r["bound_bytes"] == r["main_bytes"] + r["isr_bytes"]
    assert r["main_chain"] == ["main", "virtual_caller", "target"]


# ---------------------------------------------------------------------------- steps
def test_phase_ids_from_the_generated_config(tmp_path):
    assert emulator.phase_ids(tmp_path) == (1, dict((n, i) for n, i in emulator.PHASES))
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "config.h").write_text(
        "#define CTL_PHASE_STEP 11u /* step region */\n#define CTL_PHASE_LAW 15u\n#define CTL_PHASE_TELEMETRY 18u\n")
    step, ids = emulator.phase_ids(tmp_path)
    assert step == 11 and ids["law"] == 15 and ids["telemetry"] == 18 and ids["decode"] == 2


def test_stats_histogram_and_phase_assignment():
    s = cycles.stats([1, 2, 3, 4])
    assert s["max"] == 4 and s["mean"] == 2.5 and s["count"] == 4
    h = cycles.histogram([0, 1, 2, 3, 4, 10], bins=5)
    assert len(h["edges"]) == 6 and sum(h["counts"]) == 6 and h["counts"][-1] == 1
    begin = np.array([100, 1000, 2000])
    end = begin + 500
    sub_b = np.array([110, 150, 1100, 2600])  # the last begins after step 3 ended
    sub_d = np.array([10, 20, 30, 40])
    assert cycles.assign_to_steps(begin, end, sub_b, sub_d).tolist() == [30, 30, 0]


def test_schedule_check_counts_overruns_and_slips():
    p = 80_000
    b = np.arange(10) * p + 100
    ok = cycles.schedule_check(b, b + 60_000, p)
    assert ok["overruns"] == 0 and ok["slips"] == 0 and ok["late_max_cycles"] == 0
    long = (b + 60_000).copy()
    long[3] = b[3] + 85_000  # runs past its period
    assert cycles.schedule_check(b, long, p)["overruns"] == 1
    slipped = np.concatenate([b[:5], b[5:] + int(2.5 * p)])  # a start 2.5 periods late
    sc = cycles.schedule_check(slipped, slipped + 1000, p)
    assert sc["slips"] == 1 and sc["overruns"] == 2  # the two lost periods


def test_cross_check_within_64_cycles_after_a_constant_offset():
    rng = np.random.default_rng(3)
    t1 = rng.integers(0, 10**9, 2000)
    interval = rng.integers(40_000, 60_000, 2000)
    a, b = 40, 66  # code between the markers and the timer samples
    fw = 64 * ((t1 + a + interval) // 64) - 64 * ((t1 + a) // 64)  # micros() x 16
    emu = interval + a + b
    xc = cycles.cross_check(fw, emu, max_isr_cycles=155)
    assert xc["ok"] and xc["within_64"] == 1.0 and xc["fw_multiple_of_64"]
    assert xc["offset_cycles"] == pytest.approx(a + b, abs=8)
    fw_isr = fw.copy()
    fw_isr[::50] -= 140  # an ISR landed between a marker and a sample: the firmware reads less
    assert cycles.cross_check(fw_isr, emu, max_isr_cycles=155)["ok"]
    assert not cycles.cross_check(fw, emu + rng.integers(0, 5000, 2000), max_isr_cycles=155)["ok"]
    assert not cycles.cross_check(fw, emu + 1000, max_isr_cycles=155)["ok"]  # offset beyond the code
    assert not cycles.cross_check([], [], 100)["ok"]


def test_per_period_extra_from_snapshots():
    begin = np.array([1000, 81000, 161000])
    # (cycle, calls, call cycles, c0, s0, c1, s1, c2, s2)
    snaps = [(1000, 0, 0, 0, 0, 0, 0, 0, 0),
             (81000, 100, 20_000, 50, 5000, 4, 400, 2, 300),
             (161000, 200, 41_000, 100, 10000, 9, 900, 3, 400)]
    dec, isr, hw = cycles.per_period_extra(begin, snaps, empty_poll_cycles=131)
    assert dec[0] == 20_000 - 100 * 131 + 5 * 4
    assert isr[0] == 300 + (10 + 5) * 2  # response + RETI + wake from IDLE sleep per idle ISR
    assert hw[0] == 5 * 50
    assert dec[1] == 21_000 - 100 * 131 + 5 * 5
    assert math.isnan(dec[2])  # no snapshot after the last step


# ---------------------------------------------------------------------------- verdict
def test_verdict_lists_every_failing_reason():
    lines = [checks.Check("cpu", True, "50 %", "<= 70 %", "+20 %"),
             checks.Check("sampled-data I y", False, "mu 287", "< 2.15", "x0.0075", "sampled-data condition"),
             checks.Check("cpu2", False, "90 %", "<= 70 %", "-20 %")]
    v = checks.verdict(lines)
    assert v["verdict"] == "INFEASIBLE" and not v["feasible"]
    assert v["reasons"] == ["sampled-data condition", "cpu2: 90 % vs <= 70 %"]
    assert checks.verdict(lines[:1])["verdict"] == "FEASIBLE"


def _synthetic_emulator_run(traj: str, step: int, n: int = 200, rate: float = 200.0) -> emulator.EmulatorRun:
    period = cycles.period_cycles(rate)
    begin = (np.arange(n) * period + 5000).astype(np.int64)
    steps = np.full(n, step, dtype=np.int64)
    steps[:3] = 9000  # before START: no control law
    phases = {name: np.full(n, 1000, dtype=np.int64) for name, _ in emulator.PHASES}
    for name in ("estimator", "reference", "law", "heun", "pwm"):
        phases[name][:3] = 0
    phases_net = {name: p - 40 * (p > 0) for name, p in phases.items()}  # an ISR run of 35 + 5 in each
    fw = 64 * ((steps - 8000 - 106) // 64)
    extra = np.full(n, 7000.0)
    extra[-1] = np.nan
    return emulator.EmulatorRun(
        trajectory=traj, kind="arssmc", rate_hz=rate, status={"state": "ok", "time_s": None, "reason": None},
        periods=n, board_s=n / rate, wall_s=1.0, step_begin=begin, step_cycles=steps, phases=phases,
        step_net_cycles=steps - 400, phases_net=phases_net,
        fw_step_cycles=fw, fw_status=np.full(n, 1), fw_overruns_last=0, emu_fw_interval=steps - 8000,
        decode_after=extra, isr_after=extra / 7, step_isr_hw=extra / 20, snaps_dropped=0,
        isr={23: {"count": 5 * n, "sum": 5 * n * 92, "max": 93}, 25: {"count": 39 * n, "sum": 39 * n * 77, "max": 77}},
        calls={"outside_count": 1000, "outside_min": 131}, stack={"used_bytes": 191},
        build={"flash_bytes": 12_880, "ram_bytes": 949, "flash_max": 253_952, "ram_max": 8192},  # no ELF
        link={}, pairs_dropped=0)


def _synthetic_model_run(traj: str, rate: float, mu_end: float, ok: bool = True, wiggle: float = 0.0):
    n = int(10 * rate) + 1
    t = np.arange(n) / rate
    mu = np.column_stack([np.linspace(0, mu_end, n)] * 3)
    u = np.column_stack([np.sin(t)] * 4) + wiggle * (-1.0) ** np.arange(n)[:, None]
    return model.ModelRun(traj, rate, ok, "ok" if ok else "diverged at 4 s", t, mu, u)


def _synthetic_report(spec, step: int, mu_end: float, wiggle: float = 0.0):
    emu = {t: _synthetic_emulator_run(t, step) for t in model.TRAJECTORIES}
    slow = {t: _synthetic_model_run(t, 200.0, mu_end, wiggle=wiggle) for t in model.TRAJECTORIES}
    fast = {t: _synthetic_model_run(t, 2000.0, mu_end) for t in model.TRAJECTORIES}
    cpu = sections.cpu_section(spec, emu)
    doc = {"spec": {"name": spec.name, "sha256": spec.sha256}, "controller": "arssmc", "rate_hz": 200.0,
           "period_s": 0.005, "baud": 115200, "board": "synthetic", "trajectories": list(model.TRAJECTORIES),
           "cpu": cpu, "firmware": sections.firmware_section(spec, emu, cpu["interrupts"]["max_isr_cycles_hw"]),
           "serial": link.serial_budget(200.0, 115200),
           "memory": {k: v for k, v in sections.memory_section(emu).items()},
           "sampled_data": sections.sampled_data_section(spec, "arssmc", slow, emu),
           "chatter": sections.chatter_section(spec, slow, fast),
           "runs": {t: {"emulator": emu[t].status, "emulator_periods": emu[t].periods,
                        "emulator_board_s": emu[t].board_s} for t in model.TRAJECTORIES}}
    doc["verdict"] = checks.verdict(checks.build_checks(doc))
    return doc


def test_report_aggregation_feasible_and_infeasible():
    spec = load_spec(MEGA)
    doc = _synthetic_report(spec, step=40_000, mu_end=3.0)
    b = doc["cpu"]["budget"]
    # busy = step + step_isr_hw + decode + ISRs outside: 40,000 + 350 + 7,000 + 1,000
    assert b["busy_cycles"] == pytest.approx(48_350)
    assert b["utilisation"] == pytest.approx(48_350 / 80_000)
    assert doc["cpu"]["step"]["max"] == 40_000 and doc["cpu"]["step"]["running_steps"]["count"] == 2 * 197
    assert doc["cpu"]["interrupts"]["vectors"]["TIMER0_OVF"]["mean_cycles_hw"] == pytest.approx(102)
    core = doc["cpu"]["core"]  # five 1,000-cycle phases, each holding 40 cycles of ISR
    assert (core["max"], core["net"]["max"], core["net"]["mean"]) == (5000, 4800, 4800) and core["meets_target"]
    ph = doc["cpu"]["phases"]
    assert (ph["law"]["max"], ph["law"]["net"]["max"]) == (1000, 960)
    assert (ph["other"]["max"], ph["other"]["net"]["max"]) == (33_000, 33_000 - 400 + 7 * 40)
    assert doc["cpu"]["step"]["net_running_steps"]["max"] == 40_000 - 400
    assert doc["firmware"]["trajectories"]["I"]["cross_check"]["ok"]
    assert doc["memory"]["ram_total_bytes"] == 949 + 191
    assert doc["verdict"]["verdict"] == "FEASIBLE", doc["verdict"]["reasons"]
    out = text.format_report(doc)
    assert "7. verdict: FEASIBLE" in out and "USART0_RX" in out and "mu < 2 delta / (kd h)" in out
    assert "core net of interrupts: worst 4,800 cycles, mean 4,800; core target 16,000: met" in out
    assert "interrupts included: worst 5,000 cycles, mean 5,000" in out

    bad = _synthetic_report(spec, step=60_000, mu_end=150.0, wiggle=2.0)
    reasons = " | ".join(bad["verdict"]["reasons"])
    assert bad["verdict"]["verdict"] == "INFEASIBLE"
    assert "CPU" in reasons and "sampled-data condition" in reasons and "chatter" in reasons
    assert "7. verdict: INFEASIBLE" in text.format_report(bad)


def test_firmware_slips_are_cross_checked_against_the_emulator_and_can_fail_the_verdict():
    spec = load_spec(MEGA)
    period = cycles.period_cycles(200.0)
    emu = {t: _synthetic_emulator_run(t, 40_000) for t in model.TRAJECTORIES}
    fw = sections.firmware_section(spec, emu, 155)["trajectories"]["I"]
    assert fw["slips_check"] == {"firmware": 0, "emulator": 0, "steps": 200, "ok": True}

    # step 100 starts 2.5 periods late: one slip (two lost periods) in the emulator's times
    r = emu["I"]
    r.step_begin = r.step_begin.copy()
    r.step_begin[100:] += int(2.5 * period)
    emu["I"].fw_slips_last = 1
    sl = sections.firmware_section(spec, emu, 155)["trajectories"]["I"]["slips_check"]
    assert sl["ok"] and sl["emulator"] == 1
    emu["I"].fw_slips_last = 0  # the firmware missed it: the cross-check fails
    sl = sections.firmware_section(spec, emu, 155)["trajectories"]["I"]["slips_check"]
    assert not sl["ok"] and sl["emulator"] == 1

    # a firmware slip the emulator does not see fails the verdict on its own
    emu = {t: _synthetic_emulator_run(t, 40_000) for t in model.TRAJECTORIES}
    emu["II"].fw_slips_last = 3
    cpu = sections.cpu_section(spec, emu)
    doc = {"cpu": cpu, "firmware": sections.firmware_section(spec, emu, cpu["interrupts"]["max_isr_cycles_hw"]),
           "serial": link.serial_budget(200.0, 115200), "sampled_data": {}, "chatter": {}, "runs": {}}
    by_name = {c.name: c for c in checks.build_checks(doc)}
    assert by_name["slips I"].ok and not by_name["slips II"].ok
    assert by_name["overruns II"].ok  # the overrun counters agree; only the slips disagree
    v = checks.verdict(list(by_name.values()))
    assert v["verdict"] == "INFEASIBLE"
    assert v["reasons"] == ["slips on trajectory II: the firmware reported 3, the emulator's step start "
                            "times give 0 over the 200 steps with telemetry"]


# ---------------------------------------------------------------------------- profiles, CLI
def test_400_hz_profile_keeps_the_sampled_data_margin_at_its_rate():
    spec = load_spec(MEGA400)
    c = spec.controller
    assert c.rate_hz == 400 and spec.board.baud == 500_000 and c.plant_substeps == 10
    g = c.gains_for("arssmc", "I")
    for j in range(3):
        limit = sampled_data.sampled_data_limit("arssmc", g, j, c.period_s)
        assert g.mu_max[j] * 12 <= limit  # the cap keeps a 12x margin at 400 Hz (profile comment)
    budget = link.serial_budget(c.rate_hz, spec.board.baud)
    assert budget["board_to_host"]["real"]["utilisation"] < 0.5


def test_timing_command_is_registered():
    parser = cli.build_parser()
    args = parser.parse_args(["timing", "--spec", "profiles/mega-adk.toml", "--sweep", "--duration", "3",
                              "--json", "out.json", "--controller", "pid", "--rate", "100"])
    assert args.run is cli.cmd_timing and args.sweep and args.duration == 3.0 and args.rate == 100.0
    assert cli.main(["timing", "--spec", str(MEGA), "--duration", "-1"]) == 2


def test_frames_in_flight_counts_the_telemetry_queued_behind_a_diag():
    from arssmc.timing.link import frames_in_flight

    assert frames_in_flight({"TELEMETRY": 49}) == 1  # the last step's own frame
    assert frames_in_flight({"TELEMETRY": 49, "DIAG": 59, "diag_every": 20}) == 3
    assert frames_in_flight({"TELEMETRY": 49, "DIAG": 60, "diag_every": 5}) == 3


def test_timing_measures_the_spec_s_trajectory_file_else_i_and_ii(tmp_path):
    assert report.timing_trajectories(load_spec(MEGA), None) == ["I", "II"]  # the profile names I
    (tmp_path / "paths").mkdir()
    line = tmp_path / "paths" / "line.toml"
    line.write_text('[trajectory]\nwaypoints = [[0, 0, 0, 0], [10, 0.5, 0, 0]]\n')
    spec = tmp_path / "spec.toml"
    spec.write_text(MEGA.read_text().replace('trajectory = "I"', 'trajectory = "paths/line.toml"'))
    assert report.timing_trajectories(load_spec(spec), None) == [str(line)]  # relative to the spec
    assert report.timing_trajectories(load_spec(MEGA), f"II, {line}") == ["II", str(line)]
    with pytest.raises(SpecError, match=r"^--trajectory: a trajectory is named twice"):
        report.timing_trajectories(load_spec(MEGA), "I,I")
    with pytest.raises(SpecError, match=r"^--trajectory: expected I, II or files"):
        report.timing_trajectories(load_spec(MEGA), "I,,II")


def test_timing_refuses_a_bad_trajectory_before_building(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m,y_m,phi_rad\n0,0,0,0\n1,0.1,0,0\n1,0.2,0,0\n")
    assert cli.main(["timing", "--spec", str(MEGA), "--trajectory", f"I,{bad}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("arssmc: error: bad.csv: row 3 (line 4): column t_s") and "timing:" not in err


def test_build_folders_of_two_files_of_one_name_differ(tmp_path):
    spec = load_spec(MEGA)
    a, b = (emulator.project_dir(spec, "arssmc", str(tmp_path / d / "circle.toml"), tmp_path) for d in "ab")
    assert a != b and a.name.startswith("mega-adk-") and "-circle-" in a.name
    assert emulator.project_dir(spec, "arssmc", "I", tmp_path).name.endswith("-arssmc-I-200hz")
