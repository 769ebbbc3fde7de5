"""Stage two of the generator: ``build_model(spec, controller_kind, trajectory) -> FirmwareModel``.

Everything the templates print is decided here, in Python: gain ratios, the Heun coefficients
folded for the fixed step, the closed-form g+ and drift-model constants, PWM scale, periods in
microseconds and CPU cycles, the estimator coefficients, the compiled reference trajectory
(the table of piecewise polynomials, reftable.py), pins and timers,
baud, fail-safe, the spec's hash and the version numbers. The templates only substitute.

Float constants are computed in float64 with the *same expressions* as the float32 path of the
Python reference controllers (:mod:`arssmc.core.controllers`, :mod:`arssmc.core.estimator`; the float32
path is the firmware's arithmetic, operation for operation) and rounded once to float32
(:func:`arssmc_codegen.literals.c_float`), so the generated control core and the float32
reference start from bit-identical constants (``tests/test_codegen.py`` checks every one).

Reference trajectory on the board (docs/paper.md, float32 hygiene): time is the integer tick
count ``k`` (sample ``k`` at ``t_k = k / rate``, as in :func:`arssmc.core.sim.simulate`), never
a float clock. Every trajectory gives its piecewise polynomials
(:meth:`arssmc.core.trajectory.Trajectory.polynomials`), compiled into one table format and
evaluated by one routine (:mod:`arssmc_codegen.reftable`: an exact 64-bit time index, pieces
in fixed point, each output converted to float32 once).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from arssmc.core.controllers import (SINCOS_C, SINCOS_LIMITS, SINCOS_MAGIC, SINCOS_N_TABLE, SINCOS_NP1,
                                SINCOS_NP2, SINCOS_P1, SINCOS_P2, SINCOS_S, SINCOS_SHORT_C,
                                SINCOS_SHORT_LIMIT, SINCOS_SHORT_S, SINCOS_TINY_LIMIT, SINCOS_TINY_S,
                                SINCOS_TWO_OVER_PI)
from arssmc.core.errors import SpecError
from arssmc.core.shaper import shaper_constants, shaper_limits
from arssmc.core.spec import CONTROLLER_KINDS, Spec, check_control_rate, pose_gate_limits
from arssmc.core.trajectory import Trajectory, load_trajectory

from arssmc.core import resources

from . import __version__ as GENERATOR_VERSION
from .literals import (c_byte_list, c_float, c_float_list, c_hex32, c_string_body, c_uint, c_ulong,
                       comment_safe, f32, f32_bits)
from .pins import F_CPU_HZ, PinPlan, plan_pins
from .reftable import PIECES_PER_CHUNK, RECORD_BYTES, RefTable, compile_table, last_tick_at_or_before  # noqa: F401

RUNTIME_DIR = resources.runtime_dir()
PROTOCOL_TOML = resources.protocol_toml()
RUNTIME_HEADER = RUNTIME_DIR / "include" / "arssmc_rt.h"

HOLD_NONE = 255  # "no second direction pin" in the pin tables
PHASE_IDS = {  # rt_hal_mark_begin/end region ids of the control step
    "step": 1, "decode": 2, "estimator": 3, "reference": 4, "law": 5, "heun": 6, "pwm": 7,
    "telemetry": 8,
}


@dataclass(frozen=True)
class Define:
    """One ``#define NAME TEXT /* doc */`` of config.h; ``value`` is what TEXT means."""

    name: str
    text: str
    doc: str
    value: object  # float (float32-exact), int, or tuple of floats


# Arduino Mega pin -> (port letter, bit), from variants/mega/pins_arduino.h
# (digital_pin_to_port_PGM, digital_pin_to_bit_mask_PGM): for the register-level motor writes.
MEGA_PIN_PORTS: dict[int, tuple[str, int]] = {
    0: ("E", 0), 1: ("E", 1), 2: ("E", 4), 3: ("E", 5), 4: ("G", 5), 5: ("E", 3), 6: ("H", 3),
    7: ("H", 4), 8: ("H", 5), 9: ("H", 6), 10: ("B", 4), 11: ("B", 5), 12: ("B", 6), 13: ("B", 7),
    14: ("J", 1), 15: ("J", 0), 16: ("H", 1), 17: ("H", 0), 18: ("D", 3), 19: ("D", 2),
    20: ("D", 1), 21: ("D", 0), 22: ("A", 0), 23: ("A", 1), 24: ("A", 2), 25: ("A", 3),
    26: ("A", 4), 27: ("A", 5), 28: ("A", 6), 29: ("A", 7), 30: ("C", 7), 31: ("C", 6),
    32: ("C", 5), 33: ("C", 4), 34: ("C", 3), 35: ("C", 2), 36: ("C", 1), 37: ("C", 0),
    38: ("D", 7), 39: ("G", 2), 40: ("G", 1), 41: ("G", 0), 42: ("L", 7), 43: ("L", 6),
    44: ("L", 5), 45: ("L", 4), 46: ("L", 3), 47: ("L", 2), 48: ("L", 1), 49: ("L", 0),
    50: ("B", 3), 51: ("B", 2), 52: ("B", 1), 53: ("B", 0), 54: ("F", 0), 55: ("F", 1),
    56: ("F", 2), 57: ("F", 3), 58: ("F", 4), 59: ("F", 5), 60: ("F", 6), 61: ("F", 7),
    62: ("K", 0), 63: ("K", 1), 64: ("K", 2), 65: ("K", 3), 66: ("K", 4), 67: ("K", 5),
    68: ("K", 6), 69: ("K", 7),
}
IO_SPACE_PORTS = "ABCDEFG"  # PORTA..PORTG are in the I/O space (sbi/cbi, atomic); H..L are not


@dataclass(frozen=True)
class PinWrite:
    """One direction pin as a port bit: ``port`` (``PORTA``), ``mask`` (``0x01u``) and whether
    a read-modify-write of it needs interrupts off (ports H..L are outside the I/O space)."""

    pin: int
    port: str
    mask: str
    atomic: bool
    high_when: str  # C condition on dir_bits: "(dir_bits & 0x01u)" (first pin), "!(...)" (second)


