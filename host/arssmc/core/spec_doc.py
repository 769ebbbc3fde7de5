"""The spec reference (``docs/spec.md``), generated from the validation itself.

``arssmc.core.spec.parse_spec(doc, record=...)`` notes every field it reads with its type,
constraint and default (:class:`arssmc.core.spec.FieldInfo`). This module parses the shipped
profiles and one document that fills every optional table, merges what was read, and renders
a Markdown table per section with the descriptions below. A field the validation reads but
this module does not describe, or a description of a field no longer read, is an error, so
the reference cannot drift from the code (``tests/test_spec_doc.py`` also checks that
``docs/spec.md`` is the current rendering).

    python -m arssmc.core.spec_doc > docs/spec.md
"""

from __future__ import annotations

import copy
import re
import sys
import tomllib
from importlib import resources
from typing import Any

from .spec import FieldInfo, parse_spec

DESCRIPTIONS: dict[str, str] = {
    "meta.name": "Spec name: in banners, the HELLO frame, output file names.",
    "meta.description": "Free text.",
    "robot.mass_kg": "Robot mass M.",
    "robot.inertia_kgm2": "Yaw moment of inertia I.",
    "robot.wheel_radius_m": "Wheel radius R.",
    "robot.half_length_m": "Half the wheelbase, a.",
    "robot.half_width_m": "Half the track, b (L = a + b).",
    "robot.friction_x": "Viscous friction β_x, N·s/m.",
    "robot.friction_y": "Viscous friction β_y, N·s/m.",
    "robot.friction_z": "Viscous yaw friction β_z, N·m·s/rad.",
    "motor.alpha_n_per_v": "Wheel force per volt α (give α and β, or the four motor constants).",
    "motor.beta_kg_per_s": "Back-EMF wheel force per m/s of rim speed β.",
    "motor.torque_const_nm_per_a": "Motor torque constant k_t (α = k_t/(R R_a)).",
    "motor.back_emf_v_s_per_rad": "Back-EMF constant k_e (β = k_t k_e n/(R² R_a)).",
    "motor.gear_ratio": "Gear ratio n.",
    "motor.armature_ohm": "Armature resistance R_a.",
    "motor.source": "Where the motor figures come from (free text).",
    "supply.voltage_v": "Motor supply voltage; the PWM duty is |u|/V.",
    "supply.saturate": "Clip the applied voltage to ±voltage_v (as a real driver does).",
    "controller.kind": "The controller the firmware runs.",
    "controller.rate_hz": "Control rate.",
    "controller.plant_rate_hz": "Plant integration rate in the model, a whole multiple of rate_hz "
                                "(default 4 × rate_hz).",
    "controller.feedback": "`pose`: the board estimates the velocity from the pose; "
                           "`pose_velocity`: the host sends the measured velocity too.",
    "controller.anti_windup": "`freeze`: adaptation and the surface integral hold while the "
                              "output saturates; `none`: the paper's law unchanged.",
    "controller.estimator_cutoff_hz": "Pose-only feedback: the velocity low-pass cutoff, < rate_hz/2.",
    "controller.failsafe_periods": "Periods without a valid pose before the fail-safe stops the motors.",
    "controller.cpu_budget_fraction": "Share of a period the timing verdict allows the firmware.",
    "controller.pose_gate": "Refuse a pose farther from the last one than the robot can move in "
                            "the elapsed periods (top speed from the motors, plus a margin); "
                            "refusals count as rejected and a run of them trips the fail-safe.",
    "controller.soft_start_s": "After a re-arm (a START after a stop or trip) the output limit "
                               "ramps from 0 to the supply over this time.",
    "controller.<kind>.kp": "Proportional gain of the surface, per axis (x, y, φ).",
    "controller.<kind>.ki": "Integral gain of the surface, per axis.",
    "controller.<kind>.kd": "Derivative gain of the surface, per axis.",
    "controller.arssmc.kappa": "Second-order surface gain κ.",
    "controller.arssmc.rho": "Adaptation rate of λ̂.",
    "controller.<kind>.gamma": "Adaptation rate of μ̂.",
    "controller.<kind>.delta": "Boundary-layer width δ of sat(·/δ).",
    "controller.arssmc.lambda0": "Initial λ̂.",
    "controller.<kind>.mu0": "Initial μ̂.",
    "controller.arssmc.lambda_max": "Cap on λ̂ (inf: none).",
    "controller.<kind>.mu_max": "Cap on μ̂ (inf: none).",
    "controller.arsmc.lam": "Fixed linear switching gain.",
    "controller.arssmc.lambda_min": "Projection floor of λ̂ (the Heun step alone lets it drift "
                                    "below λ0).",
    "controller.arssmc.sigma_max": "Projection bound of |σ|, the integral of the surface "
                                   "(back-calculation keeps k_i z − κσ); inf: none.",
    "controller.<kind>.error_max": "Clip of the error the surface sees, so a large error asks "
                                   "for a bounded approach (ARSSMC, ARSMC); inf: none.",
    "controller.<kind>.integral_max": "Projection bound of |z|, the integral of the error "
                                      "(ARSMC, PID); inf: none.",
    "controller.pid.integral_error_max": "Clip of the error the PID's integral integrates; inf: none.",
    "controller.<kind>.leakage": "σ-modification rate of the adaptive estimates, 1/s (0: the "
                                 "paper's law).",
    "controller.<kind>.overrides.<trajectory>.*": "Any gain of the table above, for one trajectory "
                                                  "(e.g. `[controller.arssmc.overrides.II]`).",
    "sensor.position_noise_m": "Standard deviation of the measured x and y.",
    "sensor.angle_noise_rad": "Standard deviation of the measured φ.",
    "sensor.position_quantum_m": "Quantisation step of x and y (0: none).",
    "sensor.angle_quantum_rad": "Quantisation step of φ (0: none).",
    "sensor.latency_periods": "Control periods between measuring and sending a pose.",
    "sensor.seed": "Seed of the noise generator.",
    "experiment.trajectory": "`I`, `II` or a trajectory file (TOML or CSV waypoints or samples: docs/trajectories.md).",
    "experiment.duration_s": "Run length (default: the trajectory's).",
    "experiment.disturbance.kind": "`paper`: the paper's F_ex and ξ windows; `none`; `custom`: "
                                   "what this table declares.",
    "experiment.disturbance.f_ex_n": "External force F_ex.",
    "experiment.disturbance.f_ex_start_s": "F_ex acts for start < t ≤ end.",
    "experiment.disturbance.f_ex_end_s": "End of the F_ex window.",
    "experiment.disturbance.f_ex_angle_rad": "Direction ψ_ex of F_ex.",
    "experiment.disturbance.f_ex_lever_m": "Lever h of F_ex.",
    "experiment.disturbance.xi[].axis": "ξ term: 0 x, 1 y, 2 φ (an acceleration).",
    "experiment.disturbance.xi[].shape": "`step` or `sine`.",
    "experiment.disturbance.xi[].amplitude": "Amplitude (m/s² or rad/s²).",
    "experiment.disturbance.xi[].omega_radps": "Angular frequency of a sine.",
    "experiment.disturbance.xi[].start_s": "Active for start < t ≤ end.",
    "experiment.disturbance.xi[].end_s": "End of the window (inf: to the end).",
    "experiment.divergence_error_m": "|e| beyond this ends a run as diverged.",
    "experiment.divergence_voltage_v": "|u| beyond this ends a run as diverged.",
    "board.name": "Target board.",
    "board.baud": "Serial line rate.",
    "board.pwm_frequency_hz": "PWM frequency asked of the timers (the nearest the prescalers give).",
    "board.telemetry_diag_every": "Send a DIAG frame every N periods (0: never).",
    "board.wheels[].pwm": "PWM pin of the wheel's driver (four entries, wheels 1 to 4).",
    "board.wheels[].dir": "Direction pin(s) of the wheel's driver.",
    "robustness.mass_kg": "Plant mass in a robustness study (the controller keeps the nominal "
                          "robot). A distribution: a spread s (uniform 1 ± s), `{spread = s, shape = "
                          "\"normal\"}`, `{min = a, max = b}` (absolute) or a list of values.",
    "robustness.inertia_kgm2": "Plant inertia (a distribution, as above).",
    "robustness.friction": "Plant friction β_x, β_y, β_z, each drawn apart.",
    "robustness.alpha_n_per_v": "Plant motor force per volt α.",
    "robustness.beta_kg_per_s": "Plant back-EMF coefficient β.",
    "robustness.wheel_radius_m": "Plant wheel radius.",
    "robustness.supply_voltage_v": "Supply voltage.",
    "robustness.sensor_noise": "Factor on the spec's sensor noise deviations.",
    "robustness.latency_periods": "Sensor latency in whole periods (default: the spec's).",
    "robustness.output_delay_periods": "Periods until new voltages act.",
    "robustness.disturbances": "Scenarios a sample draws from: `spec`, `none`.",
    "robustness.f_ex_n": "Factor on the external force.",
    "robustness.failure_error_m": "A run fails when a tracking error exceeds this (m; rad for φ).",
}

