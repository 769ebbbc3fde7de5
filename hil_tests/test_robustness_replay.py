"""A robustness sample replayed on the emulated board agrees with the model of that sample."""

from __future__ import annotations

import numpy as np
import pytest

from arssmc.core.metrics import compute_metrics
from arssmc.robust_engine import Study, run_one
from arssmc.robust_replay import replay_board, replay_model
from arssmc.robust_sample import draw
from arssmc.core.spec import _Reader, parse_robustness

pytestmark = pytest.mark.emulator


def test_perturbed_sample_on_the_emulated_board_agrees_with_its_model(mega_spec, firmware, tmp_path):
    """Sample 0 of a +-20 % study (plant robot, noise factor 0.5 .. 2, the paper's disturbance)
    on the board, whose firmware is the nominal spec's, against the reference model of the same
    sample: within the model-against-board tolerances (IAE within 35 % per axis, paths within
    6 mm and 3 mrad), and the compiled evaluator's IAE within the same 35 %."""
    rob = parse_robustness(_Reader({"mass_kg": 0.2, "inertia_kgm2": 0.2, "friction": 0.2,
                                    "alpha_n_per_v": 0.2, "beta_kg_per_s": 0.2, "wheel_radius_m": 0.2,
                                    "sensor_noise": {"min": 0.5, "max": 2.0}}, "robustness"), mega_spec)
    study = Study(mega_spec, rob, ("I",), ("arssmc",), 1, 3, 8.0, 1)
    c = draw(mega_spec, rob, study.seed, 0)
    assert abs(c.robot.mass_kg / mega_spec.robot.mass_kg - 1) > 0.01  # a perturbed robot
    board = replay_board(study, c, "I", "arssmc", tmp_path, project=firmware["I"])
    model = replay_model(study, c, "I", "arssmc")
    row = run_one(study, c, "I", "arssmc")
    assert board.status.state == model.status.state == row["status"] == "ok"
    v = mega_spec.supply.voltage_v
    iae_b, iae_m = compute_metrics(board, v).iae, compute_metrics(model, v).iae
    for a, b, k in zip(iae_m, iae_b, (row["iae_x"], row["iae_y"], row["iae_phi"])):
        assert abs(a - b) <= 0.35 * max(a, b), (iae_m, iae_b)
        assert abs(k - b) <= 0.35 * max(k, b)
    n = min(len(model.t), len(board.t))
    dev = np.abs(model.pose[:n] - board.pose[:n]).max(axis=0)
    assert dev[0] < 0.006 and dev[1] < 0.006 and dev[2] < 0.003, dev


def test_a_study_replays_its_worst_sample_on_the_emulated_board_by_default(tmp_path, capsys):
    """``arssmc robustness`` without ``--replay``: the worst sample of each controller runs on
    the emulated board, and board_vs_model.md puts it beside the model, agreeing."""
    from arssmc.cli import main

    out = tmp_path / "study"
    rc = main(["robustness", "--spec", "mega-adk", "--trajectory", "I", "--controllers", "arssmc",
               "--samples", "3", "--chunk", "3", "--duration", "3", "--workers", "0", "--no-progress",
               "--worst", "0", "--out", str(out)])
    assert rc == 0
    rows = [ln for ln in (out / "board_vs_model.md").read_text().splitlines() if ln.startswith("| I |")]
    assert len(rows) == 1, rows
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[1] == "arssmc" and cells[4] == "ok" and cells[-1] == "yes", cells