@dataclass(frozen=True)
class WheelPins:
    wheel: int  # 0..3
    number: int  # 1..4 (the paper's wheel numbers)
    pwm_pin: int
    dir_a: int
    dir_b: int  # HOLD_NONE if the driver has one direction pin
    timer: int
    channel: str
    dir_text: str  # "22" or "22, 23" (for documentation)
    # register-level writes on the AVR (main.cpp): the compare register of a phase-correct
    # timer channel, or "" for a timer-0 (fast PWM) wheel, which keeps analogWrite
    ocr: str  # "OCR3B"
    tccra: str  # "TCCR3A"
    com_bit: str  # "COM3B1": the channel drives the pin (non-inverting)
    dir_writes: tuple[PinWrite, ...]  # first: high = reverse; second (if any): its complement


def pin_write(pin: int, wheel: int, complement: bool) -> PinWrite:
    port, bit = MEGA_PIN_PORTS[pin]
    cond = f"dir_bits & 0x{1 << wheel:02x}u"
    return PinWrite(pin=pin, port=f"PORT{port}", mask=f"0x{1 << bit:02x}u",
                    atomic=port not in IO_SPACE_PORTS,
                    high_when=f"(!({cond}))" if complement else f"({cond})")


@dataclass(frozen=True)
class TimerSetup:
    """Register values that make one timer's PWM mode and frequency explicit in setup().

    8-bit phase-correct PWM is WGM = 0b0001 on the 16-bit timers 1, 3, 4, 5 (WGMn1:0 = 01 in
    TCCRnA, WGMn3:2 = 00 in TCCRnB) and WGM2 = 0b001 on timer 2 (WGM21:0 = 01, WGM22 = 0);
    the clock select CSn2:0 sets the prescaler. ``tccrb_keep`` masks the TCCRnB bits kept.
    """

    timer: int
    prescaler: int
    cs_bits: str  # "0x03u"
    tccrb_keep: str  # "0xe0u": bits of TCCRnB left alone (input capture / force compare)
    frequency_hz: str
    wheels: str  # "1, 2"


@dataclass(frozen=True)
class FirmwareModel:
    """Everything the templates need; every field is a final string/number/tuple."""

    # identity and versions
    generator_version: str
    rt_version: int
    protocol_version: int
    spec_name: str  # for comments and markdown (comment_safe)
    spec_name_c: str  # between C double quotes
    spec_file: str
    spec_sha256: str
    spec_sha8: str  # C initializer of the first 8 bytes
    controller_kind: str  # "arssmc" | "arsmc" | "pid"
    controller_macro: str  # "ARSSMC" ...
    controller_kind_id: int  # protocol enum controller_kind
    trajectory_name: str  # comment_safe
    trajectory_name_c: str
    trajectory_kind: str  # "periodic" | "held" (the last pose held after the table's end)
    law_template: str
    reference_template: str
    # link and loop
    rate_hz: int
    period_us: int
    period_cycles: int
    baud: int
    failsafe_periods: int
    diag_every: int
    feedback: str
    anti_windup: str
    shaper: bool  # the reference shaper runs after the reference (ctl_shape)
    axis_suffixes: tuple[str, ...]  # X, Y, PHI: per-axis suffix of config.h's constants, in axis order
    # config.h sections: (title, tuple of Define)
    sections: tuple[tuple[str, tuple[Define, ...]], ...]
    # the reference table: C initializers of the pieces, (chunk, pieces) of its C arrays, and
    # the lines that describe it
    ref_pieces: tuple[str, ...]
    ref_chunks: tuple[tuple[int, int], ...]
    ref_doc: tuple[str, ...]
    ref_phi_zero: bool
    ref_acc_zero: bool
    ref_record_bytes: int
    ref_per_chunk: int
    # pins
    wheels: tuple[WheelPins, ...]
    timers: tuple[TimerSetup, ...]  # configured by setup()
    fixed_timers: tuple[TimerSetup, ...]  # used but left as init() set them (timer 0)
    pwm_frequency_hz: str
    phase_ids: tuple[tuple[str, int], ...]
    manifest_json: str

    def define(self, name: str) -> Define:
        for _title, defs in self.sections:
            for d in defs:
                if d.name == name:
                    return d
        raise KeyError(name)

    @property
    def defines(self) -> dict[str, Define]:
        return {d.name: d for _t, defs in self.sections for d in defs}


# ----------------------------------------------------------------------------- helpers
def runtime_version(header: Path = RUNTIME_HEADER) -> int:
    """``ARSSMC_RT_VERSION`` of the runtime in ``firmware/`` (the version lock)."""
    text = header.read_text(encoding="utf-8")
    m = re.search(r"^#define\s+ARSSMC_RT_VERSION\s+(\d+)\s*$", text, re.MULTILINE)
    if not m:
        raise RuntimeError(f"{header}: no '#define ARSSMC_RT_VERSION <n>' found")
    return int(m.group(1))


def _protocol_info(path: Path = PROTOCOL_TOML) -> tuple[int, dict[str, int]]:
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    kinds = {k.lower(): int(v) for k, v in doc["enums"]["controller_kind"].items()}
    return int(doc["protocol"]["version"]), kinds


def _fd(name: str, x: float, doc: str) -> Define:
    return Define(name, c_float(x), doc, f32(x))


def _bits(name: str, x: float, doc: str) -> Define:
    return Define(name, c_hex32(f32_bits(x)), doc, f32_bits(x))


def _fv(name: str, xs, doc: str) -> Define:
    xs = tuple(float(v) for v in xs)
    return Define(name, c_float_list(xs), doc, tuple(f32(v) for v in xs))


def _ud(name: str, n: int, doc: str, long: bool = False) -> Define:
    return Define(name, c_ulong(n) if long else c_uint(n), doc, int(n))


def _flag(name: str, on: bool, doc: str) -> Define:
    return Define(name, "1" if on else "0", doc, int(on))


def _gate_section(spec: Spec) -> tuple[Define, ...]:
    """The pose gate's limits (arssmc.core.spec.pose_gate_limits): per-period limit + margin as the
    top 16 bits of its float32 (what ctl_input compares), and the parts that widen it."""
    xy_step, xy_margin, phi_step, phi_margin = pose_gate_limits(spec)
    return (
        _ud("CTL_GATE_XY_HI", f32_bits(xy_step + xy_margin) >> 16,
            "pose gate, one period: top 16 bits of the largest x/y jump taken, m"),
        _ud("CTL_GATE_PHI_HI", f32_bits(phi_step + phi_margin) >> 16,
            "pose gate, one period: top 16 bits of the largest phi jump taken, rad"),
        _fd("CTL_GATE_XY_STEP_M", xy_step, "pose gate: x/y allowance per period since the last pose used, m"),
        _fd("CTL_GATE_XY_MARGIN_M", xy_margin, "pose gate: x/y margin, m"),
        _fd("CTL_GATE_PHI_STEP_RAD", phi_step, "pose gate: phi allowance per period, rad"),
        _fd("CTL_GATE_PHI_MARGIN_RAD", phi_margin, "pose gate: phi margin, rad"),
    )


