"""What a board run reports is what the board measured: how the run ended, the adaptive state
from the board's DIAG frames, saturation from the board's pre-clip command.

- A board program killed mid-run ends the per-period log with ``{"end": "board_died"}`` and
  still gives a run document saying ``board_died`` (native board, lockstep and real time).
- On the native board (the generated core built by g++, bit-exact with the Python float32
  model) the DIAG series (sigma, lambda, mu, integral state) equal those of the Python float32
  controller fed the very poses the board used, at every DIAG tick, for ARSSMC, ARSMC and PID.
- On the emulated board the DIAG series of a closed-loop run agree with the float32 model's
  closed loop within the tolerances stated at the tests (ARSSMC's adaptive gains; ARSMC's and
  PID's integral of the error).
- The demo's run JSON carries measured, non-zero lambda and mu when the model's are non-zero.
- On a path that saturates (trajectory I on a 4.6 V supply, 10 s: 9.0 % of the model's
  samples command more than the supply, 9.2 % of the emulated board's) the board's
  saturation share is within 2 percentage points of the model's.
"""

from __future__ import annotations

import json
import os
import signal
from dataclasses import replace

import numpy as np
import pytest

from arssmc.boards import open_board
from arssmc.boards.native import NativeBoard
from arssmc.core.controllers import make_controller
from arssmc.core.estimator import VelocityEstimator
from arssmc.hil_cli import prepare_firmware, run_hil_command
from arssmc.core.metrics import compute_metrics
from arssmc.report import run_to_json
from arssmc.rig import run_hil
from arssmc.core.scenario import Disturbances
from arssmc.core.sim import simulate

from conftest import MEGA

pytestmark = pytest.mark.emulator


def _lines(path):
    return [json.loads(x) for x in path.read_text().splitlines()]


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killed_native_board_ends_log_and_run_json_with_board_died(mega_spec, firmware, tmp_path,
                                                                   monkeypatch, mode):
    """SIGKILL the board program after 0.5 s of board time: the rig ends the run with
    ``board_died`` in the log's last line and in the run document, and exits 1."""
    advance = NativeBoard.advance
    board_time = {"s": 0.0}

    def advance_then_kill(self, seconds):
        board_time["s"] += seconds
        if board_time["s"] > 0.5 and self._proc is not None and self._proc.poll() is None:
            os.kill(self._proc.pid, signal.SIGKILL)
            self._proc.wait(timeout=5)
        return advance(self, seconds)

    monkeypatch.setattr(NativeBoard, "advance", advance_then_kill)
    log, doc = tmp_path / "run.jsonl", tmp_path / "run.json"
    rc = run_hil_command(mega_spec, "I", "arssmc", "native", None, mode, doc, None, log,
                         duration_s=3.0, project=firmware["I"])
    assert rc == 1
    lines = _lines(log)
    assert lines[-1]["end"] == "board_died"
    assert "native board" in lines[-1]["reason"]
    steps = [x for x in lines if "k" in x]
    assert 0.4 <= steps[-1]["t"] <= 0.6  # the periods before the kill are all in the log
    run_doc = json.loads(doc.read_text())
    assert run_doc["status"]["state"] == "board_died"
    assert run_doc["status"]["time_s"] == pytest.approx(steps[-1]["t"])


def test_killed_emulator_ends_log_and_run_json_with_board_died(mega_spec, firmware, tmp_path,
                                                              monkeypatch):
    """The same for the emulated board: the simavr harness killed after 0.5 s of board time."""
    from arssmc.boards.emulated_rig import EmulatedRigBoard

    advance = EmulatedRigBoard.advance

    def advance_then_kill(self, seconds):
        proc = self.emu._proc
        if self._time_s > 0.5 and proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        return advance(self, seconds)

    monkeypatch.setattr(EmulatedRigBoard, "advance", advance_then_kill)
    log, doc = tmp_path / "emu.jsonl", tmp_path / "emu.json"
    rc = run_hil_command(mega_spec, "I", "arssmc", "emulated", None, "lockstep", doc, None, log,
                         duration_s=2.0, project=firmware["I"])
    assert rc == 1
    assert _lines(log)[-1]["end"] == "board_died"
    assert json.loads(doc.read_text())["status"]["state"] == "board_died"


def test_a_board_that_never_starts_still_ends_its_log(mega_spec, tmp_path):
    """No program at all: the log still closes with ``board_died`` and the reason."""
    res = run_hil(mega_spec, "I", _DeadBoard(), log_path=tmp_path / "dead.jsonl", duration_s=1.0)
    assert res.run.status.state == "board_died"
    assert "the port is gone" in res.run.status.reason
    assert _lines(tmp_path / "dead.jsonl")[-1]["end"] == "board_died"
    assert run_to_json(res.run, compute_metrics(res.run, 12.0))["status"]["state"] == "board_died"


