"""Reference feasibility by inverse dynamics (arssmc.core.trajcheck) and its CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arssmc.cli import main
from arssmc.core.plant import Plant
from arssmc.core.spec import load_spec
from arssmc.core.trajcheck import check, free_speed_rad_s, top_speeds
from arssmc.core.trajectory import PiecewiseLinear, load_trajectory

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MEGA = ROOT / "profiles" / "mega-adk.toml"


@pytest.fixture(scope="module")
def spec():
    return load_spec(MEGA)


def test_trajectory_i_is_feasible_on_the_default_profile(spec):
    f = check(spec, load_trajectory("I"))
    assert f.feasible and f.failure is None
    umax, _, _ = f.max_voltage
    assert 1.0 < umax < spec.supply.voltage_v  # the figure eight needs a few volts
    assert f.max_speed[0] < free_speed_rad_s(spec)


def test_inverse_dynamics_voltages_drive_the_plant_along_the_reference(spec):
    """Open loop: the voltages the check says are needed make the Newton-Euler plant (an
    independent implementation) follow trajectory I to within a millimetre over 2 s."""
    from arssmc.core.scenario import Disturbances

    traj = load_trajectory("I")
    f = check(spec, traj, duration_s=2.0)
    dist = Disturbances(spec.experiment.disturbance, traj.name)
    plant = Plant(spec.robot, spec.supply, dist, traj.initial_pose)
    x0, v0, _ = traj.reference(0.0)
    plant.reset(x0, v0)
    h = spec.controller.period_s
    for k in range(len(f.t) - 1):
        # the ZOH of u over [t_k, t_k + h): the mean of the two ends
        plant.advance(tuple(0.5 * (f.u_v[k] + f.u_v[k + 1])), k * h, h, spec.controller.plant_substeps)
    pos = traj.reference(f.t[-1])[0]
    assert np.max(np.abs(np.array(plant.state[:3]) - np.array(pos))) < 1e-3


def test_top_speed_is_the_plant_steady_speed_on_the_full_supply(spec):
    vx = top_speeds(spec)[0]
    plant = Plant(spec.robot, spec.supply, None, (0.0, 0.0, 0.0))
    v = spec.supply.voltage_v
    for _ in range(400):  # 2 s of the x pattern at full voltage (wheels 1, 3 back, 2, 4 forward)
        plant.advance((-v, v, -v, v), 0.0, 0.005, 4)
    assert plant.state[3] == pytest.approx(vx, rel=1e-3)
    assert plant.state[3] > 1.0


def test_a_path_at_twice_the_top_speed_fails_at_its_start_naming_time_and_wheel(spec):
    v = 2.0 * top_speeds(spec)[0]
    traj = PiecewiseLinear("fast", [[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [4.0, 3.0 * v, 0.0, 0.0]],
                           duration_s=6.0)
    f = check(spec, traj)
    t, wheel, what = f.failure
    assert t == pytest.approx(1.0) and wheel in (1, 2, 3, 4) and "V of a 12 V supply" in what
    # every sample of the fast leg needs twice the supply (back-EMF alone)
    leg = (f.t > 1.01) & (f.t < 3.99)
    assert np.all(np.max(np.abs(f.u_v[leg]), axis=1) == pytest.approx(2.0 * spec.supply.voltage_v, rel=1e-6))
    assert not np.any(np.max(np.abs(f.u_v[f.t > 4.01]), axis=1) > spec.supply.voltage_v)


def test_cli_trajectory_check_reports_and_strict_exits_2(tmp_path, capsys):
    assert main(["trajectory", "check", "--spec", str(MEGA), "--trajectory", "I"]) == 0
    out = capsys.readouterr().out
    assert "feasible: the supply covers the reference" in out
    fast = tmp_path / "fast.toml"
    fast.write_text('[trajectory]\nwaypoints = [[0, 0, 0, 0], [1, 0, 0, 0], [2, 4, 0, 0]]\n')
    assert main(["trajectory", "check", "--spec", str(MEGA), "--trajectory", str(fast)]) == 0
    out = capsys.readouterr().out
    assert "INFEASIBLE: first at t = 1 s, wheel" in out
    assert main(["trajectory", "check", "--spec", str(MEGA), "--trajectory", str(fast), "--strict"]) == 2


def test_generate_warns_and_strict_refuses_an_infeasible_reference(tmp_path, capsys):
    fast = tmp_path / "fast.toml"
    fast.write_text('[trajectory]\nwaypoints = [[0, 0, 0, 0], [1, 0, 0, 0], [2, 4, 0, 0]]\n')
    args = ["generate", "--spec", str(MEGA), "--trajectory", str(fast), "--out", str(tmp_path / "p")]
    assert main(args + ["--strict"]) == 2
    assert "error: trajectory fast is infeasible" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()
    assert main(args) == 0
    assert "warning: trajectory fast is infeasible" in capsys.readouterr().err
    assert (tmp_path / "p" / "platformio.ini").is_file()
    assert main(["generate", "--spec", str(MEGA), "--trajectory", "I", "--out", str(tmp_path / "q"),
                 "--strict"]) == 0
    assert "infeasible" not in capsys.readouterr().err
    assert math.isfinite(free_speed_rad_s(load_spec(MEGA)))
