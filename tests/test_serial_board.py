"""The serial board's deadline placement (pure arithmetic; no port, no clock)."""

from __future__ import annotations

import math

import pytest

from arssmc.boards.serial_board import BITS_PER_BYTE, aligned_deadline

H = 0.005
BAUD = 115200


@pytest.mark.parametrize("planned", [100.0, 100.0012, 100.0049, 100.00731])
def test_deadline_puts_the_pose_end_mid_period_within_one_period_of_the_plan(planned):
    starts = [100.0003 + k * H for k in range(5)]  # board periods start at 0.3 ms phase
    pose_bytes = 40
    d = aligned_deadline(starts, pose_bytes, BAUD, H, planned)
    assert planned <= d < planned + H
    pose_end_phase = (d + pose_bytes * BITS_PER_BYTE / BAUD - 100.0003) % H
    assert math.isclose(pose_end_phase, H / 2, abs_tol=1e-9)


def test_the_earliest_period_start_estimate_wins_over_delayed_ones():
    """Arrival latency only delays an estimate: 0.8 ms and 2 ms late ones are ignored."""
    true_start = 50.0001
    starts = [true_start + 0.0008, true_start + H, true_start + 2 * H + 0.002]
    d = aligned_deadline(starts, 0, BAUD, H, 50.02)
    assert math.isclose((d - true_start) % H, H / 2, abs_tol=1e-9)