class _DeadBoard:
    """A board whose link fails on open (as a serial port that vanished)."""

    kind = "serial"
    lockstep = False

    def open(self):
        from arssmc.core.errors import BoardError

        raise BoardError("serial board: the port is gone")

    def close(self):
        pass


def _replay_python(spec, project, log_lines, ticks, kind="arssmc"):
    """The Python float32 controller ``kind`` (given the firmware's own reference, from the SIL
    core of the same project) fed, for board ticks 0..max(ticks), the pose each tick used; its
    outputs and integral states at ``ticks``. In lockstep the board's tick j runs on the pose
    the rig measured and sent in host period j (the frame arrives within that period of board
    time)."""
    from arssmc.sil import SilController

    meas = {x["k"]: x["meas"] for x in log_lines if "k" in x}
    h = spec.controller.period_s
    dist = Disturbances(spec.experiment.disturbance, "I")
    sil = SilController(project, build_dir=project / ".sil")
    py = make_controller(kind, spec.controller.gains_for(kind, "I"), spec.robot, spec.supply,
                         spec.controller.anti_windup, h, np.float32, dist.psi_rad, dist.lever_m)
    est = VelocityEstimator(spec.controller.estimator_cutoff_hz, h, np.float32)
    out = {}
    for tick in range(max(ticks) + 1):
        pose = tuple(float(np.float32(v)) for v in meas[tick])
        f_ex = float(np.float32(dist.f_ex(tick * h)))
        sil.step((pose, (0.0, 0.0, 0.0), f_ex))
        ref = tuple(tuple(float(v) for v in part) for part in sil.reference())
        p = py.step((pose, est.update(pose), f_ex), ref)
        if tick in ticks:
            out[tick] = (p, py.integral_states())
    return out


def _project(kind, spec, firmware, tmp_path, board):
    """The default profile's project for ``kind`` on trajectory I (ARSSMC: the build the whole test run shares)."""
    if kind == "arssmc":
        return spec, firmware["I"]
    s = spec.with_controller(kind)
    return s, prepare_firmware(s, kind, "I", board, tmp_path / f"fw-{kind}")


@pytest.mark.parametrize("kind", ["arssmc", "arsmc", "pid"])
def test_native_board_diag_equals_the_python_float32_model_bit_for_bit(mega_spec, firmware, tmp_path, kind):
    spec, project = _project(kind, mega_spec, firmware, tmp_path, "native")
    board = open_board("native", spec, project, mode="lockstep")
    res = run_hil(spec, "I", board, kind=kind, log_path=tmp_path / "nat.jsonl", duration_s=8.0)
    assert res.run.status.state == "ok"
    every = spec.board.telemetry_diag_every
    assert every > 0 and len(res.diag) >= 8.0 * spec.controller.rate_hz / every - 2
    ticks = {d.tick for d in res.diag}
    want = _replay_python(spec, project, _lines(res.log_path), ticks, kind)
    for d in res.diag:
        p, z = want[d.tick]
        got = (d.sigma, d.lam, d.mu, d.integral)
        exp = tuple(tuple(float(np.float32(v)) for v in vec) for vec in (p.sigma, p.lam, p.mu, z))
        assert got == exp, (d.tick, got, exp)
    # not a test of zeros: mu adapts (ARSSMC, ARSMC), the integral state moves (all three)
    if kind != "pid":
        assert max(abs(v) for d in res.diag for v in d.mu) > 0.1
    assert max(abs(v) for d in res.diag for v in d.integral) > 1e-3


# Emulated board against the float32 model, closed loop, 10 s of trajectory I (80 DIAG
# frames), measured: the largest per-tick difference of mu is 6.6 % of the model's largest mu
# on that axis; final lambda x 0.0184 vs 0.0228 (-20 %), y 0.00569 vs 0.00506 (+13 %); final
# mu (2.73, 1.91, 0.533) vs (2.93, 1.96, 0.528). The board's outputs act 1-2 periods later than
# the model's, and the adaptive states integrate the error that makes. Tolerances: about 2x
# the measured deviation.
MU_TOL = 0.15
LAMBDA_FINAL_TOL = 0.30