def _shaper_section(spec: Spec, period_s: float) -> tuple[Define, ...]:
    """The reference shaper's flag and, when it is on, its per-axis constants
    (arssmc.core.shaper.shaper_constants, each rounded once to float32)."""
    on = spec.controller.shaper.enabled
    defs = [_flag("CTL_SHAPER", on, "the reference passes through the shaper (controller.shaper.enabled)")]
    if not on:
        return tuple(defs)
    v, a = shaper_limits(spec)
    c = shaper_constants(v, a, period_s)
    defs.append(_fd("CTL_SHP_H2_HALF", c["h2_half"][0], "h^2 / 2, s^2"))
    for i, (suffix, axis) in enumerate(AXES):
        defs += [
            _fd(f"CTL_SHP_VMAX_{suffix}", c["speed_max"][i], f"speed limit V of {axis}"),
            _fd(f"CTL_SHP_AMAX_{suffix}", c["accel_max"][i], f"acceleration limit A of {axis}"),
            _fd(f"CTL_SHP_GAIN_{suffix}", c["gain"][i], f"approach rate K = A / V of {axis}, 1/s"),
            _fd(f"CTL_SHP_AMAX_H_{suffix}", c["accel_h"][i], f"A h of {axis}: velocity tolerance and change a period"),
            _fd(f"CTL_SHP_AMAX_H2_{suffix}", c["accel_h2"][i], f"A h^2 of {axis}: position tolerance"),
        ]
        for name, key in (("VMAX", "speed_max"), ("AMAX", "accel_max"), ("AMAX_H", "accel_h"),
                          ("AMAX_H2", "accel_h2")):
            defs.append(_bits(f"CTL_SHP_{name}_BITS_{suffix}", c[key][i],
                              f"bit pattern of CTL_SHP_{name}_{suffix} (a magnitude bound by an integer compare)"))
    return tuple(defs)


def _shaper_manifest(spec: Spec) -> dict:
    if not spec.controller.shaper.enabled:
        return {"enabled": False}
    v, a = shaper_limits(spec)
    return {"enabled": True, "speed_max": list(v), "accel_max": list(a)}


def resolve_trajectory(spec: Spec, trajectory: str | Path | Trajectory | None) -> Trajectory:
    """The trajectory to compile in: the argument, else the spec's ``experiment.trajectory``
    (a relative file path is taken relative to the spec file)."""
    if isinstance(trajectory, Trajectory):
        return trajectory
    name = str(trajectory) if trajectory is not None else spec.experiment.trajectory
    if name not in ("I", "II") and trajectory is None:
        p = Path(name)
        if not p.is_absolute() and spec.source and Path(spec.source).exists():
            name = str(Path(spec.source).resolve().parent / p)
    return load_trajectory(name)


# ----------------------------------------------------------------------------- sections
def _robot_constants(robot) -> dict[str, float]:
    """The drag constants and the closed-form g+ scales in float64 (the expressions of
    controllers.model_constants): kfx, kfy, kfz, ku, kr."""
    M, I = robot.mass_kg, robot.inertia_kgm2
    alpha, beta, L = robot.alpha_n_per_v, robot.beta_kg_per_s, robot.lever_m
    return {"kfx": (robot.friction_x + 2.0 * beta) / M, "kfy": (robot.friction_y + 2.0 * beta) / M,
            "kfz": (robot.friction_z + 2.0 * beta * L * L) / I,
            "ku": M / (2.0 * alpha), "kr": I / (2.0 * alpha * L)}


def _drift_constants(spec: Spec) -> dict[str, float]:
    """The drift model f and the closed-form g+ scales in float64 (the expressions of
    controllers.model_constants): kfx, kfy, kfz, kcx, ksy, kpsi, ku, kr."""
    r = spec.robot
    d = spec.experiment.disturbance
    M, I = r.mass_kg, r.inertia_kgm2
    a, b = r.half_length_m, r.half_width_m
    psi, h = d.f_ex_angle_rad, d.f_ex_lever_m
    k = _robot_constants(r)
    return {"kfx": k["kfx"], "kfy": k["kfy"], "kfz": k["kfz"],
            "kcx": math.cos(psi) / M, "ksy": math.sin(psi) / M,
            "kpsi": (a * math.cos(psi) - (b - h) * math.sin(psi)) / I,
            "ku": k["ku"], "kr": k["kr"]}


def _model_section(spec: Spec, period_s: float) -> tuple[Define, ...]:
    """Drift model f and the closed-form g+ (same expressions as controllers.model_constants)."""
    k = _drift_constants(spec)
    return (
        _fd("CTL_KFX", k["kfx"], "(beta_x + 2 beta) / M, 1/s"),
        _fd("CTL_KFY", k["kfy"], "(beta_y + 2 beta) / M, 1/s"),
        _fd("CTL_KFZ", k["kfz"], "(beta_z + 2 beta L^2) / I, 1/s"),
        _fd("CTL_KCX", k["kcx"], "cos(psi_ex) / M, 1/kg"),
        _fd("CTL_KSY", k["ksy"], "sin(psi_ex) / M, 1/kg"),
        _fd("CTL_KPSI", k["kpsi"], "(a cos psi_ex - (b - h) sin psi_ex) / I, 1/(kg m)"),
        _fd("CTL_KU", k["ku"], "g+ translation scale M / (2 alpha), V s^2/m"),
        _fd("CTL_KR", k["kr"], "g+ rotation scale I / (2 alpha L), V s^2/rad"),
    ) + tuple(_fd(f"CTL_{name.upper()}", v, doc) for name, v, doc in _scaled_model(spec))


def _scaled_model(spec: Spec) -> tuple[tuple[str, float, str], ...]:
    """The drift constants times the g+ scale of their row, as the float32 path (controllers
    ``_Controller.__init__``, names kfx_u ... kpsi_r): the allocation then needs no multiply."""
    k = _drift_constants(spec)
    ku, kr = k["ku"], k["kr"]
    return (
        ("kfx_u", ku * k["kfx"], "ku CTL_KFX, V s/m"),
        ("kfy_u", ku * k["kfy"], "ku CTL_KFY, V s/m"),
        ("kfz_r", kr * k["kfz"], "kr CTL_KFZ, V s/rad"),
        ("kcx_u", ku * k["kcx"], "ku CTL_KCX, V/N"),
        ("ksy_u", ku * k["ksy"], "ku CTL_KSY, V/N"),
        ("kpsi_r", kr * k["kpsi"], "kr CTL_KPSI, V/N"),
    )


