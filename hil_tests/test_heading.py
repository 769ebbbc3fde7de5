"""Headings over any number of turns: the sensor reports phi in [-pi, pi], the laws, the
estimator and the board's pose gate take heading differences modulo 2 pi, so a robot that has
turned a thousand times is controlled as one that has not turned at all."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arssmc.boards import open_board
from arssmc.core.heading import wrap32, wrap_pi
from arssmc.core.metrics import compute_metrics
from arssmc.core.sim import simulate
from arssmc.core.trajectory import PiecewiseLinear
from arssmc.rig import run_hil

TURNS = 1000
PHI0 = 2.0 * math.pi * TURNS  # 6283.19 rad: beyond the link's old +-1000 rad range


def spin(phi0: float) -> PiecewiseLinear:
    """At rest for 1 s, then the heading ramps at 5 rad/s for 9 s (about 7 turns, crossing
    +-pi each half turn) while x moves 0.2 m."""
    return PiecewiseLinear(f"spin{phi0:.0f}", [(0.0, 0.0, 0.0, phi0), (1.0, 0.0, 0.0, phi0),
                                              (10.0, 0.2, 0.0, phi0 + 45.0)])


def test_wrap_is_the_identity_within_pi_and_reduces_beyond():
    for d in (0.0, -0.0, 1.0, -3.0, math.pi, -math.pi):
        assert wrap_pi(d) == d
        assert wrap32(np.float32(d)) == np.float32(d)
    for d in (3.2, -3.2, 7.0, -7.0, PHI0 + 0.25, -PHI0 - 0.25, 1e5 + 0.5):
        w = wrap_pi(d)
        assert abs(w) <= math.pi + 1e-12 and abs(math.remainder(d - w, 2.0 * math.pi)) < 1e-9
        w32 = wrap32(np.float32(d))
        assert isinstance(w32, np.float32) and abs(float(w32)) <= math.pi + 1e-3


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_model_tracks_after_a_thousand_turns_as_from_zero(mega_spec, dtype):
    """The same manoeuvre from phi = 0 and from phi = 2 pi 1000: the same tracking."""
    runs = [simulate(mega_spec, spin(p0), dtype=dtype) for p0 in (0.0, PHI0)]
    assert all(r.status.state == "ok" for r in runs)
    iae = [compute_metrics(r, mega_spec.supply.voltage_v).iae for r in runs]
    for a, b in zip(*iae):
        assert abs(a - b) <= 0.02 * max(a, b) + 1e-9, iae
    assert np.abs(runs[1].pose[:, 2] - PHI0 - runs[0].pose[:, 2]).max() < 1e-3


def test_compiled_loops_follow_the_model_bit_for_bit_across_the_wraps(mega_spec):
    """The tuner's and the robustness study's compiled loops wrap as the float32 model does."""
    from arssmc import baseline_eval, tune_eval

    traj = spin(PHI0)
    prep = tune_eval.prepare(mega_spec, traj, 10.0)
    r = tune_eval.run(prep, mega_spec.controller.gains_for("arssmc", traj.name))
    run = simulate(mega_spec, traj, dtype=np.float32)
    m = compute_metrics(run, supply_voltage_v=mega_spec.supply.voltage_v)
    assert r[0] == tune_eval.OK and tuple(r[14:17]) == m.mu_max
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    g = mega_spec.controller.gains_for("arsmc", traj.name)
    rb = baseline_eval.run(prep, "arsmc", baseline_eval.fold_gains(mega_spec, "arsmc", g))
    mb = compute_metrics(simulate(mega_spec, traj, kind="arsmc", dtype=np.float32),
                         supply_voltage_v=mega_spec.supply.voltage_v)
    assert rb[0] == tune_eval.OK and rb[2:5] == pytest.approx(mb.iae, rel=1e-12, abs=1e-18)


def test_native_board_tracks_after_a_thousand_turns(mega_spec, tmp_path):
    """On the board (native build, lockstep), from 1000 turns: every pose accepted (the gate
    takes the heading's jump across +-pi modulo 2 pi), no fail-safe, and the tracking of the
    run from phi = 0 within 10 % per axis."""
    from arssmc.hil_cli import prepare_firmware
    from arssmc_codegen import pio

    results = []
    for p0 in (0.0, PHI0):
        traj = spin(p0)
        path = tmp_path / f"{traj.name}.toml"
        path.write_text(f'[trajectory]\nname = "{traj.name}"\nwaypoints = '
                        f"{[list(w) for w in traj.waypoints]!r}\n")
        project = prepare_firmware(mega_spec, "arssmc", str(path), "native", tmp_path / traj.name)
        pio.build(project, "host")
        board = open_board("native", mega_spec, project, mode="lockstep")
        res = run_hil(mega_spec, str(path), board, log_path=tmp_path / f"{traj.name}.jsonl")
        assert res.run.status.state == "ok", res.run.status
        link = res.link
        assert link["failsafe_periods"] == 0 and link["stale_periods"] <= 1, link
        assert link["board"] == {"crc_errors": 0, "framing_errors": 0, "rejected": 0, "overruns": 0,
                                 "slips": 0}, link
        results.append(compute_metrics(res.run, mega_spec.supply.voltage_v).iae)
    for a, b in zip(*results):
        assert abs(a - b) <= 0.10 * max(a, b), results


def test_emulated_board_tracks_after_a_thousand_turns(mega_spec, tmp_path):
    """The AVR build (simavr, lockstep) from 1000 turns, its wraps through avr-libc's floorf:
    every pose accepted, no fail-safe, tracking within 35 % per axis of the float32 model's."""
    from arssmc.hil_cli import prepare_firmware

    traj = spin(PHI0)
    path = tmp_path / f"{traj.name}.toml"
    path.write_text(f'[trajectory]\nname = "{traj.name}"\nwaypoints = '
                    f"{[list(w) for w in traj.waypoints]!r}\n")
    project = prepare_firmware(mega_spec, "arssmc", str(path), "emulated", tmp_path / traj.name)
    board = open_board("emulated", mega_spec, project, mode="lockstep")
    res = run_hil(mega_spec, str(path), board, log_path=tmp_path / f"{traj.name}.jsonl")
    assert res.run.status.state == "ok", res.run.status
    assert res.link["failsafe_periods"] == 0 and res.link["board"]["rejected"] == 0, res.link
    board_iae = compute_metrics(res.run, mega_spec.supply.voltage_v).iae
    model_iae = compute_metrics(simulate(mega_spec, traj, dtype=np.float32), mega_spec.supply.voltage_v).iae
    for a, b in zip(board_iae, model_iae):
        assert abs(a - b) <= 0.35 * max(a, b), (board_iae, model_iae)
