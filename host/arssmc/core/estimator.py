"""On-board velocity estimator for pose-only feedback (the firmware implements the same).

Per axis j, a first-order low-passed backward difference of the measured pose::

    v_k = a v_{k-1} + b (p_k - p_{k-1}),   a = exp(-2 pi f_c h),   b = (1 - a) / h

(``f_c`` = ``controller.estimator_cutoff_hz``, ``h`` = control period), i.e.
``v_k = a v_{k-1} + (1 - a) (p_k - p_{k-1}) / h``; ``v_0 = 0`` at the first sample (which only
stores ``p_0``). ``a`` and ``b`` are computed in float64; in float32 mode they are rounded once
to float32, the pose is rounded to float32 and every result is a float32, evaluated in the
order written: ``a * v + b * (p - p_prev)``. The heading's difference ``p - p_prev`` is taken
modulo 2 pi (:mod:`arssmc.core.heading`: ``wrap_pi``, ``wrap32`` in float32).

A sample without a pose (:meth:`VelocityEstimator.hold`: dropped on the link, or refused)
keeps ``v`` and moves the stored pose on by it, ``p_prev <- h v + p_prev`` (float32: the product
rounded, then the sum), so the next difference is taken from that prediction (the firmware's
``ctl_hold``).
"""

from __future__ import annotations

import math

import numpy as np

from .heading import wrap32, wrap_pi


class VelocityEstimator:
    """``update(pose3) -> vel3`` once per control sample; ``reset()`` restarts at ``v = 0``."""

    def __init__(self, cutoff_hz: float, period_s: float, dtype=np.float64):
        if not cutoff_hz > 0 or not period_s > 0:
            raise ValueError(f"cutoff_hz and period_s must be > 0, got {cutoff_hz!r}, {period_s!r}")
        self.cutoff_hz = float(cutoff_hz)
        self.period_s = float(period_s)
        a = math.exp(-2.0 * math.pi * self.cutoff_hz * self.period_s)
        b = (1.0 - a) / self.period_s
        self.constants = {"a": a, "b": b}
        f32 = dtype in (np.float32, "float32") or (isinstance(dtype, np.dtype) and dtype == np.float32)
        self._cast = np.float32 if f32 else float
        self.dtype = np.float32 if f32 else np.float64
        self._wrap = wrap32 if f32 else wrap_pi
        self._a = self._cast(a)
        self._b = self._cast(b)
        self._h = self._cast(self.period_s)
        self.reset()

    def reset(self) -> None:
        z = self._cast(0.0)
        self._v = (z, z, z)
        self._p: tuple | None = None

    def update(self, pose) -> tuple:
        c = self._cast
        p = (c(pose[0]), c(pose[1]), c(pose[2]))
        if self._p is None:
            self._p = p
            return self._v
        a, b = self._a, self._b
        q, v = self._p, self._v
        self._v = (a * v[0] + b * (p[0] - q[0]), a * v[1] + b * (p[1] - q[1]),
                   a * v[2] + b * self._wrap(p[2] - q[2]))
        self._p = p
        return self._v

    def hold(self) -> tuple:
        """A sample without a pose: ``v`` kept, the stored pose predicted one period on by it
        (nothing before the first pose)."""
        if self._p is not None:
            h, q, v = self._h, self._p, self._v
            self._p = (h * v[0] + q[0], h * v[1] + q[1], h * v[2] + q[2])
        return self._v
