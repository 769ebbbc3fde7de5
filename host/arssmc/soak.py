"""Long runs of trajectory I: are the adaptive estimates bounded and do they drift?

:func:`soak` repeats the figure eight (period 2 pi s) for ``duration_s`` on the model and
returns, per axis, the largest ``|lambda hat|`` and ``mu hat`` and their least-squares slopes
(per minute) over the run after ``settle_s`` (the paper's disturbance windows lie in the first
63 s), plus the tracking IAE of the last ``window_s``. :func:`board_soak` measures the same on
a board in the loop (the generated firmware on the emulated ATmega2560, lockstep), from the
board's DIAG frames, and adds the board's overruns and its largest step time.
"""

from __future__ import annotations

import numpy as np

from .core.sim import simulate
from .core.spec import Spec
from .core.trajectory import EightTrajectory


def _figures(t, lam, mu, settle_s: float) -> dict:
    """Largest |lambda hat| and mu hat per axis, and their slopes per minute after ``settle_s``
    (after the first quarter of a run shorter than that)."""
    keep = t >= min(settle_s, 0.25 * float(t[-1]))
    t_min = t[keep] / 60.0
    out = {"lam_abs_max": tuple(float(v) for v in np.max(np.abs(lam), axis=0)),
           "mu_max": tuple(float(v) for v in np.max(mu, axis=0)),
           "lam_slope_per_min": tuple(float(np.polyfit(t_min, lam[keep, j], 1)[0]) for j in range(3)),
           "mu_slope_per_min": tuple(float(np.polyfit(t_min, mu[keep, j], 1)[0]) for j in range(3))}
    return out


def board_soak(spec: Spec, kind: str = "arssmc", duration_s: float = 1200.0, settle_s: float = 300.0,
               window_s: float = 300.0, folder=None, project=None) -> dict:
    """:func:`soak` on the emulated board (lockstep): the firmware of ``spec`` for trajectory I,
    generated and built in ``folder`` (a temporary one by default) unless ``project`` names one
    already built; the estimates from its DIAG frames (every ``board.telemetry_diag_every``
    periods)."""
    import tempfile
    from pathlib import Path

    from .boards import open_board
    from .hil_cli import prepare_firmware
    from .rig import run_hil

    folder = Path(folder or tempfile.mkdtemp(prefix="arssmc-soak-"))
    traj = EightTrajectory(duration_s=duration_s, name="I")
    if project is None:
        project = prepare_firmware(spec, kind, "I", "emulated", folder / "project")
    board = open_board("emulated", spec, project, None, "lockstep")
    res = run_hil(spec, traj, board, kind, folder / "soak.jsonl", duration_s=duration_s)
    r = res.run
    rate = spec.controller.rate_hz
    t = np.array([d.tick / rate for d in res.diag])
    lam = np.array([d.lam for d in res.diag], dtype=np.float64)
    mu = np.array([d.mu for d in res.diag], dtype=np.float64)
    out = {"controller": kind, "status": r.status.state, "duration_s": float(r.t[-1]) if len(r.t) else 0.0,
           "diag_frames": len(res.diag), **_figures(t, lam, mu, settle_s),
           "overruns": res.link.get("overruns"),
           "step_cycles_max": res.timing.get("firmware_step_cycles", {}).get("max")}
    last = r.t >= r.t[-1] - window_s
    e = np.abs(r.ref - r.pose)[last]
    out["iae_last_window"] = tuple(float(v) for v in np.sum(e, axis=0) / rate)
    return out


def soak(spec: Spec, kind: str = "arssmc", duration_s: float = 1200.0, settle_s: float = 300.0,
         window_s: float = 300.0, dtype=np.float64) -> dict:
    """The figures of a ``duration_s`` run of trajectory I (module docstring)."""
    traj = EightTrajectory(duration_s=duration_s, name="I")
    r = simulate(spec, traj, kind=kind, dtype=dtype, duration_s=duration_s)
    out = {"controller": kind, "status": r.status.state, "duration_s": float(r.t[-1]),
           **_figures(r.t, r.lam, r.mu, settle_s)}
    last = r.t >= r.t[-1] - window_s
    e = np.abs(r.ref - r.pose)[last]
    out["iae_last_window"] = tuple(float(v) for v in np.sum(e, axis=0) / r.rate_hz)
    return out