AXES = (("X", "x"), ("Y", "y"), ("PHI", "phi"))


def gain_vectors(kind: str, g, period_s: float, robot=None
                 ) -> tuple[tuple[str, tuple[float, ...], str], ...]:
    """``(NAME, (x, y, phi) in float64, doc)`` of the law's gains as the firmware uses them:
    folded as the float32 path of controllers.Arssmc/Arsmc/Pid._setup (``h2 = period_s / 2``;
    ``c`` = the g+ scale of the axis, ``ku`` for x and y, ``kr`` for phi, from ``robot``)."""
    h2 = 0.5 * period_s
    h = period_s
    mc = _model_values(robot)
    c = (mc["ku"], mc["ku"], mc["kr"])
    kf = (mc["kfx_u"], mc["kfy_u"], mc["kfz_r"])
    kd = g.kd
    ckd = [s * d for s, d in zip(c, kd)]
    drag_doc = ("c kp / kd - kf (kf = CTL_KFX_U, CTL_KFY_U, CTL_KFZ_R): the edot gain when the "
                "axis's drag is folded into the law (a +0 velocity reference, controllers.drag_folds)")
    if kind == "arssmc":
        out = [
            ("KP_OVER_KD", [p / d for p, d in zip(g.kp, kd)], "kp / kd: P / kd = KP_OVER_KD e + edot"),
            ("KIH2_OVER_KD", [h2 * i / d for i, d in zip(g.ki, kd)], "ki h/2 / kd"),
            ("KAPH2", [h2 * k for k in g.kappa], "kappa h/2"),
            ("C_KP_OVER_KD", [s * p / d for s, p, d in zip(c, g.kp, kd)], "c kp / kd"),
            ("C_KP_OVER_KD_DRAG", [s * p / d - f for s, p, d, f in zip(c, g.kp, kd, kf)], drag_doc),
            ("C_OVER_H2", [s / h2 for s in c], "c / (h/2): c (ki e - kappa sigmadot) / kd = C_OVER_H2 (Dn / kd)"),
            ("C_H2_RHO_H2_KD3", [s * h2 * x * h * h * d ** 3 for s, x, d in zip(c, g.rho, kd)],
             "c (h/2) rho h^2 kd^3: Heun step of c kd lambda h"),
            ("C_H2_GAMMA_OVER_DELTA_KD2", [s * h2 * y / dl * d * d for s, y, dl, d in zip(c, g.gamma, g.delta, kd)],
             "c (h/2) gamma / delta kd^2: Heun step of c kd mu / delta"),
            ("DELTA_OVER_KD", [dl / d for dl, d in zip(g.delta, kd)], "delta / kd (boundary layer of sigmadot / kd)"),
            ("C_KD_LAMBDA_MAX_H", [s * v * h for s, v in zip(ckd, g.lambda_max)],
             "cap on c kd lambda h (CTL_INF: none)"),
            ("C_KD_MU_MAX_OVER_DELTA", [s * m / dl for s, m, dl in zip(ckd, g.mu_max, g.delta)],
             "cap on c kd mu / delta (CTL_INF: none)"),
            ("C_KD_LAMBDA0_H", [s * v * h for s, v in zip(ckd, g.lambda0)], "initial c kd lambda h"),
            ("C_KD_MU0_OVER_DELTA", [s * m / dl for s, m, dl in zip(ckd, g.mu0, g.delta)], "initial c kd mu / delta"),
            ("C_SCALE", c, "c: the g+ scale of the axis (ku, ku, kr), times acc_ref"),
            ("KD_H", [d * h for d in kd], "kd h: sigma from the state (diagnostics)"),
            ("KD", kd, "kd: sigmadot from the state (diagnostics)"),
            ("INV_C_KD_H", [1.0 / (s * h) for s in ckd], "1 / (c kd h): lambda from the state (diagnostics)"),
            ("DELTA_OVER_C_KD", [dl / s for s, dl in zip(ckd, g.delta)], "delta / (c kd): mu from the state (diagnostics)"),
            ("C_KD_LAMBDA_MIN_H", [s * v * h for s, v in zip(ckd, g.lambda_min)],
             "projection floor of c kd lambda h (>= +0)"),
            ("SIGMA_MAX_OVER_H_KD", [v / (h * d) for v, d in zip(g.sigma_max, kd)],
             "projection bound of |sigma / (h kd)| (CTL_INF: none)"),
            ("ERROR_MAX", g.error_max, "clip of the error the surface sees (CTL_INF: none)"),
            ("H_LEAKAGE", [h * v for v in g.leakage], "h times the leakage rate of lambda and mu"),
        ]
    elif kind == "arsmc":
        out = [
            ("KP_OVER_KD", [p / d for p, d in zip(g.kp, kd)], "kp / kd: P / kd = KP_OVER_KD e + edot"),
            ("KIH2_OVER_KD", [h2 * i / d for i, d in zip(g.ki, kd)], "ki h/2 / kd"),
            ("C_KP_OVER_KD", [s * p / d for s, p, d in zip(c, g.kp, kd)], "c kp / kd"),
            ("C_KP_OVER_KD_DRAG", [s * p / d - f for s, p, d, f in zip(c, g.kp, kd, kf)], drag_doc),
            ("C_KI_OVER_KD", [s * i / d for s, i, d in zip(c, g.ki, kd)], "c ki / kd"),
            ("C_KD_LAM", [s * v for s, v in zip(ckd, g.lam)], "c kd lam: the fixed linear switching gain, scaled"),
            ("LAM", g.lam, "fixed linear switching gain (diagnostics)"),
            ("C_H2_GAMMA_OVER_DELTA_KD2", [s * h2 * y / dl * d * d for s, y, dl, d in zip(c, g.gamma, g.delta, kd)],
             "c (h/2) gamma / delta kd^2: Heun step of c kd mu / delta"),
            ("DELTA_OVER_KD", [dl / d for dl, d in zip(g.delta, kd)], "delta / kd (boundary layer of s / kd)"),
            ("C_KD_MU_MAX_OVER_DELTA", [s * m / dl for s, m, dl in zip(ckd, g.mu_max, g.delta)],
             "cap on c kd mu / delta (CTL_INF: none)"),
            ("C_KD_MU0_OVER_DELTA", [s * m / dl for s, m, dl in zip(ckd, g.mu0, g.delta)], "initial c kd mu / delta"),
            ("C_SCALE", c, "c: the g+ scale of the axis (ku, ku, kr), times acc_ref"),
            ("KD", kd, "kd: s from the state (diagnostics)"),
            ("DELTA_OVER_C_KD", [dl / s for s, dl in zip(ckd, g.delta)], "delta / (c kd): mu from the state (diagnostics)"),
            ("KD_OVER_KI", [d / i if i > 0 else 0.0 for d, i in zip(kd, g.ki)],
             "kd / ki: z from the state Z = ki z / kd (diagnostics; 0 without an integral)"),
            ("ERROR_MAX", g.error_max, "clip of the error the surface sees (CTL_INF: none)"),
            ("KI_INTEGRAL_MAX_OVER_KD", [i * v / d if i > 0 else math.inf for i, v, d in zip(g.ki, g.integral_max, kd)],
             "projection bound of |ki z / kd| (CTL_INF: none)"),
            ("H_LEAKAGE", [h * v for v in g.leakage], "h times the leakage rate of mu"),
        ]
    else:
        out = [
            ("KP_SCALED", [p * s for p, s in zip(g.kp, c)], "kp times the g+ scale (ku, ku, kr)"),
            ("KD_SCALED", [d * s for d, s in zip(g.kd, c)], "kd times the g+ scale"),
            ("KIH2_SCALED", [h2 * i * s for i, s in zip(g.ki, c)], "ki h/2 times the g+ scale"),
            ("INTEGRAL_ERROR_MAX", g.integral_error_max, "clip of the error z integrates (CTL_INF: none)"),
            ("KI_INTEGRAL_MAX_SCALED", [i * v * s if i > 0 else math.inf for i, v, s in zip(g.ki, g.integral_max, c)],
             "projection bound of |c ki z| (CTL_INF: none)"),
            ("INV_C_KI", [1.0 / (i * s) if i > 0 else 0.0 for i, s in zip(g.ki, c)],
             "1 / (c ki): z from the state Z = c ki z (diagnostics; 0 without an integral)"),
        ]
    return tuple((n, tuple(float(v) for v in vs), d) for n, vs, d in out)


