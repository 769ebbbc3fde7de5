"""``arssmc trajectory show T [--plot DIR]``: what a trajectory asks of the robot, per axis.

:func:`sample` evaluates the reference on a grid of :data:`STEP_S` (at most :data:`MAX_SAMPLES`
points; every break of its pieces included), from its piecewise polynomials when it has them
(vectorised), else by ``reference(t)``. :func:`summary` gives the lines printed: the duration,
what the trajectory is made of, the fit error against the table it came from, and per axis
(x_m, y_m, phi_rad) the range, the peak |velocity| and the peak |acceleration| with their times;
for a piecewise-linear trajectory also its largest velocity step at a corner (where the
acceleration is a Dirac, which the reference drops). :func:`write_plot` draws position,
velocity and acceleration of each axis (``trajectory_T.png``, 3 x 3 panels) and the x-y path
(``path_T.png``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .core.splines import evaluate
from .core.trajectory import Trajectory
from .plots import _save, _tag

STEP_S = 0.002
MAX_SAMPLES = 200_000
AXES = ("x", "y", "phi")
UNITS = (("m", "m/s", "m/s^2"), ("m", "m/s", "m/s^2"), ("rad", "rad/s", "rad/s^2"))


@dataclass(frozen=True)
class Samples:
    t: np.ndarray  # (N,)
    pos: np.ndarray  # (N, 3)
    vel: np.ndarray
    acc: np.ndarray


def sample(traj: Trajectory) -> Samples:
    """The reference on the grid (module docstring)."""
    n = min(MAX_SAMPLES, int(math.ceil(traj.duration_s / STEP_S)) + 1)
    t = np.linspace(0.0, traj.duration_s, n)
    try:
        pp = traj.polynomials()
    except NotImplementedError:
        rows = np.array([[v for part in traj.reference(float(x)) for v in part] for x in t])
        return Samples(t, rows[:, 0:3], rows[:, 3:6], rows[:, 6:9])
    t = np.union1d(t, np.asarray(pp.breaks_s))
    pos, vel, acc = evaluate(pp, t)
    return Samples(t, pos, vel, acc)


def summary(traj: Trajectory, s: Samples | None = None) -> list[str]:
    """The lines ``trajectory show`` prints."""
    s = s if s is not None else sample(traj)
    lines = [f"trajectory {traj.name}: {traj.description}, {traj.duration_s:g} s"]
    if traj.fit is not None:
        lines.append(f"fit: {traj.fit.text()}")
    lines.append(f"{'axis':4}  {'range':>24}  {'peak |velocity|':>30}  {'peak |acceleration|':>32}")
    for j, axis in enumerate(AXES):
        u = UNITS[j]
        kv = int(np.argmax(np.abs(s.vel[:, j])))
        ka = int(np.argmax(np.abs(s.acc[:, j])))
        rng = f"{s.pos[:, j].min():.4g} .. {s.pos[:, j].max():.4g} {u[0]}"
        vel = f"{abs(s.vel[kv, j]):.4g} {u[1]} at t = {s.t[kv]:.4g} s"
        acc = f"{abs(s.acc[ka, j]):.4g} {u[2]} at t = {s.t[ka]:.4g} s"
        lines.append(f"{axis:4}  {rng:>24}  {vel:>30}  {acc:>32}")
    turns = (s.pos[:, 2].max() - s.pos[:, 2].min()) / (2.0 * math.pi)
    lines.append(f"heading: {s.pos[0, 2]:.4g} rad at the start, {s.pos[-1, 2]:.4g} rad at the end "
                 f"({turns:.3g} turns swept)")
    segs = traj.segments()
    if segs:
        steps = [max(abs(b[3][j] - a[3][j]) for j in range(2)) for a, b in zip(segs[:-1], segs[1:])]
        steps.append(max(abs(v) for v in segs[-1][3][:2]))  # to the hold after the last waypoint
        k = int(np.argmax(steps))
        lines.append(f"corners: the x/y velocity steps by up to {steps[k]:.4g} m/s (at t = "
                     f"{segs[k][1]:g} s); the acceleration there is a Dirac the reference drops")
    return lines


def write_plot(traj: Trajectory, out_dir: str | Path, s: Samples | None = None) -> list[Path]:
    """``trajectory_T.png`` (position, velocity, acceleration per axis) and ``path_T.png``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    s = s if s is not None else sample(traj)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = _tag(traj)
    fig = Figure(figsize=(12, 8), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 3, sharex=True)
    for j, axis in enumerate(AXES):
        for r, (data, what) in enumerate(((s.pos, "position"), (s.vel, "velocity"), (s.acc, "acceleration"))):
            ax = axes[r][j]
            ax.plot(s.t, data[:, j], linewidth=1.0)
            ax.set_ylabel(f"{axis} {what} ({UNITS[j][r]})")
            ax.grid(True, alpha=0.3)
        axes[2][j].set_xlabel("t (s)")
    fig.suptitle(f"trajectory {traj.name}: {traj.description}")
    paths = [_save(fig, out / f"trajectory_{tag}.png")]
    fig = Figure(figsize=(6, 6), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(s.pos[:, 0], s.pos[:, 1], linewidth=1.0)
    ax.plot([s.pos[0, 0]], [s.pos[0, 1]], "o", label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend()
    ax.grid(True, alpha=0.3)
    ax.set_title(f"trajectory {traj.name}: x-y path")
    paths.append(_save(fig, out / f"path_{tag}.png"))
    return paths