# Defaults that depend on other fields, said in words.
DEFAULT_TEXT: dict[str, str] = {
    "controller.plant_rate_hz": "4 × rate_hz",
    "controller.<kind>.overrides.<trajectory>.*": "the table's value",
    **{f"motor.{k}": "one form required" for k in (
        "alpha_n_per_v", "beta_kg_per_s", "torque_const_nm_per_a", "back_emf_v_s_per_rad",
        "gear_ratio", "armature_ohm")},
}

_SECTIONS = ("meta", "robot", "motor", "supply", "controller", "sensor", "experiment", "board",
             "robustness")


def generic_path(path: str) -> str:
    """``board.wheels[2].pwm`` -> ``board.wheels[].pwm``; per-kind gains -> ``<kind>``."""
    path = re.sub(r"\[\d+\]", "[]", path)
    m = re.match(r"controller\.(arssmc|arsmc|pid)\.overrides\.[^.]+\.(.+)$", path)
    if m:
        return "controller.<kind>.overrides.<trajectory>.*"
    m = re.match(r"controller\.(arssmc|arsmc|pid)\.(.+)$", path)
    if m and f"controller.{m.group(1)}.{m.group(2)}" not in DESCRIPTIONS:
        return f"controller.<kind>.{m.group(2)}"
    return path