def _model_values(robot) -> dict:
    """ku, kr and the drag constants times them, kfx_u, kfy_u, kfz_r (float64), as
    controllers.model_constants and controllers._Controller."""
    k = _robot_constants(robot)
    ku, kr = k["ku"], k["kr"]
    return {"ku": ku, "kr": kr, "kfx_u": ku * k["kfx"], "kfy_u": ku * k["kfy"], "kfz_r": kr * k["kfz"]}


def _gain_sections(kind: str, g, period_s: float, traj_name: str, robot):
    vecs = gain_vectors(kind, g, period_s, robot)
    sections = []
    for i, (suffix, axis) in enumerate(AXES):
        defs = [_fd(f"CTL_{name}_{suffix}", vs[i], doc) for name, vs, doc in vecs]
        if kind != "pid":
            defs.append(_bits(f"CTL_DELTA_BITS_{suffix}", g.delta[i] / g.kd[i],
                              "bit pattern of delta / kd (|x| <= delta / kd by an integer compare)"))
        bounds = {n: vs[i] for n, vs, _ in vecs}
        for name in ("ERROR_MAX", "INTEGRAL_ERROR_MAX", "SIGMA_MAX_OVER_H_KD", "KI_INTEGRAL_MAX_OVER_KD",
                     "KI_INTEGRAL_MAX_SCALED"):
            if name in bounds:
                defs.append(_bits(f"CTL_{name}_BITS_{suffix}", bounds[name],
                                  f"bit pattern of CTL_{name}_{suffix} (a magnitude bound by an integer compare)"))
        sections.append((f"gains ({kind}, trajectory {comment_safe(traj_name)}), axis {axis}",
                         tuple(defs)))
    caps = []
    if kind == "arssmc":
        caps.append(_flag("CTL_LAW_LAMBDA_CAPPED", any(math.isfinite(v) for v in g.lambda_max),
                          "some axis has a finite lambda_max"))
    if kind != "pid":
        caps.append(_flag("CTL_LAW_MU_CAPPED", any(math.isfinite(v) for v in g.mu_max),
                          "some axis has a finite mu_max"))
        caps.append(_flag("CTL_LAW_ERROR_CLIPPED", any(math.isfinite(v) for v in g.error_max),
                          "some axis has a finite error_max"))
        caps.append(_flag("CTL_LAW_LEAKS", any(v > 0 for v in g.leakage), "some axis has a leakage > 0"))
    if kind == "arssmc":
        caps.append(_flag("CTL_LAW_SIGMA_BOUNDED", any(math.isfinite(v) for v in g.sigma_max),
                          "some axis has a finite sigma_max"))
    else:
        caps.append(_flag("CTL_LAW_INTEGRAL_BOUNDED", any(math.isfinite(v) for v in g.integral_max),
                          "some axis has a finite integral_max"))
    if kind == "pid":
        caps.append(_flag("CTL_LAW_ERROR_CLIPPED", any(math.isfinite(v) for v in g.integral_error_max),
                          "some axis has a finite integral_error_max"))
    if caps:
        sections.append((f"caps ({kind})", tuple(caps)))
    return tuple(sections)


