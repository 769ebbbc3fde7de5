"""Reference trajectories I (eq. 38), II (eq. 39 continuous reading) and user waypoint files."""

import math

import numpy as np
import pytest

from arssmc.core.errors import SpecError
from arssmc.core.trajectory import load_trajectory, parse_trajectory


def test_trajectory_i_shape_and_start():
    tr = load_trajectory("I")
    assert tr.name == "I" and tr.duration_s == 63.0 and tr.initial_pose == (0.3, 0.0, 0.0)
    pos, vel, acc = tr.reference(0.0)
    assert pos == pytest.approx((0.3, 0.0, 0.0)) and vel == pytest.approx((0.0, 0.4, 0.0))
    for t in (0.3, 1.7, 4.0, 33.3):
        s, c = math.sin(t), math.cos(t)
        p = tr.reference(t)[0]
        assert p[0] == pytest.approx(0.3 * c / (1 + s * s), abs=1e-15)
        assert p[1] == pytest.approx(0.4 * s * c / (1 + s * s), abs=1e-15)
        assert p[2] == 0.0
    assert tr.segments() is None


@pytest.mark.parametrize("t", [0.0, 0.5, 1.3, 2.9, 4.4, 17.0, 62.0])
def test_trajectory_i_derivatives_vs_finite_differences(t):
    tr = load_trajectory("I")
    d = 1e-5
    pm, vm, _ = tr.reference(t - d)
    p0, v0, a0 = tr.reference(t)
    pp, vp, _ = tr.reference(t + d)
    np.testing.assert_allclose(v0, (np.array(pp) - pm) / (2 * d), atol=1e-9)
    np.testing.assert_allclose(a0, (np.array(vp) - vm) / (2 * d), atol=1e-8)
    np.testing.assert_allclose(a0, (np.array(pp) - 2 * np.array(p0) + pm) / d**2, atol=2e-5)


def test_trajectory_ii_waypoints_and_continuity():
    tr = load_trajectory("II")
    assert tr.name == "II" and tr.duration_s == 120.0 and tr.initial_pose == (0.0, 0.0, 0.0)
    want = {0: (0, 0, 0), 20: (2, 0, 0), 40: (2, 0, 1.57), 60: (2, 1.5, 1.57), 80: (0, 1.5, 1.57),
            100: (0, 0, 1.57), 120: (0, 0, 0)}
    for t, p in want.items():
        np.testing.assert_allclose(tr.reference(float(t))[0], p, atol=1e-12)
        np.testing.assert_allclose(tr.reference(t - 1e-9)[0], p, atol=1e-9)  # continuous
        np.testing.assert_allclose(tr.reference(t + 1e-9)[0], p, atol=1e-9)
    # the continuous reading of eq. 39
    assert tr.reference(30.0)[0][2] == pytest.approx(0.0785 * 30 - 1.57)
    assert tr.reference(90.0)[0][1] == pytest.approx(-0.075 * 90 + 7.5)
    assert tr.reference(110.0)[0][1] == 0.0


def test_trajectory_ii_velocity_steps_and_zero_acceleration():
    tr = load_trajectory("II")
    # at a corner the left segment applies (t0 < t <= t1)
    assert tr.reference(20.0)[1] == pytest.approx((0.1, 0.0, 0.0))
    assert tr.reference(20.0 + 1e-9)[1] == pytest.approx((0.0, 0.0, 0.0785))
    assert tr.reference(0.0)[1] == pytest.approx((0.1, 0.0, 0.0))
    assert tr.reference(70.0)[1] == pytest.approx((-0.1, 0.0, 0.0))
    assert tr.reference(125.0) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for t in np.linspace(0, 120, 97):
        assert tr.reference(float(t))[2] == (0.0, 0.0, 0.0)  # the corners' Diracs are dropped
    segs = tr.segments()
    assert len(segs) == 6
    t0, t1, p0, k = segs[1]
    assert (t0, t1, p0) == (20.0, 40.0, (2.0, 0.0, 0.0)) and k == pytest.approx((0, 0, 0.0785))


def _write(tmp_path, text):
    p = tmp_path / "traj.toml"
    p.write_text(text)
    return p


def test_user_trajectory_file(tmp_path):
    p = _write(tmp_path, '[trajectory]\nname = "sq"\nwaypoints = [[0, 0, 0, 0], [10, 1, 0, 0], [20, 1, 2, 1.0]]\n')
    tr = load_trajectory(str(p))
    assert tr.name == "sq" and tr.duration_s == 20.0 and tr.initial_pose == (0.0, 0.0, 0.0)
    assert tr.reference(15.0)[0] == pytest.approx((1.0, 1.0, 0.5))
    assert tr.reference(15.0)[1] == pytest.approx((0.0, 0.2, 0.1))
    q = _write(tmp_path, "[trajectory]\nwaypoints = [[0, 1, 2, 3], [1, 1, 2, 3]]\n")
    assert load_trajectory(q).name == "traj"  # default: the file's stem


@pytest.mark.parametrize("waypoints, field, words", [
    ("[[0, 0, 0, 0], [5, 1, 0, 0], [5, 2, 0, 0]]", "trajectory.waypoints[2]", "strictly increasing"),
    ("[[0, 0, 0, 0], [5, 1, 0, 0], [4, 2, 0, 0]]", "trajectory.waypoints[2]", "strictly increasing"),
    ("[[1, 0, 0, 0], [5, 1, 0, 0]]", "trajectory.waypoints[0]", "t = 0"),
    ("[[0, 0, 0, 0]]", "trajectory.waypoints[0]", "at least 2"),
    ("[[0, 0, 0, 0], [5, 1, 0]]", "trajectory.waypoints[1]", "[t_s, x_m, y_m, phi_rad]"),
    ('[[0, 0, 0, 0], [5, "a", 0, 0]]', "trajectory.waypoints[1]", "finite numbers"),
    ("[[0, 0, 0, 0], [5, 1, 0, true]]", "trajectory.waypoints[1]", "finite numbers"),
    ("[[0, 0, 0, 0], [5, nan, 0, 0]]", "trajectory.waypoints[1]", "finite numbers"),
])
def test_user_trajectory_errors_name_the_point(tmp_path, waypoints, field, words):
    p = _write(tmp_path, f"[trajectory]\nwaypoints = {waypoints}\n")
    with pytest.raises(SpecError) as ei:
        load_trajectory(p)
    assert ei.value.field == field and str(ei.value).startswith(field + ":")
    assert words in str(ei.value)


def test_user_trajectory_structure_errors(tmp_path):
    with pytest.raises(SpecError, match=r"^trajectory: .*cannot read"):
        load_trajectory(tmp_path / "missing.toml")
    with pytest.raises(SpecError, match=r"^trajectory.waypoints: required"):
        parse_trajectory({"trajectory": {"name": "x"}})
    with pytest.raises(SpecError, match=r"^trajectory.repeat: unknown field"):
        parse_trajectory({"trajectory": {"waypoints": [[0, 0, 0, 0], [1, 0, 0, 0]], "repeat": True}})
    with pytest.raises(SpecError, match=r"^trajectory: required table"):
        parse_trajectory({})
    with pytest.raises(SpecError, match=r"^trajectory: .*not valid TOML"):
        load_trajectory(_write(tmp_path, "[trajectory\n"))
