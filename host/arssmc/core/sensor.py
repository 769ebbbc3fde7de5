"""Pose sensor model (``spec.sensor``): Gaussian noise, quantisation, latency.

``PoseSensor(sensor, feedback).measure(t, true_state) -> (pose3, vel3 | None)``, called once
per control sample, in order:

1. noise: ``x + n_x``, ``y + n_y`` with ``n ~ N(0, position_noise_m^2)``, ``phi + n_phi`` with
   ``n_phi ~ N(0, angle_noise_rad^2)``, drawn from ``numpy.random.default_rng(sensor.seed)``
   (standard normals in blocks, axis order x, y, phi; no draws when both deviations are 0);
2. quantisation: ``q * floor(v / q + 1/2)`` with ``position_quantum_m`` / ``angle_quantum_rad``
   (0 = none);
3. the heading reduced to [-pi, pi] (:func:`arssmc.core.heading.wrap_pi`), so a run may turn
   any number of times; what subtracts headings takes the difference modulo 2 pi;
4. latency: a FIFO of ``latency_periods`` control periods; the sample taken ``latency_periods``
   calls ago is returned (the first sample is repeated until the FIFO has filled).

With ``feedback == "pose_velocity"`` the world velocity ``(xd, yd, phid)`` is returned too, true
(no noise, no quantisation) but delayed with the pose; with ``"pose"`` it is ``None`` (the
controller side runs :class:`arssmc.core.estimator.VelocityEstimator`).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .heading import wrap_pi
from .spec import Sensor

_BLOCK = 1024


class PoseSensor:
    def __init__(self, sensor: Sensor, feedback: str = "pose_velocity"):
        if feedback not in ("pose", "pose_velocity"):
            raise ValueError(f"feedback: expected 'pose' or 'pose_velocity', got {feedback!r}")
        self.sensor = sensor
        self.feedback = feedback
        self._sd = (float(sensor.position_noise_m), float(sensor.position_noise_m),
                    float(sensor.angle_noise_rad))
        self._noisy = any(s > 0 for s in self._sd)
        self._q = (float(sensor.position_quantum_m), float(sensor.position_quantum_m),
                   float(sensor.angle_quantum_rad))
        self._quant = any(q > 0 for q in self._q)
        self._lat = int(sensor.latency_periods)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.sensor.seed)
        self._block: list = []
        self._i = 0
        self._fifo: deque = deque()

    def _noise(self) -> tuple[float, float, float]:
        if self._i >= len(self._block):
            self._block = self._rng.standard_normal((_BLOCK, 3)).tolist()
            self._i = 0
        n = self._block[self._i]
        self._i += 1
        sd = self._sd
        return (n[0] * sd[0], n[1] * sd[1], n[2] * sd[2])

    def measure(self, t: float, true_state):
        """``(pose3, vel3 or None)`` of the true state ``(x, y, phi, xd, yd, phid)`` at ``t``."""
        x, y, phi = float(true_state[0]), float(true_state[1]), float(true_state[2])
        if self._noisy:
            nx, ny, np_ = self._noise()
            x, y, phi = x + nx, y + ny, phi + np_
        if self._quant:
            q = self._q
            x = q[0] * math.floor(x / q[0] + 0.5) if q[0] > 0 else x
            y = q[1] * math.floor(y / q[1] + 0.5) if q[1] > 0 else y
            phi = q[2] * math.floor(phi / q[2] + 0.5) if q[2] > 0 else phi
        pose = (x, y, wrap_pi(phi))
        vel = ((float(true_state[3]), float(true_state[4]), float(true_state[5]))
               if self.feedback == "pose_velocity" else None)
        if self._lat == 0:
            return pose, vel
        fifo = self._fifo
        if not fifo:
            for _ in range(self._lat):
                fifo.append((pose, vel))
        fifo.append((pose, vel))
        return fifo.popleft()