def _sincos_section() -> tuple[Define, ...]:
    """The firmware's sin/cos (arssmc.core.law32.sincos32): coefficients and reduction tables."""
    n = SINCOS_N_TABLE
    return (
        _bits("CTL_SC_TINY_LIMIT_BITS", SINCOS_TINY_LIMIT, "bit pattern of 2^-6: the tiny path's bound"),
        _fd("CTL_SC_U1", SINCOS_TINY_S, "|x| <= 2^-6: sin x = x + (x z) U1, U1 = -1/6; cos x = 1 - z/2, z = x^2"),
        _bits("CTL_SC_SHORT_LIMIT_BITS", SINCOS_SHORT_LIMIT, "bit pattern of pi/8: the short path's bound"),
        _fd("CTL_SC_T1", SINCOS_SHORT_S[0], "|x| <= pi/8: sin x = x + (x z) (T2 z + T1), z = x^2 (minimax)"),
        _fd("CTL_SC_T2", SINCOS_SHORT_S[1], "short sin: T2"),
        _fd("CTL_SC_D1", SINCOS_SHORT_C[0], "|x| <= pi/8: cos x = 1 + z ((D2 z + D1) z - 1/2) (minimax)"),
        _fd("CTL_SC_D2", SINCOS_SHORT_C[1], "short cos: D2"),
        _fd("CTL_SC_S1", SINCOS_S[0], "sin y = y + (y z) ((S3 z + S2) z + S1), z = y^2 (Cephes sinf)"),
        _fd("CTL_SC_S2", SINCOS_S[1], "sin: S2"),
        _fd("CTL_SC_S3", SINCOS_S[2], "sin: S3"),
        _fd("CTL_SC_C1", SINCOS_C[0], "cos y = 1 + z (((C3 z + C2) z + C1) z - 1/2) (Cephes cosf)"),
        _fd("CTL_SC_C2", SINCOS_C[1], "cos: C2"),
        _fd("CTL_SC_C3", SINCOS_C[2], "cos: C3"),
        _ud("CTL_SC_N_TABLE", n, "table reduction for |x| <= (N - 1/2) pi/2"),
        Define("CTL_SC_LIMIT_BITS", "{ " + ", ".join(c_hex32(f32_bits(v)) for v in SINCOS_LIMITS) + " }",
               "bit patterns of (n + 1/2) pi/2, n = 0 .. N-1", tuple(f32_bits(v) for v in SINCOS_LIMITS)),
        _fv("CTL_SC_NP1", SINCOS_NP1, "n P1, P1 = pi/2 to 20 bits (exact)"),
        _fv("CTL_SC_NP2", SINCOS_NP2, "n P2, P2 = pi/2 - P1"),
        _fd("CTL_SC_P1", SINCOS_P1, "P1 (reduction beyond the table)"),
        _fd("CTL_SC_P2", SINCOS_P2, "P2"),
        _fd("CTL_SC_TWO_OVER_PI", SINCOS_TWO_OVER_PI, "2 / pi"),
        _fd("CTL_SC_MAGIC", SINCOS_MAGIC, "1.5 2^23: x + MAGIC rounds x to an integer"),
    )


def _model_flags(spec: Spec) -> tuple[Define, ...]:
    """Which terms of g+(phi) (w - f) the float32 path (arssmc.core.law32.allocate32) keeps."""
    v = {name: f32(x) for name, x, _doc in _scaled_model(spec)}
    return (
        _flag("CTL_KF_ISOTROPIC", v["kfx_u"] == v["kfy_u"], "CTL_KFX_U == CTL_KFY_U: drag applied in the world frame"),
        _flag("CTL_KCX_NONZERO", v["kcx_u"] != 0.0, "CTL_KCX_U != 0"),
        _flag("CTL_KSY_NONZERO", v["ksy_u"] != 0.0, "CTL_KSY_U != 0"),
        _flag("CTL_KPSI_NONZERO", v["kpsi_r"] != 0.0, "CTL_KPSI_R != 0"),
    )


def _reference_section(traj: Trajectory, rate_hz: float) -> tuple[tuple[Define, ...], RefTable]:
    """The trajectory's piecewise polynomials compiled to the board's table (reftable.py)."""
    try:
        pp = traj.polynomials()
    except NotImplementedError as exc:
        raise SpecError("experiment.trajectory", f"cannot compile trajectory {traj.name!r}: {exc}") from None
    table = compile_table(pp, rate_hz)
    bounds = table.error_bounds()
    defs = (
        _ud("CTL_REF_N_PIECES", len(table.pieces), "pieces of the reference table (reference.h)"),
        _ud("CTL_REF_PIECES_PER_CHUNK", PIECES_PER_CHUNK, "pieces per C array of the table (a power of two)"),
        _flag("CTL_REF_PERIODIC", table.periodic, "the time index wraps with the period (else the last pose is held)"),
        _ud("CTL_REF_STEP_HI", table.step >> 32, "time-index step per tick, high word (2^-32 period, or 1 tick)", True),
        _ud("CTL_REF_STEP_LO", table.step & 0xFFFFFFFF, "time-index step per tick, low word", True),
        _fd("CTL_REF_ERR_POS", bounds["pos"], "bound of the table arithmetic's position error, m or rad (before float32)"),
        _fd("CTL_REF_ERR_VEL", bounds["vel"], "bound of its velocity error"),
        _fd("CTL_REF_ERR_ACC", bounds["acc"], "bound of its acceleration error"),
    )
    return defs, table


def _piece_lines(table: RefTable) -> tuple[str, ...]:
    """C initializers of the table's pieces (ctl_ref_piece), one a line."""
    lines = []
    for i, p in enumerate(table.pieces):
        coefs = ", ".join("{ " + ", ".join(f"{v}l" for v in axis) + " }" for axis in p.c)
        lines.append(f"{{ {p.first}ul, {p.shift}u, {{ {', '.join(str(v) for v in p.q)} }}, {{ {coefs} }} }},"
                     f" /* {i}: t >= {p.t0_s:.6f} s */")
    return tuple(lines)


def _reference_doc(table: RefTable) -> tuple[str, ...]:
    b = table.error_bounds()
    kind = (f"periodic, period {table.duration_s:.9g} s (time index: 2^-32 of the period)" if table.periodic
            else f"{table.duration_s:.9g} s, then the last pose held (time index: the tick)")
    return (
        f"{len(table.pieces)} pieces of {RECORD_BYTES} bytes ({table.n_bytes:,} bytes of flash); {kind}",
        f"bounds of the fixed-point error (before the float32 rounding): pos {b['pos']:.1e}, "
        f"vel {b['vel']:.1e}, acc {b['acc']:.1e} (SI units)",
    )


def _pin_section(plan: PinPlan) -> tuple[Define, ...]:
    def ints(name: str, values, doc: str) -> Define:
        values = tuple(int(v) for v in values)
        return Define(name, "{ " + ", ".join(f"{v}u" for v in values) + " }", doc, values)

    return (
        ints("CTL_PWM_PINS", (w.pwm_pin for w in plan.wheels), "PWM pin of wheels 1..4"),
        ints("CTL_DIR_PINS_A", (w.dir_pins[0] for w in plan.wheels),
             "direction pin of wheels 1..4: high = reverse (u < 0)"),
        ints("CTL_DIR_PINS_B", (w.dir_pins[1] if len(w.dir_pins) > 1 else HOLD_NONE
                                for w in plan.wheels),
             f"second direction pin (complement of the first); {HOLD_NONE} = none"),
        _ud("CTL_PIN_NONE", HOLD_NONE, "no pin"),
    )


