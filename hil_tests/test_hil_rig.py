"""The generated firmware on the emulated ATmega2560 (and the native build), closed with the plant.

Tracking bounds come from measured runs of profiles/mega-adk.toml (200 Hz, tuned gains,
pose-only feedback with 0.2 mm / 0.4 mrad noise): on trajectory I the emulated board's IAE
per axis was (0.0080, 0.0115, 0.0065) and its max |e| (0.0020, 0.0146, 0.0005; the y
peak is the start from rest against a 0.4 m/s reference); the model gave IAE (0.0087,
0.0107, 0.0055) on I and (0.0096, 0.0131, 0.0143) on II. The bounds leave about 2x (I) and
2.5-3x (II, fewer board runs measured) over those.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from arssmc.boards import open_board
from arssmc.metrics import compute_metrics
from arssmc.rig import Faults, run_hil
from arssmc.sim import simulate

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
    round(|u| 255 / V) of the frame's own voltage, with the direction bit its sign."""
    assert run_i.link["register_mismatches"] == 0
    assert run_i.link["telemetry_frames"] > 12000
    v = mega_spec.supply.voltage_v
    checked = 0
    for line in run_i.log_path.read_text().splitlines():
        tel = json.loads(line).get("tel")
        if not tel:
            continue
        for i, (u, duty) in enumerate(zip(tel["u"], tel["duty"])):
            assert abs(abs(u) * 255 / v - duty) <= 0.5 + 1e-3, (tel, i)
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


@pytest.mark.slow
def test_native_board_agrees_with_emulated_board(run_i, mega_spec, firmware, tmp_path):
    """The host build of the same generated sources, in real time on a pty, for 20 s.

    The native board has no serial line time (a pty delivers a frame at once, the emulated
    UART takes 3.4 ms at 115200 baud) and real-time scheduling jitter, so its outputs act
    about a period earlier and less regularly than the emulated board's. Worse, the poses
    arrive with jitter against the board's own period timer, so some periods see no new pose
    and some two, and the pose-only velocity estimator's finite difference gets noisy.
    Measured on an idle machine over 20 s: IAE native (0.0166, 0.0186, 0.0016) against
    emulated (0.0022, 0.0053, 0.0018). So they agree only as "both track": IAE per axis
    within 10x and max |e| within 5 cm (x, y) and 0.02 rad; not sample for sample.
    """
    board = open_board("native", mega_spec, firmware["I"], mode="realtime")
    res = run_hil(mega_spec, "I", board, log_path=tmp_path / "native.jsonl", duration_s=20.0)
    assert res.run.status.state == "ok", res.run.status
    assert res.link["board"]["crc_errors"] == 0
    n = len(res.run.t)
    emu = run_i.run
    e_nat = np.abs(res.run.ref - res.run.pose)
    e_emu = np.abs(emu.ref[:n] - emu.pose[:n])
    h = mega_spec.controller.period_s
    iae_nat, iae_emu = e_nat.sum(axis=0) * h, e_emu.sum(axis=0) * h
    assert np.all(iae_nat <= 10 * iae_emu + 1e-3) and np.all(iae_emu <= 10 * iae_nat + 1e-3), (iae_nat, iae_emu)
    assert e_nat[:, :2].max() < 0.05 and e_nat[:, 2].max() < 0.02, e_nat.max(axis=0)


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
