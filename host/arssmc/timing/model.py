"""The float32 model runs of ``arssmc timing``, and the gains each trajectory runs with.

:func:`model_run` simulates the spec's closed loop with the firmware's float32 arithmetic at a
given rate (optionally without sensor noise and quantisation), for the sampled-data
condition, the chatter check and the sweep. Worker processes get the spec as a
:func:`spec_ref` (its file and disturbance choice) and load it again (:func:`load_ref`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.spec import Spec

TRAJECTORIES = ("I", "II")  # the built-in trajectories, measured when the spec names no file


@dataclass
class ModelRun:
    trajectory: str
    rate_hz: float
    ok: bool
    status: str
    t: np.ndarray
    mu: np.ndarray
    u: np.ndarray


def spec_ref(spec: Spec) -> tuple[str, str]:
    """What a worker process needs to load ``spec`` again: its file and the --disturbance
    choice (``"none"`` when this spec runs without one)."""
    return (str(Path(spec.source).resolve()),
            "none" if spec.experiment.disturbance.kind == "none" else "spec")


def load_ref(ref: str | tuple[str, str]) -> Spec:
    from ..core.spec import load_spec

    path, choice = (ref, "spec") if isinstance(ref, str) else ref
    return load_spec(path).with_disturbance(choice)


def model_run(spec_path: str | tuple[str, str], kind: str, trajectory: str, rate_hz: float,
              duration_s: float | None, noise_free: bool = False) -> ModelRun:
    """One float32 model run (the firmware's arithmetic) at ``rate_hz``; ``noise_free``
    turns the sensor's noise and quantisation off."""
    from dataclasses import replace

    from ..core.sim import simulate

    spec = load_ref(spec_path)
    if noise_free:
        spec = replace(spec, sensor=replace(spec.sensor, position_noise_m=0.0, angle_noise_rad=0.0,
                                            position_quantum_m=0.0, angle_quantum_rad=0.0))
    run = simulate(spec, trajectory, kind, rate_hz=rate_hz, dtype=np.float32,
                   duration_s=_clip_duration(duration_s, trajectory))
    status = run.status.state if run.status.time_s is None else f"{run.status.state} at {run.status.time_s:.4g} s"
    return ModelRun(trajectory, rate_hz, run.status.state == "ok", status, run.t, run.mu, run.u)


def _clip_duration(duration_s: float | None, trajectory: str) -> float | None:
    from ..core.trajectory import load_trajectory

    if duration_s is None:
        return None
    return min(float(duration_s), load_trajectory(trajectory).duration_s)


def model_task(args: tuple) -> ModelRun:
    return model_run(*args)


def trajectory_gains(spec: Spec, kind: str, trajectory: str):
    """The gain set the firmware compiles in: the override of the trajectory's name, if any."""
    from ..core.trajectory import load_trajectory

    name = trajectory if trajectory in TRAJECTORIES else load_trajectory(trajectory).name
    return spec.controller.gains_for(kind, name)