def pwm_scale_fields(vmax: float) -> tuple[int, int] | None:
    """``(sig, eu_min)`` when the core computes the duty fl(|u| S) rounded to an integer in
    integers (the runtime ctl_output.h's ``ctl_duty``, CTL_PWM_INT), for S = float32(255 / vmax) =
    ``sig 2^(118 - eu_min)``; None when it multiplies in float (ctl_fastfp.S) instead. The
    integer path needs an 8-bit significand (sig in 128..255, the low 16 bits of S's zero: 12 V
    gives 21.25 = 170 2^-3), and that no exact product P = M sig (M a 24-bit significand of |u|,
    P in [2^30, 2^32)) rounds up out of 24 bits: only a multiple of sig in [2^31 - 64, 2^31) could
    (doubled, it is within half an ulp of 2^32; M sig <= (2^24 - 1) 255 stays below 2^32 - 128),
    i.e. 1 <= 2^31 mod sig <= 64. ``eu_min`` (the smallest biased exponent of a |u| whose
    duty can be non-zero, 252 - S's) must be >= 1 so that subnormal |u| take the zero exit."""
    bits = f32_bits(255.0 / vmax)
    frac, eb = bits & 0x7FFFFF, bits >> 23
    sig, eu_min = 0x80 | (frac >> 16), 252 - eb
    if frac & 0xFFFF or not 1 <= eu_min <= 254 or 1 <= (1 << 31) % sig <= 64:
        return None
    return sig, eu_min


def _pwm_scale_section(vmax: float) -> tuple[Define, ...]:
    fields = pwm_scale_fields(vmax)
    defs = (
        _fd("CTL_PWM_SCALE", 255.0 / vmax, "255 / V_supply: duty counts per volt"),
        _flag("CTL_PWM_INT", fields is not None,
              "1: the duty from |u|'s bits by an 8-bit significand of CTL_PWM_SCALE (ctl_duty)"),
    )
    if fields is None:
        return defs
    sig, eu_min = fields
    return defs + (
        _ud("CTL_PWM_SIG", sig, "CTL_PWM_SCALE = CTL_PWM_SIG 2^(118 - CTL_PWM_EU_MIN)"),
        _ud("CTL_PWM_EU_MIN", eu_min, "biased exponents of |u| below it give duty 0"),
    )


