"""The soak figures of the emulated board (arssmc.soak.board_soak) on a short run."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytestmark = pytest.mark.emulator


def test_board_soak_reads_the_estimates_from_diag_frames_and_agrees_with_the_model(mega_spec, firmware, tmp_path):
    """40 s of trajectory I on the emulated board: one DIAG frame every telemetry_diag_every
    periods, no overrun, the estimates inside their projections, and the largest mu hat and
    |lambda hat| per axis within 10 % (or 0.05) of the float32 model's over the same run."""
    from arssmc.soak import board_soak, soak

    board = board_soak(mega_spec, "arssmc", 40.0, settle_s=10.0, window_s=10.0, folder=tmp_path,
                       project=firmware["I"])
    model = soak(mega_spec, "arssmc", 40.0, settle_s=10.0, window_s=10.0, dtype=np.float32)
    g = mega_spec.controller.gains["arssmc"]
    every = mega_spec.board.telemetry_diag_every
    assert board["status"] == "ok" and board["overruns"] == 0
    assert abs(board["diag_frames"] - 40.0 * mega_spec.controller.rate_hz / every) <= 2
    assert all(0.0 < m <= cap for m, cap in zip(board["mu_max"], g.mu_max))
    assert all(v <= cap for v, cap in zip(board["lam_abs_max"], g.lambda_max))
    assert all(math.isfinite(v) for v in board["lam_slope_per_min"] + board["mu_slope_per_min"])
    for key in ("mu_max", "lam_abs_max"):
        for b, m in zip(board[key], model[key]):
            assert abs(b - m) <= max(0.1 * m, 0.05), (key, board[key], model[key])
