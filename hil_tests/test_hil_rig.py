"""The generated firmware on the emulated ATmega2560 and on the native board (its host build,
in lockstep), closed with the plant.

Tracking bounds come from measured runs of profiles/mega-adk.toml (200 Hz, tuned gains,
pose-only feedback with 0.2 mm / 0.4 mrad noise): on trajectory I the emulated board's IAE
per axis was (0.0080, 0.0115, 0.0065) and its max |e| (0.0020, 0.0146, 0.0005; the y
peak is the start from rest against a 0.4 m/s reference); the model gave IAE (0.0087,
0.0107, 0.0055) on I and (0.0096, 0.0131, 0.0143) on II. The bounds leave about 2x (I) and
2.5-3x (II, fewer board runs measured) over those.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from arssmc.boards import open_board
from arssmc.core.metrics import compute_metrics
from arssmc.core.protocol import LinkReceiver, decode_flags, encode_frame
from arssmc.rig import Faults, run_hil
from arssmc.core.sim import simulate
from arssmc.core.trajectory import load_trajectory

pytestmark = pytest.mark.emulator

IAE_BOUND_I = (0.016, 0.025, 0.013)
MAX_E_BOUND_I = (0.005, 0.03, 0.002)
IAE_BOUND_II = (0.03, 0.035, 0.04)
MAX_E_BOUND_II = (0.015, 0.015, 0.008)


def emulated_run(spec, firmware, traj, tmp_path, name, **kw):
    board = open_board("emulated", spec, firmware[traj], mode="lockstep")
    return run_hil(spec, traj, board, log_path=tmp_path / f"{name}.jsonl", **kw)


@pytest.fixture(scope="module")
def run_i(mega_spec, firmware, tmp_path_factory):
    return emulated_run(mega_spec, firmware, "I", tmp_path_factory.mktemp("run_i"), "I")


def _check_tracking(res, spec, iae_bound, max_bound):
    assert res.run.status.state == "ok", res.run.status
    m = compute_metrics(res.run, spec.supply.voltage_v)
    assert all(a <= b for a, b in zip(m.iae, iae_bound)), m.iae
    assert all(a <= b for a, b in zip(m.max_abs_error, max_bound)), m.max_abs_error
    assert res.link["failsafe_periods"] == 0
    assert res.link["register_mismatches"] == 0
    return m


def test_trajectory_i_tracks_on_the_emulated_board_without_failsafe(run_i, mega_spec):
    _check_tracking(run_i, mega_spec, IAE_BOUND_I, MAX_E_BOUND_I)
    assert run_i.link["telemetry_frames"] >= 12600  # one per period of the 63 s run
    assert run_i.link["board"] == {"crc_errors": 0, "framing_errors": 0, "rejected": 0, "overruns": 0,
                                   "slips": 0}
    assert run_i.link["overruns"] == 0


def test_trajectory_ii_tracks_on_the_emulated_board_without_failsafe(mega_spec, firmware, tmp_path):
    res = emulated_run(mega_spec, firmware, "II", tmp_path, "II")
    _check_tracking(res, mega_spec, IAE_BOUND_II, MAX_E_BOUND_II)


def test_register_duties_match_telemetry_duties_and_voltages(run_i, mega_spec):
    """Every TELEMETRY frame's duties were seen in the PWM registers (the rig counts frames
    whose duties the registers never held in the last periods), and each duty is
    round(|u| 255 / V) of the frame's own voltage clipped to the supply (TELEMETRY carries the
    command before the clip), with the direction bit its sign."""
    assert run_i.link["register_mismatches"] == 0
    assert run_i.link["telemetry_frames"] > 12000
    v = mega_spec.supply.voltage_v
    checked = 0
    for line in run_i.log_path.read_text().splitlines():
        tel = json.loads(line).get("tel")
        if not tel:
            continue
        for i, (u, duty) in enumerate(zip(tel["u"], tel["duty"])):
            assert abs(min(abs(u), v) * 255 / v - duty) <= 0.5 + 1e-3, (tel, i)
            if duty:
                assert ((tel["dir"] >> i) & 1) == (1 if u < 0 else 0), (tel, i)
        checked += 1
    assert checked > 12000


def test_model_and_emulated_board_agree(run_i, mega_spec):
    """Same scenario on the Python model (float32 controller) and on the emulated board.

    They differ by design in the timing of the voltages (the board's step starts when its
    own period timer fires and its output lands ~1 ms later, the model applies u at t_k) and
    in float32 libm details, so they agree as tracking results, not sample for sample:
    IAE within 35 % per axis and paths within 6 mm.
    """
    model = simulate(mega_spec, "I", dtype=np.float32)
    m_model = compute_metrics(model, mega_spec.supply.voltage_v)
    m_emu = compute_metrics(run_i.run, mega_spec.supply.voltage_v)
    for a, b in zip(m_model.iae, m_emu.iae):
        assert abs(a - b) <= 0.35 * max(a, b), (m_model.iae, m_emu.iae)
    n = min(len(model.t), len(run_i.run.t))
    dev = np.abs(model.pose[:n] - run_i.run.pose[:n]).max(axis=0)
    assert dev[0] < 0.006 and dev[1] < 0.006 and dev[2] < 0.003, dev


# ---------------------------------------------------------------------------- native board
def native_run(spec, firmware, traj, tmp_path, name, mode="lockstep", **kw):
    board = open_board("native", spec, firmware[traj], mode=mode)
    return run_hil(spec, traj, board, log_path=tmp_path / f"{name}.jsonl", **kw)


@pytest.fixture(scope="module")
def native_i(mega_spec, firmware, tmp_path_factory):
    """The whole of trajectory I on the native board in lockstep (about 3-7 s of wall time)."""
    return native_run(mega_spec, firmware, "I", tmp_path_factory.mktemp("native_i"), "native_I")


def _iae_and_paths(a, b):
    m_a, m_b = (compute_metrics(r, 1.0).iae for r in (a, b))  # IAE does not depend on the supply
    n = min(len(a.t), len(b.t))
    return m_a, m_b, np.abs(a.pose[:n] - b.pose[:n]).max(axis=0)


def test_native_lockstep_board_agrees_with_emulated_board_within_6_percent(native_i, run_i, mega_spec):
    """The same generated C++ built by g++ (native) and avr-gcc (emulated), the same plant and
    pose sensor, both in lockstep. Their control cores are bit-exact (tests/test_sil.py, and
    the replay test below on the boards); what differs is time: the AVR's step takes
    1.5-2.3 ms of cycles, so its voltages land two rig slices (2.5 ms) later in each period,
    while the native step takes no virtual time (and simavr feeds a host byte per 11 bit
    times, the native line per 10). Measured over the whole trajectory I (63 s): IAE native
    (0.00816, 0.01115, 0.00619) against emulated (0.00795, 0.01154, 0.00645), i.e. within
    2.6 / 3.4 / 4.2 % per axis; paths within (0.10, 0.69) mm and 0.20 mrad. Bounds: IAE
    within 6 % per axis, paths within 1.5 mm and 0.5 mrad, and the same clean link.
    """
    _check_tracking(native_i, mega_spec, IAE_BOUND_I, MAX_E_BOUND_I)
    assert native_i.link["board"] == {"crc_errors": 0, "framing_errors": 0, "rejected": 0, "overruns": 0, "slips": 0}
    assert native_i.link["telemetry_frames"] >= 12600
    iae_nat, iae_emu, dev = _iae_and_paths(native_i.run, run_i.run)
    for a, b in zip(iae_nat, iae_emu):
        assert abs(a - b) <= 0.06 * max(a, b), (iae_nat, iae_emu)
    assert dev[0] < 1.5e-3 and dev[1] < 1.5e-3 and dev[2] < 0.5e-3, dev


def test_model_and_native_lockstep_board_agree(native_i, mega_spec):
    """The native board against the Python model, within the tolerances the model-vs-emulated
    test states (IAE within 35 % per axis, paths within 6 mm and 3 mrad). Measured: IAE
    native (0.00816, 0.01115, 0.00619) against the model's (0.00868, 0.01068, 0.00551), i.e.
    within 6.0 / 4.2 / 10.9 %; paths within (0.35, 1.55) mm and 0.17 mrad."""
    model = simulate(mega_spec, "I", dtype=np.float32)
    iae_model, iae_nat, dev = _iae_and_paths(model, native_i.run)
    for a, b in zip(iae_model, iae_nat):
        assert abs(a - b) <= 0.35 * max(a, b), (iae_model, iae_nat)
    assert dev[0] < 0.006 and dev[1] < 0.006 and dev[2] < 0.003, dev


def replay_poses(board, spec, poses):
    """Drive ``board`` open loop: wait for HELLO, COMMAND START, then one POSE per control
    period (pose, velocity), numbered by its tick; returns the fields of every TELEMETRY frame
    of a running step."""
    rx = LinkReceiver("board_to_host")
    h = spec.controller.period_s
    tel = []
    with board:
        link = board.open()
        for _ in range(200):  # 2 s of board time for the boot
            board.advance(0.01)
            if any(f.name == "HELLO" for f in rx.feed(link.read_available())):
                break
        else:
            raise AssertionError(f"{board.kind} board: no HELLO within 2 s")
        link.write(encode_frame("COMMAND", 0, {"op": 1}))
        for k, (pose, vel) in enumerate(poses):
            link.write(encode_frame("POSE", k, {"tick": k, "x_m": pose[0], "y_m": pose[1], "phi_rad": pose[2],
                                           "vx_mps": vel[0], "vy_mps": vel[1], "wz_radps": vel[2],
                                           "f_ex_n": 0.0}))
            for _ in range(4):
                board.advance(h / 4)
            tel += [f.fields for f in rx.feed(link.read_available()) if f.name == "TELEMETRY"]
    return [t for t in tel if "RUNNING" in decode_flags("status", int(t["status"]))]


def test_native_and_emulated_boards_give_bit_identical_telemetry_for_the_same_poses(mega_spec, firmware):
    """The same 2 s pose sequence (trajectory I's reference, pushed off it by a few mm and
    mrad so that the controller works) sent to both boards: every running step's voltages,
    duties, direction bits, status and pose seq are identical, tick for tick. Measured: the
    first 398 steps on both (all of them on the emulated board, whose last TELEMETRY frame
    is still on its UART when the run ends; the native board's TX has no line time)."""
    traj = load_trajectory("I")
    h = mega_spec.controller.period_s
    poses = []
    for k in range(400):
        t = k * h
        (x, y, phi), vel, _ = traj.reference(t)
        poses.append(((x + 3e-3 * math.sin(9 * t), y - 2e-3 * math.cos(5 * t), phi + 4e-3 * math.sin(3 * t)),
                      vel))
    runs = {kind: replay_poses(open_board(kind, mega_spec, firmware["I"], mode="lockstep"), mega_spec, poses)
            for kind in ("native", "emulated")}
    keys = ("tick", "pose_seq", "u_volts", "duty", "dir_bits", "status")
    rows = {kind: {int(t["tick"]): tuple(tuple(t[k]) if isinstance(t[k], (list, tuple)) else t[k] for k in keys)
                   for t in tel} for kind, tel in runs.items()}
    common = sorted(set(rows["native"]) & set(rows["emulated"]))
    assert len(common) >= 395 and common == list(range(len(common))), (len(common), common[:5])
    assert any(abs(v) > 1.0 for k in common for v in rows["native"][k][2])  # it drives
    diff = [k for k in common if rows["native"][k] != rows["emulated"][k]]
    assert not diff, (diff[:3], [(rows["native"][k], rows["emulated"][k]) for k in diff[:1]])


def test_two_native_lockstep_runs_give_identical_logs(mega_spec, firmware, tmp_path):
    a = native_run(mega_spec, firmware, "I", tmp_path, "a", duration_s=10.0)
    b = native_run(mega_spec, firmware, "I", tmp_path, "b", duration_s=10.0)
    assert a.run.status.state == "ok"
    assert a.log_path.read_bytes() == b.log_path.read_bytes()
    assert len(a.log_path.read_bytes()) > 100_000


@pytest.mark.slow
def test_native_board_in_real_time_runs_the_controller_over_a_clean_link(mega_spec, firmware, tmp_path):
    """The native board in real time (its own wall clock, a pty with no line time), 20 s.

    Poses arrive with wall-clock jitter against the board's own period timer, so some
    periods see no new pose and some two, and how well it tracks depends on the host's
    load. Measured over 20 s: idle machine IAE (0.0065, 0.0088, 0.0017), max |e| 14 mm;
    with the test suite running alongside IAE (0.10, 0.098, 0.0021) and once (2.8, 1.7,
    0.93) with max |e| 0.53 m. So tracking is not asserted (the lockstep tests compare the
    boards); what real time must still give: HELLO accepted, a telemetry frame for at least
    90 % of the periods, no CRC or framing errors either way, the controller running.
    """
    res = native_run(mega_spec, firmware, "I", tmp_path, "native_rt", mode="realtime", duration_s=20.0)
    assert res.run.status.state in ("ok", "diverged"), res.run.status
    periods = len(res.run.t)
    assert res.link["telemetry_frames"] >= 0.9 * periods, (res.link["telemetry_frames"], periods)
    assert res.link["board"]["crc_errors"] == 0 and res.link["board"]["framing_errors"] == 0
    assert res.link["host_rx"]["crc_errors"] == 0 and res.link["host_rx"]["framing_errors"] == 0
    assert np.abs(res.run.u_cmd).max() > 1.0  # the controller drove the wheels


def test_link_loss_zeroes_every_duty_within_the_failsafe_periods(mega_spec, firmware, tmp_path):
    stop = 2.0
    res = emulated_run(mega_spec, firmware, "I", tmp_path, "loss", duration_s=3.0,
                       faults=Faults(stop_sending_at_s=stop))
    h = mega_spec.controller.period_s
    n = mega_spec.controller.failsafe_periods
    before = [u for t, u in res.readbacks if t <= stop]
    assert any(any(abs(v) > 0 for v in u) for u in before)  # it was driving
    # the last pose (sent at the last t_k < stop) reaches the board within a period; the
    # fail-safe then trips on the N-th period without one
    deadline = stop + (n + 1) * h
    after = [u for t, u in res.readbacks if t >= deadline]
    assert after and all(all(v == 0.0 for v in u) for u in after)
    assert res.link["failsafe_periods"] > 0


def test_garbage_and_bit_flips_are_counted_and_tracking_survives(mega_spec, firmware, tmp_path):
    res = emulated_run(mega_spec, firmware, "I", tmp_path, "noise", duration_s=15.0,
                       faults=Faults(garbage_at_s=(3.0, 6.0, 9.0), garbage_bytes=48, bit_flip_every=25))
    b = res.link["board"]
    assert res.link["bit_flips_sent"] > 0
    assert b["crc_errors"] + b["framing_errors"] + b["rejected"] >= res.link["bit_flips_sent"]
    assert res.run.status.state == "ok"
    m = compute_metrics(res.run, mega_spec.supply.voltage_v)
    assert max(m.max_abs_error[:2]) < 0.03
    assert res.link["failsafe_periods"] == 0


def test_reset_mid_run_is_detected_within_one_period_and_log_is_intact(mega_spec, firmware, tmp_path):
    reset_at = 1.5
    res = emulated_run(mega_spec, firmware, "I", tmp_path, "reset", duration_s=4.0,
                       faults=Faults(reset_at_s=reset_at))
    assert res.run.status.state == "reset"
    assert reset_at <= res.run.status.time_s <= reset_at + mega_spec.controller.period_s + 1e-9
    lines = [json.loads(x) for x in res.log_path.read_text().splitlines()]
    assert lines[0]["schema"] == "arssmc.hil-log/1"
    steps = [x for x in lines if "k" in x]
    assert [x["k"] for x in steps] == list(range(len(steps)))
    assert steps[-1]["t"] == pytest.approx(res.run.status.time_s)
    assert lines[-1]["end"] == "reset"


def test_two_lockstep_runs_give_identical_logs(mega_spec, firmware, tmp_path):
    a = emulated_run(mega_spec, firmware, "I", tmp_path, "a", duration_s=2.0)
    b = emulated_run(mega_spec, firmware, "I", tmp_path, "b", duration_s=2.0)
    assert a.log_path.read_bytes() == b.log_path.read_bytes()
    assert len(a.log_path.read_bytes()) > 10000


def test_batched_emulation_is_identical_to_stock(mega_spec, firmware, tmp_path):
    """The rig's default simavr batching (1000 cycles per avr_run) changes nothing observable."""
    from arssmc.boards import firmware_elf
    from arssmc.boards.emulated_rig import EmulatedRigBoard

    logs, regions = {}, {}
    for batch in (1, 1000):
        board = EmulatedRigBoard(firmware_elf(firmware["I"]), mega_spec, batch_cycles=batch)
        res = run_hil(mega_spec, "I", board, log_path=tmp_path / f"b{batch}.jsonl", duration_s=3.0)
        logs[batch] = res.log_path.read_bytes()
        regions[batch] = board.region_cycles()
    assert logs[1] == logs[1000]
    assert regions[1] == regions[1000] and len(regions[1][1]) > 500


@pytest.fixture(scope="module")
def circle_runs(mega_spec, tmp_path_factory):
    """The example circle (0.8 m radius in 25 s, heading turning at 0.15 rad/s) given as
    linear waypoints, a cubic spline (CSV) and 100 Hz planner samples (fitted), each compiled
    to the board's table and run on the emulated board in lockstep."""
    from pathlib import Path

    from arssmc.hil_cli import prepare_firmware

    root = tmp_path_factory.mktemp("circle")
    examples = Path(__file__).resolve().parents[1] / "examples" / "trajectories"
    out = {}
    for form, name in (("linear", "circle_linear.toml"), ("cubic", "circle_cubic.csv"),
                       ("samples", "circle_samples.toml")):
        path = str(examples / name)
        project = prepare_firmware(mega_spec, "arssmc", path, "emulated", root / form)
        board = open_board("emulated", mega_spec, project, mode="lockstep")
        out[form] = run_hil(mega_spec, path, board, log_path=root / f"{form}.jsonl")
    return out


def test_a_user_circle_tracks_on_the_board_as_well_as_trajectory_i(circle_runs, run_i, mega_spec):
    """Every form of the circle tracks on the emulated board with IAE per axis at most 1.2x
    trajectory I's on the same board and profile; the cubic spline and the fitted samples,
    the same path, give IAEs within 10 % of each other per axis."""
    v = mega_spec.supply.voltage_v
    iae_i = compute_metrics(run_i.run, v).iae
    iae = {}
    for form, res in circle_runs.items():
        assert res.run.status.state == "ok", (form, res.run.status)
        assert res.link["failsafe_periods"] == 0 and res.link["register_mismatches"] == 0, form
        iae[form] = compute_metrics(res.run, v).iae
        assert all(a <= 1.2 * b for a, b in zip(iae[form], iae_i)), (form, iae[form], iae_i)
    for a, b in zip(iae["cubic"], iae["samples"]):
        assert abs(a - b) <= 0.10 * max(a, b), iae
