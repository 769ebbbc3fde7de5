"""Long runs of trajectory I: are the adaptive estimates bounded and do they drift?

:func:`soak` repeats the figure eight (period 2 pi s) for ``duration_s`` on the model and
returns, per axis, the largest ``|lambda hat|`` and ``mu hat`` and their least-squares slopes
(per minute) over the run after ``settle_s`` (the paper's disturbance windows lie in the first
63 s), plus the tracking IAE of the last ``window_s``.
"""

from __future__ import annotations

import numpy as np

from .core.sim import simulate
from .core.spec import Spec
from .core.trajectory import EightTrajectory


def soak(spec: Spec, kind: str = "arssmc", duration_s: float = 1200.0, settle_s: float = 300.0,
         window_s: float = 300.0, dtype=np.float64) -> dict:
    """The figures of a ``duration_s`` run of trajectory I (module docstring)."""
    traj = EightTrajectory(duration_s=duration_s, name="I")
    r = simulate(spec, traj, kind=kind, dtype=dtype, duration_s=duration_s)
    keep = r.t >= settle_s
    t_min = r.t[keep] / 60.0
    out = {"controller": kind, "status": r.status.state, "duration_s": float(r.t[-1]),
           "lam_abs_max": tuple(float(v) for v in np.max(np.abs(r.lam), axis=0)),
           "mu_max": tuple(float(v) for v in np.max(r.mu, axis=0)),
           "lam_slope_per_min": tuple(float(np.polyfit(t_min, r.lam[keep, j], 1)[0]) for j in range(3)),
           "mu_slope_per_min": tuple(float(np.polyfit(t_min, r.mu[keep, j], 1)[0]) for j in range(3))}
    last = r.t >= r.t[-1] - window_s
    e = np.abs(r.ref - r.pose)[last]
    out["iae_last_window"] = tuple(float(v) for v in np.sum(e, axis=0) / r.rate_hz)
    return out