def _example_documents() -> list[dict[str, Any]]:
    """The shipped profiles, and variants that fill every optional table."""
    docs = []
    for entry in sorted(resources.files("arssmc").joinpath("profiles").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            docs.append(tomllib.loads(entry.read_text()))
    full = copy.deepcopy(docs[0])
    full["robustness"] = {"mass_kg": 0.2}
    full.setdefault("experiment", {}).setdefault("disturbance", {})
    full["experiment"]["disturbance"]["xi"] = [{"axis": 0, "shape": "sine", "amplitude": 0.5,
                                                "omega_radps": 2.0, "start_s": 1.0, "end_s": 2.0}]
    for kind, gains in full["controller"].items():
        if isinstance(gains, dict) and kind in ("arssmc", "arsmc", "pid"):
            gains["overrides"] = {"II": {"kp": gains["kp"]}}
    direct = copy.deepcopy(full)
    direct["motor"] = {"alpha_n_per_v": 1.0, "beta_kg_per_s": 1.0}
    return [*docs, full, direct]


def collect_fields() -> dict[str, list[FieldInfo]]:
    """Every field the validation reads, by generic path (one FieldInfo per concrete use)."""
    out: dict[str, list[FieldInfo]] = {}
    for doc in _example_documents():
        record: dict[str, FieldInfo] = {}
        parse_spec(doc, record=record)
        for path, info in record.items():
            out.setdefault(generic_path(path), []).append(info)
    return out


def _default_text(path: str, infos: list[FieldInfo]) -> str:
    if path in DEFAULT_TEXT:
        return DEFAULT_TEXT[path]
    if any(i.required for i in infos):
        return "required"
    values = {repr(i.default) for i in infos}
    if len(values) != 1 or infos[0].default is None:
        return "computed"
    d = infos[0].default
    if isinstance(d, tuple) and len(set(d)) == 1:
        d = d[0]
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, tuple) and all(isinstance(x, str) for x in d):
        return "`" + repr(list(d)).replace("'", '"') + "`"
    if isinstance(d, str):
        return d if " " in d or d == "nominal" else f'`"{d}"`'
    return f"`{d:g}`" if isinstance(d, float) else f"`{d}`"


def render() -> str:
    """docs/spec.md. Raises ValueError naming fields read but undescribed, or described but unread."""
    fields = collect_fields()
    missing = sorted(set(fields) - set(DESCRIPTIONS))
    stale = sorted(set(DESCRIPTIONS) - set(fields))
    if missing or stale:
        raise ValueError(f"spec_doc.DESCRIPTIONS out of date: undescribed {missing}, unread {stale}")
    lines = ["# Spec reference", "",
             "A spec is a TOML file; `arssmc.core.spec.load_spec` validates it and every error names the",
             "dotted field and what was expected. Per-axis gains are a number (all three axes) or a",
             "list `[x, y, phi]`. This page is generated from the validation code",
             "(`python -m arssmc.core.spec_doc > docs/spec.md`); a test keeps it current.", ""]
    for section in _SECTIONS:
        rows = sorted(p for p in fields if p.split(".")[0] == section)
        lines += [f"## [{section}]", "", "| field | type | constraint | default | meaning |",
                  "| --- | --- | --- | --- | --- |"]
        for path in rows:
            infos = fields[path]
            kinds = sorted({i.kind for i in infos})
            constraint = "; ".join(sorted({i.constraint for i in infos if i.constraint}))
            cells = [f"`{path}`", "/".join(kinds), constraint, _default_text(path, infos),
                     DESCRIPTIONS[path]]
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
