"""Performance measures of one closed-loop run (the paper's Tables 2/3 and 5/6).

``compute_metrics(run, supply_voltage_v=...) -> Metrics``. ``run`` is anything with the
attributes of :class:`arssmc.core.sim.RunResult` that are used here: ``t`` (N,), ``pose`` (N, 3),
``ref`` (N, 3), ``u_cmd`` (N, 4), ``u`` (N, 4), ``lam`` / ``mu`` (N, 3), ``rate_hz`` and
``status`` (``state``, ``time_s``).

Definitions (left-rectangle rule over the control samples, ``h = 1 / rate_hz``; sample k
stands for the interval ``[t_k, t_k + h)``, which is exactly what the zero-order hold applies):

- tracking error ``e_k = ref_k - pose_k`` per axis (x, y, phi); phi is not wrapped, as the
  controllers do not wrap it either;
- ``ISE = sum_k e_k^2 h``, ``IAE = sum_k |e_k| h``, ``ITAE = sum_k t_k |e_k| h``,
  ``max_abs_error = max_k |e_k|``;
- control energy per wheel ``sum_k u_k^2 h`` of the applied voltage, in V^2 s (the paper's
  Tables 3/6 print "Nm"; the integral of a squared voltage is V^2 s);
- total variation per wheel ``sum_k |u_{k+1} - u_k|`` of the applied voltage, in V (the
  paper's "total variance");
- ``max_abs_u_v`` per wheel, of the applied voltage;
- ``lambda_final``, ``mu_final``, ``mu_max``: the last and the largest *measured* value per
  axis; NaN samples (a board run's periods without a DIAG frame) are not measured, and a run
  with none gives NaN (``null`` in the run document); ``integral_final`` and
  ``integral_max_abs``: the same, last and largest magnitude, of the law's integral state
  (``run.integral``: ARSSMC sigma, ARSMC and PID z; NaN when the run has none);
- ``saturated_fraction``: share of the samples in which any wheel's commanded voltage
  exceeds the supply voltage (``|u_cmd_i| > supply_voltage_v``).

The integrals cover ``[0, t_end)``: ``t_end`` is ``duration_s`` for a complete run, the
divergence time ``status.time_s`` for a diverged one. A sample recorded at ``t_end`` itself
(the simulator records ``N + 1`` samples ``t_k = k h``, ``k = 0..N``, the last one with no
interval after it, and stops a diverged run at the sample that crossed a bound) enters the
peaks and the total variation but not the integrals, so a constant error ``e`` over a run of
duration ``T`` gives exactly ``ISE = e^2 T``. Nothing past the divergence time or past the
first non-finite sample is measured. ``Metrics.samples`` and ``Metrics.covered_s`` say what
the integrals cover; the run's status says why it stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

AXES = ("x", "y", "phi")


@dataclass(frozen=True)
class Metrics:
    """Measures of one run; 3-tuples in axis order (x, y, phi), 4-tuples in wheel order 1..4."""

    ise: Vec3
    iae: Vec3
    itae: Vec3
    max_abs_error: Vec3
    energy_v2s: Vec4
    tv_v: Vec4
    max_abs_u_v: Vec4
    saturated_fraction: float  # nan when no supply voltage was given
    lambda_final: Vec3
    mu_final: Vec3
    mu_max: Vec3  # largest mu-hat reached (not the spec's cap)
    samples: int  # control samples in the integrals
    covered_s: float  # samples * h: the span [0, t_end) the integrals cover
    integral_final: Vec3 = (math.nan, math.nan, math.nan)  # last measured integral state
    integral_max_abs: Vec3 = (math.nan, math.nan, math.nan)  # largest measured |integral state|


def covered_samples(run: Any) -> int:
    """How many leading samples of ``run`` are measured (peaks, TV, plots): up to and
    including the divergence time, never past the first non-finite sample."""
    t = np.asarray(run.t, dtype=np.float64)
    n = len(t)
    status = getattr(run, "status", None)
    time_s = getattr(status, "time_s", None)
    if getattr(status, "state", "ok") != "ok" and time_s is not None and math.isfinite(time_s):
        h = 1.0 / float(run.rate_hz)
        n = int(np.searchsorted(t, float(time_s) + 0.5 * h, side="right"))
    # never past the first non-finite sample of the signals the metrics integrate
    rows = np.concatenate([_arr(run.pose, 3)[:n], _arr(run.ref, 3)[:n], _arr(run.u, 4)[:n]], axis=1)
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        n = int(np.argmax(bad))
    return n


def tracking_error(run: Any) -> np.ndarray:
    """``ref - pose`` for every sample, shape (N, 3)."""
    return _arr(run.ref, 3) - _arr(run.pose, 3)


def error_norm(run: Any) -> np.ndarray:
    """Euclidean norm of the tracking error (x, y, phi) at every sample, shape (N,).

    The paper's "tracking error norm" (Figs. 12, 25, 26) mixes metres and radians the same
    way. Entries past :func:`covered_samples` are whatever the run holds there.
    """
    return np.sqrt(np.sum(tracking_error(run) ** 2, axis=1))


def compute_metrics(run: Any, supply_voltage_v: float | None = None) -> Metrics:
    """Measure ``run``; ``supply_voltage_v`` is the saturation limit (None: fraction is nan)."""
    h = 1.0 / float(run.rate_hz)
    n = covered_samples(run)
    ni = integral_samples(run, n)
    t = np.asarray(run.t, dtype=np.float64)[:n]
    e = tracking_error(run)[:n]
    u = _arr(run.u, 4)[:n]
    u_cmd = _arr(run.u_cmd, 4)[:n]
    abs_e = np.abs(e)
    if supply_voltage_v is None or n == 0:
        sat = math.nan
    else:
        over = ~(np.abs(u_cmd) <= float(supply_voltage_v))  # nan counts as saturated
        sat = float(np.count_nonzero(over.any(axis=1))) / n
    lam = _arr(run.lam, 3)[:n]
    mu = _arr(run.mu, 3)[:n]
    raw = getattr(run, "integral", None)
    z = _arr(raw, 3)[:n] if raw is not None else np.full((n, 3), np.nan)
    ei, ti, ui = abs_e[:ni], t[:ni], u[:ni]
    return Metrics(
        ise=_vec3(np.sum(ei**2, axis=0) * h),
        iae=_vec3(np.sum(ei, axis=0) * h),
        itae=_vec3(np.sum(ti[:, None] * ei, axis=0) * h),
        max_abs_error=_vec3(_max0(abs_e)),
        energy_v2s=_vec4(np.sum(ui**2, axis=0) * h),
        tv_v=_vec4(np.sum(np.abs(np.diff(u, axis=0)), axis=0)),
        max_abs_u_v=_vec4(_max0(np.abs(u))),
        saturated_fraction=sat,
        lambda_final=_vec3(_last_measured(lam)),
        mu_final=_vec3(_last_measured(mu)),
        mu_max=_vec3(_max_measured(mu)),
        samples=ni,
        covered_s=ni * h,
        integral_final=_vec3(_last_measured(z)),
        integral_max_abs=_vec3(_max_measured(np.abs(z))),
    )


def integral_samples(run: Any, n: int | None = None) -> int:
    """How many leading samples enter the integrals: those with ``t_k < t_end`` (module docstring)."""
    if n is None:
        n = covered_samples(run)
    if n == 0:
        return 0
    h = 1.0 / float(run.rate_hz)
    status = getattr(run, "status", None)
    t_end = float(run.duration_s)
    time_s = getattr(status, "time_s", None)
    if getattr(status, "state", "ok") != "ok" and time_s is not None and math.isfinite(time_s):
        t_end = min(t_end, float(time_s))
    last = float(np.asarray(run.t, dtype=np.float64)[n - 1])
    return n - 1 if last > t_end - 0.5 * h else n


# ---------------------------------------------------------------------------- helpers
def _arr(a: Any, cols: int) -> np.ndarray:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != cols:
        raise ValueError(f"expected an (N, {cols}) array, got shape {x.shape}")
    return x


def _max0(x: np.ndarray) -> np.ndarray:
    return np.max(x, axis=0) if len(x) else np.full(x.shape[1], np.nan)


def _last_measured(x: np.ndarray) -> np.ndarray:
    """Per column, the last finite value (NaN where a board sent none: not measured)."""
    out = np.full(x.shape[1], np.nan)
    for j in range(x.shape[1]):
        ok = np.flatnonzero(np.isfinite(x[:, j]))
        if ok.size:
            out[j] = x[ok[-1], j]
    return out


def _max_measured(x: np.ndarray) -> np.ndarray:
    """Per column, the largest finite value (NaN when there is none)."""
    out = np.full(x.shape[1], np.nan)
    for j in range(x.shape[1]):
        col = x[:, j][np.isfinite(x[:, j])]
        if col.size:
            out[j] = col.max()
    return out


def _tup(x: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in x)


def _vec3(x: np.ndarray) -> tuple[float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]))


def _vec4(x: np.ndarray) -> tuple[float, float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
