"""The serial board's deadline placement (pure arithmetic; no port, no clock)."""

from __future__ import annotations

import math

import pytest

from arssmc.boards.serial_board import BITS_PER_BYTE, PHASE_SAMPLES, aligned_deadline

H = 0.005
BAUD = 115200


@pytest.mark.parametrize("planned", [100.0, 100.0012, 100.0049, 100.00731])
def test_deadline_puts_the_pose_end_mid_period_within_one_period_of_the_plan(planned):
    starts = [100.0003 + k * H for k in range(PHASE_SAMPLES)]  # board periods start at 0.3 ms phase
    pose_bytes = 40
    d = aligned_deadline(starts, pose_bytes, BAUD, H, planned)
    assert planned <= d < planned + H
    pose_end_phase = (d + pose_bytes * BITS_PER_BYTE / BAUD - 100.0003) % H
    assert math.isclose(pose_end_phase, H / 2, abs_tol=1e-9)


def test_a_late_and_an_early_estimate_do_not_move_the_phase():
    """A frame read 2 ms late and one that came 1.5 ms early (an emulated board catching up)
    among five good ones: the median keeps the phase; old estimates beyond the window do
    not count."""
    true_start = 50.0001
    starts = [true_start - 40 * H + 0.0021]  # outside the window
    starts += [true_start + k * H + e for k, e in enumerate([0.0001, 0.002, 0.0, -0.0015, 0.0002,
                                                              0.0001, 0.0, 0.0001, 0.0])]
    d = aligned_deadline(starts, 0, BAUD, H, 50.2)
    assert abs(((d - true_start) % H) - H / 2) <= 0.0001
