"""The empirical chatter check: total variation of the wheel voltages against a faster run.

A run at the configured rate chatters when the total variation per second of its applied
voltages exceeds :data:`CHATTER_TV_RATIO` times that of a reference run
:data:`CHATTER_RATE_FACTOR` times faster, averaged over each slow period (what a hold at the
configured rate could follow), or when it diverges and the reference does not. The share of
power above rate/4 is reported beside. Pure figures, no I/O.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

CHATTER_RATE_FACTOR = 10  # the reference run of the chatter check is this much faster
CHATTER_TV_RATIO = 2.0  # chatter: TV per second above this multiple of the fast run's


def chatter_metrics(u: np.ndarray, rate_hz: float) -> dict[str, float]:
    """Total variation per second of the wheel voltages, and the share of their power above
    ``rate/4`` (the upper half of the band a ``rate`` Hz loop can produce)."""
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    n = u.shape[0]
    if n < 4:
        return {"tv_per_s": 0.0, "hf_share": 0.0}
    duration = (n - 1) / rate_hz
    tv = float(np.abs(np.diff(u, axis=0)).sum()) / duration
    x = u - u.mean(axis=0)
    p = np.abs(np.fft.rfft(x, axis=0)) ** 2
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    total = float(p[1:].sum())
    hf = float(p[f >= rate_hz / 4].sum())
    return {"tv_per_s": tv, "hf_share": hf / total if total > 0 else 0.0}


def block_means(u: np.ndarray, factor: int) -> np.ndarray:
    """Means over consecutive blocks of ``factor`` samples (a fast run seen at the slow rate)."""
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    n = (u.shape[0] // factor) * factor
    return u[:n].reshape(-1, factor, u.shape[1]).mean(axis=1)


def chatter_check(u_slow: np.ndarray, rate_hz: float, u_fast: np.ndarray, fast_rate_hz: float,
                  slow_ok: bool = True, fast_ok: bool = True) -> dict[str, Any]:
    """Does the run at ``rate_hz`` chatter compared with the faster reference run?

    The reference's voltages are averaged over each slow period (:func:`block_means`), so
    both are compared at the slow rate. Chatter = TV per second above
    :data:`CHATTER_TV_RATIO` times the reference's, or a divergence that the reference run
    does not have. The high-frequency share (power above rate/4) of both is reported.
    """
    factor = max(1, int(round(fast_rate_hz / rate_hz)))
    slow = chatter_metrics(u_slow, rate_hz)
    fast = chatter_metrics(block_means(u_fast, factor), rate_hz)
    ratio = slow["tv_per_s"] / fast["tv_per_s"] if fast["tv_per_s"] > 0 else (
        math.inf if slow["tv_per_s"] > 0 else 1.0)
    chatter = ratio > CHATTER_TV_RATIO or (fast_ok and not slow_ok)
    return {"rate_hz": rate_hz, "reference_rate_hz": fast_rate_hz, "tv_per_s": slow["tv_per_s"],
            "reference_tv_per_s": fast["tv_per_s"], "tv_ratio": ratio, "ratio_limit": CHATTER_TV_RATIO,
            "hf_share": slow["hf_share"], "reference_hf_share": fast["hf_share"],
            "diverged": not slow_ok, "reference_diverged": not fast_ok, "ok": not chatter}
