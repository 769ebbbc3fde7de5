"""The sampled-data stability condition of the boundary layer, and the trend of mu.

Inside the boundary layer ARSSMC behaves like ``sigma_ddot = -(kd mu / delta) sigma_dot``:
with a zero-order hold at period h it is stable only while ``mu < 2 delta / (kd h)`` (ARSMC:
``mu < delta (2/(kd h) - lam)``; PID has no condition). Given the mu reached on an axis (a
trace from a model run or the firmware's DIAG frames), these functions give its maximum, its
trend at the end of the run, and the margin to the limit. Pure figures, no I/O.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

TREND_TAIL_FRACTION = 0.1  # "still growing": mu's rise over the last 10 % of the run


def sampled_data_limit(kind: str, gains: Any, axis: int, period_s: float) -> float:
    """Largest mu for which the boundary layer is stable at period h (inf: no condition).

    ARSSMC: ``2 delta / (kd h)`` (docs/paper.md); ARSMC: ``delta (2 / (kd h) - lam)``
    (``s_dot = -kd (lam + mu/delta) s`` held over h); PID has no switching term.
    """
    if kind == "arssmc":
        return 2.0 * gains.delta[axis] / (gains.kd[axis] * period_s)
    if kind == "arsmc":
        return gains.delta[axis] * (2.0 / (gains.kd[axis] * period_s) - gains.lam[axis])
    return math.inf


def mu_trend(t: np.ndarray, mu: np.ndarray, cap: float = math.inf,
             tail_fraction: float = TREND_TAIL_FRACTION) -> dict[str, Any]:
    """max, final value and the rise over the last ``tail_fraction`` of the run of one mu trace."""
    t = np.asarray(t, dtype=float)
    mu = np.asarray(mu, dtype=float)
    if mu.size == 0:
        return {"max": 0.0, "final": 0.0, "slope_per_s": 0.0, "growing": False, "at_cap": False}
    t_end = float(t[-1])
    i0 = int(np.searchsorted(t, t_end - tail_fraction * (t_end - float(t[0]))))
    i0 = min(i0, mu.size - 1)
    span = t_end - float(t[i0])
    rise = float(mu[-1] - mu[i0])
    slope = rise / span if span > 0 else 0.0
    final = float(mu[-1])
    at_cap = math.isfinite(cap) and final >= cap * (1 - 1e-6)
    growing = (not at_cap) and rise > 1e-6 * max(1.0, abs(final))
    return {"max": float(np.max(mu)), "final": final, "slope_per_s": slope, "growing": growing,
            "at_cap": at_cap}


def sampled_data_axis(mu_max: float, trend: Mapping[str, Any], limit: float,
                      cap: float = math.inf) -> dict[str, Any]:
    """The sampled-data condition on one axis: margin ``limit / mu_max``, and its outlook."""
    ok = mu_max < limit
    margin = limit / mu_max if mu_max > 0 else math.inf
    bounded = math.isfinite(cap) and cap < limit  # the cap keeps mu below the limit for ever
    out = {"mu_max": mu_max, "limit": limit, "margin": margin, "ok": ok, "cap": cap,
           "cap_below_limit": bounded, "growing": bool(trend.get("growing")),
           "slope_per_s": trend.get("slope_per_s", 0.0)}
    if trend.get("growing") and ok and not bounded and trend.get("slope_per_s", 0) > 0:
        out["time_to_limit_s"] = (limit - trend["final"]) / trend["slope_per_s"]
    return out
