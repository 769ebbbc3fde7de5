"""Replay one sample of a robustness study with recording: on the reference model, or on the
emulated board.

:func:`plant_spec` is the spec the *plant side* of a sample runs: the sample's robot (its
supply factor folded into alpha, :mod:`arssmc.robust_sample`), sensor (noise deviations
times the factor, the sample's noise seed, its latency), disturbance (the scenario, F_ex times
the factor) and the study's failure bound as the divergence bound. The controller keeps the
spec's robot, supply and gains: on the model it is built from the nominal spec
(:func:`replay_model`, :func:`arssmc.core.sim.simulate` in float32); on the emulated board it is
the firmware generated from the nominal spec (:func:`replay_board`, the ``arssmc hil --board
emulated`` machinery in lockstep), whose HELLO names the nominal spec's hash. The reference
model has no output delay: a sample's drawn delay acts in the compiled evaluator only (the
emulated board has the delay of its own step timing).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .robust_engine import Study
from .robust_sample import Conditions
from .core.spec import Spec


def plant_spec(study: Study, c: Conditions) -> Spec:
    """The spec of sample ``c``'s plant side (module docstring)."""
    spec = study.spec
    s = spec.sensor
    sensor = dataclasses.replace(s, position_noise_m=s.position_noise_m * c.noise_factor,
                                 angle_noise_rad=s.angle_noise_rad * c.noise_factor,
                                 seed=c.noise_seed, latency_periods=c.latency_periods)
    d = spec.experiment.disturbance
    d = dataclasses.replace(d, kind="none") if c.disturbance == "none" else dataclasses.replace(
        d, f_ex_n=d.f_ex_n * c.f_ex_factor)
    bound = min(study.robustness.failure_error_m, spec.experiment.divergence_error_m)
    exp = dataclasses.replace(spec.experiment, disturbance=d, divergence_error_m=bound)
    return dataclasses.replace(spec, robot=c.robot, sensor=sensor, experiment=exp)


def replay_model(study: Study, c: Conditions, trajectory: str, kind: str):
    """Sample ``c`` on the reference model (float32 controller of the nominal spec) -> RunResult."""
    from .core.controllers import make_controller
    from .core.scenario import Disturbances
    from .core.sim import simulate
    from .core.trajectory import load_trajectory

    spec = study.spec
    traj = load_trajectory(trajectory)
    ps = plant_spec(study, c)
    ctl = spec.controller
    dist = Disturbances(ps.experiment.disturbance, traj.name)
    controller = make_controller(kind, ctl.gains_for(kind, traj.name), spec.robot, spec.supply,
                                 ctl.anti_windup, ctl.period_s, np.float32, dist.psi_rad, dist.lever_m)
    return simulate(ps, traj, kind=kind, dtype=np.float32, duration_s=study.duration_of(traj),
                    controller=controller)


def replay_board(study: Study, c: Conditions, trajectory: str, kind: str, work_dir: Path,
                 project: Path | None = None):
    """Sample ``c`` on the emulated ATmega2560 in lockstep, the firmware of the nominal spec
    (``project``, a built project of it; default: generated and built once per controller and
    trajectory into ``work_dir``) -> RunResult."""
    from .boards import open_board
    from .hil_cli import prepare_firmware
    from .rig import run_hil
    from .core.trajectory import load_trajectory

    spec = study.spec.with_controller(kind)
    traj = load_trajectory(trajectory)
    if project is None:
        project = Path(work_dir) / f"{spec.name}-{kind}-{Path(trajectory).stem}"
        if not (project / ".pio").exists():
            prepare_firmware(spec, kind, trajectory, "emulated", project)
    board = open_board("emulated", spec, project, None, "lockstep")
    ps = dataclasses.replace(plant_spec(study, c), controller=spec.controller)
    log = Path(work_dir) / f"sample{c.index}-{kind}-{Path(trajectory).stem}.jsonl"
    res = run_hil(ps, trajectory, board, kind, log, duration_s=study.duration_of(traj))
    return res.run
