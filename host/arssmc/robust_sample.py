"""Draw the robots and conditions of a robustness study (:class:`arssmc.core.spec.Robustness`).

Sample ``i`` of a study with seed ``K`` draws from its own generator,
``numpy.random.default_rng(SeedSequence(K, spawn_key=(i,)))`` (the ``i``-th child of
``SeedSequence(K).spawn``), so a sample is the same whichever worker draws it, in whatever
order. What one sample holds (:class:`Conditions`):

- the plant's robot: mass, inertia, friction x/y/z, motor constants alpha and beta, wheel
  radius each drawn from its distribution; with the wheel radius scaled by ``f_R`` the
  rim force per volt becomes ``alpha / f_R`` and the back-EMF force ``beta / f_R^2`` (the
  motor's shaft constants held); a supply of ``V`` instead of the spec's ``V0`` scales the
  force per commanded volt by ``V / V0`` (the board's PWM duty is computed for ``V0``), so it
  multiplies alpha too. The controller keeps the spec's robot and supply.
- the sensor: a factor on the spec's noise deviations and the sample's own noise seed (the
  stream of :class:`arssmc.core.sensor.PoseSensor` with that seed), the latency in periods;
- the output delay in periods (board-like actuation, :func:`arssmc.tune_eval.prepare`);
- the disturbance scenario (``"spec"`` or ``"none"``) and a factor on the external force.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .core.spec import Distribution, Robot, Robustness, Spec

CONDITION_COLUMNS = ("mass_kg", "inertia_kgm2", "friction_x", "friction_y", "friction_z",
                     "alpha_n_per_v", "beta_kg_per_s", "wheel_radius_m", "supply_voltage_v",
                     "noise_factor", "noise_seed", "latency_periods", "output_delay_periods",
                     "disturbance", "f_ex_factor")


@dataclass(frozen=True)
class Conditions:
    """One sample's robot and conditions (module docstring); ``robot`` is the plant's, with the
    supply's factor folded into ``alpha_n_per_v``."""

    index: int
    robot: Robot
    wheel_radius_m: float
    supply_voltage_v: float
    motor_alpha_n_per_v: float  # the drawn alpha before the supply's factor
    noise_factor: float
    noise_seed: int
    latency_periods: int
    output_delay_periods: float
    disturbance: str
    f_ex_factor: float

    def columns(self) -> dict:
        """The flat columns of :data:`CONDITION_COLUMNS`."""
        r = self.robot
        return {"mass_kg": r.mass_kg, "inertia_kgm2": r.inertia_kgm2, "friction_x": r.friction_x,
                "friction_y": r.friction_y, "friction_z": r.friction_z,
                "alpha_n_per_v": self.motor_alpha_n_per_v, "beta_kg_per_s": r.beta_kg_per_s,
                "wheel_radius_m": self.wheel_radius_m, "supply_voltage_v": self.supply_voltage_v,
                "noise_factor": self.noise_factor, "noise_seed": self.noise_seed,
                "latency_periods": self.latency_periods,
                "output_delay_periods": self.output_delay_periods, "disturbance": self.disturbance,
                "f_ex_factor": self.f_ex_factor}


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of sample ``index`` of a study seeded ``seed`` (module docstring)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))


def draw_value(d: Distribution, nominal: float, rng: np.random.Generator) -> float:
    """One draw of ``d`` around ``nominal`` (a relative distribution multiplies it)."""
    if d.shape == "uniform":
        return nominal * (1.0 + d.spread * rng.uniform(-1.0, 1.0)) if d.spread else nominal
    if d.shape == "normal":
        z = rng.standard_normal()
        while abs(z) > 3.0:
            z = rng.standard_normal()
        return nominal * (1.0 + d.spread * z)
    if d.shape == "range":
        return float(rng.uniform(d.low, d.high)) if d.high > d.low else d.low
    return float(d.values[int(rng.integers(len(d.values)))]) if len(d.values) > 1 else d.values[0]


def draw(spec: Spec, rob: Robustness, seed: int, index: int) -> Conditions:
    """Sample ``index`` of the study (see the module docstring); the same arguments always
    give the same :class:`Conditions`."""
    rng = sample_rng(seed, index)
    r = spec.robot
    mass = draw_value(rob.mass_kg, r.mass_kg, rng)
    inertia = draw_value(rob.inertia_kgm2, r.inertia_kgm2, rng)
    fx = draw_value(rob.friction, r.friction_x, rng)
    fy = draw_value(rob.friction, r.friction_y, rng)
    fz = draw_value(rob.friction, r.friction_z, rng)
    alpha = draw_value(rob.alpha_n_per_v, r.alpha_n_per_v, rng)
    beta = draw_value(rob.beta_kg_per_s, r.beta_kg_per_s, rng)
    radius = draw_value(rob.wheel_radius_m, r.wheel_radius_m, rng)
    supply = draw_value(rob.supply_voltage_v, spec.supply.voltage_v, rng)
    noise = draw_value(rob.sensor_noise, 1.0, rng)
    noise_seed = int(rng.integers(2**31 - 1))
    latency = int(round(draw_value(rob.latency_periods, 1.0, rng)))
    delay = draw_value(rob.output_delay_periods, 1.0, rng)
    dist = rob.disturbances[int(rng.integers(len(rob.disturbances)))] if len(rob.disturbances) > 1 \
        else rob.disturbances[0]
    fex = draw_value(rob.f_ex_n, 1.0, rng)
    f_r = radius / r.wheel_radius_m
    f_v = supply / spec.supply.voltage_v
    plant = dataclasses.replace(r, mass_kg=mass, inertia_kgm2=inertia, friction_x=fx, friction_y=fy,
                                friction_z=fz, wheel_radius_m=radius,
                                alpha_n_per_v=alpha / f_r * f_v, beta_kg_per_s=beta / (f_r * f_r))
    for name, v in (("mass_kg", mass), ("inertia_kgm2", inertia), ("wheel_radius_m", radius),
                    ("alpha_n_per_v", alpha), ("beta_kg_per_s", beta), ("supply_voltage_v", supply)):
        if not (v > 0 and math.isfinite(v)):  # parse_robustness refuses such distributions
            raise ValueError(f"robustness.{name}: sample {index} drew {v:g}")
    return Conditions(index, plant, radius, supply, alpha, noise, noise_seed, latency, delay, dist, fex)


def perturbed_robots(robot: Robot, count: int, spread: float, seed: int) -> list[Robot]:
    """``count`` robots whose mass, inertia, friction x/y/z, alpha and beta are each scaled by a
    factor uniform on ``1 +- spread``, drawn in that order from one ``default_rng(seed)``
    (the tuner's Monte-Carlo plants, ``arssmc tune --monte-carlo``)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        f = 1.0 + spread * rng.uniform(-1.0, 1.0, size=7)
        out.append(dataclasses.replace(
            robot, mass_kg=robot.mass_kg * f[0], inertia_kgm2=robot.inertia_kgm2 * f[1],
            friction_x=robot.friction_x * f[2], friction_y=robot.friction_y * f[3],
            friction_z=robot.friction_z * f[4], alpha_n_per_v=robot.alpha_n_per_v * f[5],
            beta_kg_per_s=robot.beta_kg_per_s * f[6]))
    return out