# ----------------------------------------------------------------------------- build
def build_model(spec: Spec, controller_kind: str | None = None,
                trajectory: str | Path | Trajectory | None = None) -> FirmwareModel:
    """Make the spec consistent for one firmware (raising :class:`SpecError`) and fold it."""
    kind = controller_kind or spec.controller.kind
    if kind not in CONTROLLER_KINDS:
        raise SpecError("controller.kind", f"expected one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}")
    traj = resolve_trajectory(spec, trajectory)
    gains = spec.controller.gains_for(kind, traj.name)
    ctl = spec.controller
    rate = ctl.rate_hz
    check_control_rate("controller.rate_hz", rate)
    period_s = ctl.period_s
    period_us_i = int(round(1e6 / rate))
    period_cycles = F_CPU_HZ // int(round(rate))
    vmax = spec.supply.voltage_v
    plan: PinPlan = plan_pins(spec.board)
    rt_version = runtime_version()
    proto_version, kind_ids = _protocol_info()
    sha = spec.sha256
    if not re.fullmatch(r"[0-9a-f]{64}", sha or ""):
        raise SpecError("spec", f"expected a sha256 hex digest, got {sha!r}")
    ref_defs, table = _reference_section(traj, rate)
    traj_kind = "periodic" if table.periodic else "held"
    est_a = math.exp(-2.0 * math.pi * ctl.estimator_cutoff_hz * period_s)
    est_b = (1.0 - est_a) / period_s

    sections = (
        ("loop and link", (
            _ud("CTL_RATE_HZ", int(round(rate)), "control rate, Hz"),
            _ud("CTL_PERIOD_US", period_us_i, "control period, microseconds (scheduler)", True),
            _ud("CTL_PERIOD_CYCLES", period_cycles, "control period, CPU cycles at 16 MHz", True),
            _ud("CTL_BAUD", spec.board.baud, "serial baud rate (8N1)", True),
            _ud("CTL_FAILSAFE_PERIODS", ctl.failsafe_periods,
                "periods without a valid pose before the fail-safe trips"),
            _ud("CTL_FAILSAFE_US", ctl.failsafe_periods * period_us_i,
                "fail-safe timeout, microseconds of board time (CTL_FAILSAFE_PERIODS periods)", True),
            _ud("CTL_SOFT_START_PERIODS", ctl.soft_start_periods,
                "after START |u| <= V_supply n / N in the n-th period, N = this"),
            _ud("CTL_SOFT_START_STEP_Q8", -(-255 * 256 // ctl.soft_start_periods),
                "soft start: duty limit step per period, 1/256 duty counts (ceil 255 256 / N)"),
            _fd("CTL_VOLTS_PER_DUTY", vmax / 255.0, "V_supply / 255: volts of one duty count"),
            _flag("CTL_POSE_GATE", ctl.pose_gate,
                  "refuse poses that jump farther than the robot can move (controller.pose_gate)"),
            *_gate_section(spec),
            _ud("CTL_DIAG_EVERY", spec.board.telemetry_diag_every,
                "send DIAG every N periods (0: never)"),
            _ud("CTL_CONTROLLER_KIND_ID", kind_ids[kind], "protocol enum controller_kind"),
        )),
        ("fixed step (Heun)", (
            _fd("CTL_H", period_s, "h = control period, s"),
            _fd("CTL_H2", 0.5 * period_s, "h / 2, s"),
            _fd("CTL_INV_H", 1.0 / period_s, "1 / h, 1/s"),
        )),
        ("supply and PWM", (
            _fd("CTL_VMAX", vmax, "supply voltage, V: |u| above it saturates"),
            _bits("CTL_VMAX_BITS", vmax, "bit pattern of CTL_VMAX (|u| > V_supply by an integer compare)"),
            *_pwm_scale_section(vmax),
            _flag("CTL_FREEZE", ctl.anti_windup == "freeze",
                  "anti-windup: freeze lambda/mu while the previous output saturated"),
        )),
        ("velocity (pose-only feedback: on-board estimator)", (
            _flag("CTL_FEEDBACK_POSE", ctl.feedback == "pose",
                  "1: estimate velocity from the pose; 0: use the velocity sent"),
            _fd("CTL_EST_A", est_a, "a = exp(-2 pi fc h): v = a v + b (p - p_prev)"),
            _fd("CTL_EST_B", est_b, "b = (1 - a) / h, 1/s"),
        )),
        ("drift model f and closed-form g+", _model_section(spec, period_s) + _model_flags(spec)),
        ("sin/cos of the firmware (arssmc.core.controllers.sincos32)", _sincos_section()),
        *_gain_sections(kind, gains, period_s, traj.name, spec.robot),
        (f"reference trajectory {comment_safe(traj.name)} ({traj_kind})", ref_defs),
        ("reference shaper (arssmc.core.shaper)", _shaper_section(spec, period_s)),
        ("motor driver pins (Arduino numbering; validated by pins.py)", _pin_section(plan)),
        ("control-step region ids for rt_hal_mark_begin/end (GPIOR0 on the AVR)", tuple(
            _ud(f"CTL_PHASE_{name.upper()}", i, f"{name} region") for name, i in
            sorted(PHASE_IDS.items(), key=lambda kv: kv[1]))),
    )

    configurable = {tp.timer for tp in plan.timers if tp.configurable}
    wheels = tuple(
        WheelPins(wheel=w.wheel, number=w.wheel + 1, pwm_pin=w.pwm_pin, dir_a=w.dir_pins[0],
                  dir_b=w.dir_pins[1] if len(w.dir_pins) > 1 else HOLD_NONE,
                  timer=w.timer, channel=w.channel,
                  dir_text=", ".join(str(p) for p in w.dir_pins),
                  ocr=f"OCR{w.timer}{w.channel}" if w.timer in configurable else "",
                  tccra=f"TCCR{w.timer}A", com_bit=f"COM{w.timer}{w.channel}1",
                  dir_writes=tuple(pin_write(p, w.wheel, i > 0) for i, p in enumerate(w.dir_pins)))
        for w in plan.wheels)
    timers = tuple(
        TimerSetup(timer=t.timer, prescaler=t.prescaler, cs_bits=f"0x{t.cs_bits:02x}u",
                   tccrb_keep="0xf0u" if t.timer == 2 else "0xe0u",
                   frequency_hz=f"{t.frequency_hz:.1f}",
                   wheels=", ".join(str(w + 1) for w in t.wheels))
        for t in plan.timers)
    model_kw = dict(
        generator_version=GENERATOR_VERSION,
        rt_version=rt_version,
        protocol_version=proto_version,
        spec_name=comment_safe(spec.name),
        spec_name_c=c_string_body(spec.name),
        spec_file=comment_safe(Path(spec.source).name if spec.source else "<dict>"),
        spec_sha256=sha,
        spec_sha8=c_byte_list(bytes.fromhex(sha[:16])),
        controller_kind=kind,
        controller_macro=kind.upper(),
        controller_kind_id=kind_ids[kind],
        trajectory_name=comment_safe(traj.name),
        trajectory_name_c=c_string_body(traj.name),
        trajectory_kind=traj_kind,
        law_template=f"control_law_{kind}.h.j2",
        reference_template="reference.h.j2",
        rate_hz=int(round(rate)),
        period_us=period_us_i,
        period_cycles=period_cycles,
        baud=spec.board.baud,
        failsafe_periods=ctl.failsafe_periods,
        diag_every=spec.board.telemetry_diag_every,
        feedback=ctl.feedback,
        anti_windup=ctl.anti_windup,
        shaper=ctl.shaper.enabled,
        axis_suffixes=tuple(suffix for suffix, _axis in AXES),
        sections=sections,
        ref_pieces=_piece_lines(table),
        ref_chunks=tuple((c, min(PIECES_PER_CHUNK, len(table.pieces) - c * PIECES_PER_CHUNK))
                         for c in range(-(-len(table.pieces) // PIECES_PER_CHUNK))),
        ref_doc=_reference_doc(table),
        ref_phi_zero=table.phi_zero,
        ref_acc_zero=table.acc_zero,
        ref_record_bytes=RECORD_BYTES,
        ref_per_chunk=PIECES_PER_CHUNK,
        wheels=wheels,
        timers=tuple(t for t, p in zip(timers, plan.timers) if p.configurable),
        fixed_timers=tuple(t for t, p in zip(timers, plan.timers) if not p.configurable),
        pwm_frequency_hz=f"{plan.timers[0].frequency_hz:.1f}",
        phase_ids=tuple(sorted(PHASE_IDS.items(), key=lambda kv: kv[1])),
    )
    manifest = {
        "schema": "arssmc.firmware/1",
        "generator_version": GENERATOR_VERSION,
        "runtime_version": rt_version,
        "protocol_version": proto_version,
        "spec": {"name": spec.name, "sha256": sha, "file": model_kw["spec_file"]},
        "controller": kind,
        "trajectory": traj.name,
        "rate_hz": model_kw["rate_hz"],
        "period_us": period_us_i,
        "baud": spec.board.baud,
        "feedback": ctl.feedback,
        "anti_windup": ctl.anti_windup,
        "shaper": _shaper_manifest(spec),
        "failsafe_periods": ctl.failsafe_periods,
        "supply_v": vmax,
        "pwm": {
            "frequency_hz": float(f"{plan.timers[0].frequency_hz:.3f}"),
            "duty_counts_per_volt": 255.0 / vmax,
            "direction": "dir pin (first) high = reverse (u < 0); second pin, if any, is its complement",
            "wheels": [{"wheel": w.wheel + 1, "pwm_pin": w.pwm_pin, "timer": w.timer,
                        "channel": w.channel, "dir_pins": list(w.dir_pins)} for w in plan.wheels],
        },
        "phase_ids": dict(sorted(PHASE_IDS.items())),
        "constants": {d.name: _jsonable(d.value) for _t, defs in sections for d in defs},
    }
    return FirmwareModel(manifest_json=json.dumps(manifest, indent=2, sort_keys=True) + "\n", **model_kw)


def _jsonable(v):
    """JSON has no infinity: caps that are infinite are written as the string "inf"."""
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def spec_digest_bytes(model: FirmwareModel) -> bytes:
    """The 8 bytes the HELLO frame carries (first 8 bytes of the spec's sha256)."""
    return bytes.fromhex(model.spec_sha256[:16])


def model_fingerprint(model: FirmwareModel) -> str:
    """A stable hash of the model (for caches)."""
    return hashlib.sha256(repr(model).encode("utf-8")).hexdigest()