def test_emulated_board_diag_agrees_with_the_float32_model(mega_spec, firmware, tmp_path):
    board = open_board("emulated", mega_spec, firmware["I"], mode="lockstep")
    res = run_hil(mega_spec, "I", board, log_path=tmp_path / "emu.jsonl", duration_s=10.0)
    assert res.run.status.state == "ok"
    model = simulate(mega_spec, "I", dtype=np.float32, duration_s=10.0)
    mu_model = np.asarray(model.mu)
    scale = np.abs(mu_model).max(axis=0)
    assert res.diag
    for d in res.diag:
        dev = np.abs(np.asarray(d.mu) - mu_model[d.tick]) / scale
        assert (dev <= MU_TOL).all(), (d.tick, d.mu, mu_model[d.tick])
        assert d.integral == d.sigma  # ARSSMC's integral state is its sigma
    mb = compute_metrics(res.run, mega_spec.supply.voltage_v)
    mm = compute_metrics(model, mega_spec.supply.voltage_v)
    for j in range(2):  # x and y (phi's lambda stays within float32 noise of 0)
        assert abs(mb.lambda_final[j] - mm.lambda_final[j]) <= LAMBDA_FINAL_TOL * abs(mm.lambda_final[j]), \
            (j, mb.lambda_final, mm.lambda_final)


# ARSMC's and PID's integral of the error, z, on the emulated board against the float32 model,
# closed loop, 10 s of trajectory I (80 DIAG frames), measured: the largest per-tick difference
# is 4.1 % (ARSMC, phi) and 0.4 % (PID) of the model's largest |z| over the three axes (ARSMC:
# x 2.5 %, y 3.3 %; its phi integral stays at the noise level, 1.5e-4 rad s at most); final
# and largest |z| as the model's within these. Tolerance: about 2x the measured deviation.
Z_TOL = 0.10


@pytest.mark.parametrize("kind", ["arsmc", "pid"])
def test_emulated_board_integral_state_agrees_with_the_float32_model(mega_spec, firmware, tmp_path, kind):
    spec, project = _project(kind, mega_spec, firmware, tmp_path, "emulated")
    board = open_board("emulated", spec, project, mode="lockstep")
    res = run_hil(spec, "I", board, kind=kind, log_path=tmp_path / "emu.jsonl", duration_s=10.0)
    assert res.run.status.state == "ok"
    model = simulate(spec, "I", kind, dtype=np.float32, duration_s=10.0)
    z_model = np.asarray(model.integral)
    scale = np.abs(z_model).max()
    assert scale > 1e-3 and len(res.diag) >= 10.0 * spec.controller.rate_hz / spec.board.telemetry_diag_every - 2
    for d in res.diag:
        dev = np.abs(np.asarray(d.integral) - z_model[d.tick]) / scale
        assert (dev <= Z_TOL).all(), (d.tick, d.integral, z_model[d.tick])
    mb = compute_metrics(res.run, spec.supply.voltage_v)
    assert all(v is not None and np.isfinite(v) for v in mb.integral_final)


def test_demo_run_json_carries_measured_nonzero_adaptive_values(tmp_path):
    from arssmc.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--duration", "5", "--out", str(out)]) == 0
    doc = json.loads(next(out.glob("*.json")).read_text())
    from arssmc.core.spec import load_spec

    model = compute_metrics(simulate(load_spec(MEGA), "I", dtype=np.float32, duration_s=5.0), 12.0)
    assert any(abs(v) > 0 for v in model.mu_final) and any(abs(v) > 0 for v in model.lambda_final)
    ad = doc["adaptive"]
    assert all(v is not None for v in ad["lambda_final"] + ad["mu_final"] + ad["mu_max"])
    assert any(abs(v) > 0 for v in ad["lambda_final"]), ad
    assert any(abs(v) > 0 for v in ad["mu_final"]), ad
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "mu_arssmc_I.png" in figures and "lambda_arssmc_I.png" in figures


SAT_SUPPLY_V = 4.6


def test_board_saturation_share_matches_the_model_within_2_points(mega_spec, tmp_path):
    spec = replace(mega_spec, supply=replace(mega_spec.supply, voltage_v=SAT_SUPPLY_V))
    project = prepare_firmware(spec, "arssmc", "I", "emulated", tmp_path / "p")
    board = open_board("emulated", spec, project, mode="lockstep")
    res = run_hil(spec, "I", board, log_path=tmp_path / "sat.jsonl", duration_s=10.0)
    model = simulate(spec, "I", dtype=np.float32, duration_s=10.0)
    sb = compute_metrics(res.run, SAT_SUPPLY_V).saturated_fraction
    sm = compute_metrics(model, SAT_SUPPLY_V).saturated_fraction
    assert sm > 0.05  # the path saturates
    assert abs(sb - sm) <= 0.02, (sb, sm)
