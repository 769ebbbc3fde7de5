"""Load and validate a robot + controller + experiment spec (TOML).

Pipeline stage one: ``load_spec(path) -> Spec``. Every invalid value raises
:class:`arssmc.core.errors.SpecError` whose message starts with the dotted field name and says
what was expected, e.g. ``robot.mass_kg: expected a number > 0, got -6``.

The spec is a frozen tree of dataclasses; nothing is mutated after loading. Per-axis gains
are 3-tuples in axis order (x, y, phi); a scalar in the TOML is broadcast to all three axes.
Gain sets may be overridden per trajectory (the paper tunes trajectories I and II apart):
``[controller.arssmc.overrides.II]`` replaces the listed fields when trajectory II runs.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .errors import SpecError
from .profiles import PROFILE_DIR, profile_names, resolve_spec_path  # noqa: F401

Vec3 = tuple[float, float, float]

CONTROLLER_KINDS = ("arssmc", "arsmc", "pid")
FEEDBACK_MODES = ("pose", "pose_velocity")
ANTI_WINDUP_MODES = ("freeze", "none")
DISTURBANCE_KINDS = ("paper", "none", "custom")
BUILTIN_TRAJECTORIES = ("I", "II")
INF = math.inf


# ---------------------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class Robot:
    """Geometry, mass and motor coefficients (paper Table 1, eqs. 13-15)."""

    mass_kg: float
    inertia_kgm2: float
    wheel_radius_m: float
    half_length_m: float  # a
    half_width_m: float  # b
    friction_x: float  # beta_x, N s/m
    friction_y: float  # beta_y, N s/m
    friction_z: float  # beta_z, N m s/rad
    alpha_n_per_v: float  # wheel force per volt
    beta_kg_per_s: float  # back-EMF wheel force per m/s of rim speed

    @property
    def lever_m(self) -> float:
        """L = a + b."""
        return self.half_length_m + self.half_width_m


@dataclass(frozen=True)
class Supply:
    voltage_v: float
    saturate: bool  # clip the applied voltage to +-voltage_v


@dataclass(frozen=True)
class ArssmcGains:
    kp: Vec3
    ki: Vec3
    kd: Vec3
    kappa: Vec3
    rho: Vec3
    gamma: Vec3
    delta: Vec3
    lambda0: Vec3 = (0.0, 0.0, 0.0)
    mu0: Vec3 = (0.0, 0.0, 0.0)
    lambda_max: Vec3 = (INF, INF, INF)
    mu_max: Vec3 = (INF, INF, INF)
    # bounds (controllers module docstring, "Bounded adaptation and anti-windup")
    lambda_min: Vec3 = (0.0, 0.0, 0.0)  # projection floor of lambda hat (>= 0)
    sigma_max: Vec3 = (INF, INF, INF)  # projection bound of |sigma|, the integral of the surface
    error_max: Vec3 = (INF, INF, INF)  # clip of the error the surface sees (e and its integral)
    leakage: Vec3 = (0.0, 0.0, 0.0)  # sigma-modification rate of lambda hat and mu hat, 1/s


@dataclass(frozen=True)
class ArsmcGains:
    kp: Vec3
    ki: Vec3
    kd: Vec3
    lam: Vec3  # fixed linear switching gain
    gamma: Vec3
    delta: Vec3
    mu0: Vec3 = (0.0, 0.0, 0.0)
    mu_max: Vec3 = (INF, INF, INF)
    integral_max: Vec3 = (INF, INF, INF)  # projection bound of |z|, the integral of the error
    error_max: Vec3 = (INF, INF, INF)  # clip of the error the surface sees (e and its integral)
    leakage: Vec3 = (0.0, 0.0, 0.0)  # sigma-modification rate of mu hat, 1/s


@dataclass(frozen=True)
class PidGains:
    kp: Vec3
    ki: Vec3
    kd: Vec3
    integral_max: Vec3 = (INF, INF, INF)  # projection bound of |z|, the integral of the error
    integral_error_max: Vec3 = (INF, INF, INF)  # clip of the error z integrates


GAIN_TYPES = {"arssmc": ArssmcGains, "arsmc": ArsmcGains, "pid": PidGains}
Gains = ArssmcGains | ArsmcGains | PidGains


@dataclass(frozen=True)
class Shaper:
    """The reference shaper of ``[controller.shaper]`` (:mod:`arssmc.core.shaper`): off by
    default; limits None take the defaults from the motors (:func:`arssmc.core.shaper.shaper_limits`)."""

    enabled: bool = False
    speed_max: Vec3 | None = None  # m/s, m/s, rad/s
    accel_max: Vec3 | None = None  # m/s^2, m/s^2, rad/s^2


@dataclass(frozen=True)
class Controller:
    kind: str
    rate_hz: float
    plant_rate_hz: float  # plant integration rate, a whole multiple of rate_hz
    feedback: str  # "pose" or "pose_velocity"
    anti_windup: str  # "freeze" or "none"
    estimator_cutoff_hz: float  # pose-only feedback: velocity low-pass cutoff
    failsafe_periods: int
    cpu_budget_fraction: float  # timing verdict threshold (Simulink's default 0.7)
    gains: dict[str, Gains]  # default set per kind
    overrides: dict[str, dict[str, Gains]]  # kind -> trajectory name -> set
    pose_gate: bool = True  # the board refuses poses that jump farther than the robot can move
    soft_start_s: float = 0.1  # after START the wheel voltage limit ramps from 0 to the supply over this
    shaper: Shaper = Shaper()  # the reference shaper (off by default)

    @property
    def soft_start_periods(self) -> int:
        """Periods of the soft start after START (at least 1)."""
        return max(1, round(self.soft_start_s * self.rate_hz))

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def plant_substeps(self) -> int:
        return round(self.plant_rate_hz / self.rate_hz)

    def gains_for(self, kind: str, trajectory: str) -> Gains:
        """The gain set of ``kind`` for the named trajectory (override or default)."""
        if kind not in self.gains:
            raise SpecError(f"controller.{kind}", "no gains given for this controller kind")
        return self.overrides.get(kind, {}).get(trajectory, self.gains[kind])


@dataclass(frozen=True)
class Sensor:
    position_noise_m: float  # standard deviation
    angle_noise_rad: float
    position_quantum_m: float  # 0 = no quantisation
    angle_quantum_rad: float
    latency_periods: int
    seed: int


@dataclass(frozen=True)
class XiTerm:
    """One component of the lumped uncertainty xi (an acceleration, paper Sect. 7)."""

    axis: int  # 0 x, 1 y, 2 phi
    shape: str  # "step" or "sine"
    amplitude: float
    omega_radps: float
    start_s: float  # active for start_s < t <= end_s
    end_s: float


@dataclass(frozen=True)
class Disturbance:
    kind: str  # "paper" (windows of the chosen trajectory), "none", "custom"
    f_ex_n: float
    f_ex_start_s: float
    f_ex_end_s: float
    f_ex_angle_rad: float  # psi_ex
    f_ex_lever_m: float  # h
    xi: tuple[XiTerm, ...]  # used when kind == "custom"


@dataclass(frozen=True)
class Experiment:
    trajectory: str  # "I", "II", or a path to a trajectory TOML file
    duration_s: float | None  # None: the trajectory's own duration
    disturbance: Disturbance
    divergence_error_m: float  # |e| beyond this = diverged
    divergence_voltage_v: float  # |u| beyond this = diverged


@dataclass(frozen=True)
class WheelPins:
    pwm: int
    dir: tuple[int, ...]  # one pin (DIR) or two (IN1/IN2)


@dataclass(frozen=True)
class Board:
    name: str
    baud: int
    pwm_frequency_hz: float
    wheels: tuple[WheelPins, ...]
    telemetry_diag_every: int  # send a DIAG frame every N periods (0 = never)


@dataclass(frozen=True)
class Spec:
    name: str
    description: str
    source: str  # path it was loaded from
    sha256: str  # of the file's bytes
    robot: Robot
    supply: Supply
    controller: Controller
    sensor: Sensor
    experiment: Experiment
    board: Board
    raw: dict[str, Any] = field(repr=False, compare=False, default_factory=dict)
    robustness: "Robustness | None" = None  # the [robustness] table (None: the defaults)

    def with_rate(self, rate_hz: float) -> "Spec":
        """A copy at another control rate; the plant rate becomes the nearest whole multiple."""
        _check_positive("controller.rate_hz", rate_hz)
        check_control_rate("controller.rate_hz", rate_hz)
        sub = max(1, round(self.controller.plant_rate_hz / rate_hz))
        ctl = replace(self.controller, rate_hz=float(rate_hz), plant_rate_hz=float(rate_hz * sub))
        return replace(self, controller=ctl)

    def with_disturbance(self, choice: str) -> "Spec":
        """``"spec"``: this spec; ``"none"``: a copy without F_ex and xi (the force's angle and
        lever stay: they are constants of the firmware's model, whose sha256 this copy keeps)."""
        if choice == "spec":
            return self
        if choice != "none":
            raise SpecError("--disturbance", f"expected none or spec, got {choice!r}")
        d = replace(self.experiment.disturbance, kind="none")
        return replace(self, experiment=replace(self.experiment, disturbance=d))

    def with_controller(self, kind: str) -> "Spec":
        if kind not in CONTROLLER_KINDS:
            raise SpecError("controller.kind", f"expected one of {CONTROLLER_KINDS}, got {kind!r}")
        self.controller.gains_for(kind, "")
        return replace(self, controller=replace(self.controller, kind=kind))


# ---------------------------------------------------------------------------- loading


def load_spec(path: str | Path) -> Spec:
    """Read, validate and freeze the spec at ``path`` (a file, or a shipped profile's name)."""
    path = resolve_spec_path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SpecError("spec", f"cannot read {path}: {exc.strerror} (nor is it a shipped profile: "
                                f"{', '.join(profile_names())})") from exc
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError("spec", f"{path} is not valid TOML: {exc}") from exc
    return parse_spec(doc, source=str(path), sha256=hashlib.sha256(data).hexdigest())


def parse_spec(doc: dict[str, Any], source: str = "<dict>", sha256: str = "",
               record: dict[str, "FieldInfo"] | None = None) -> Spec:
    """Validate a parsed TOML document. ``sha256`` identifies the spec in banners/hello frames.

    ``record``, when given, receives a :class:`FieldInfo` for every field the validation read
    (keyed by its dotted path): the schema as the code applies it, which ``arssmc.core.spec_doc``
    turns into the spec reference."""
    r = _Reader(doc, "", record)
    _known(r, {"meta", "robot", "motor", "supply", "controller", "sensor", "experiment", "board",
               "robustness"})
    meta = r.table("meta")
    _known(meta, {"name", "description"})
    spec = Spec(
        name=meta.string("name"),
        description=meta.string("description", ""),
        source=source,
        sha256=sha256 or hashlib.sha256(repr(sorted(doc.items())).encode()).hexdigest(),
        robot=_robot(r),
        supply=_supply(r.table("supply")),
        controller=_controller(r.table("controller")),
        sensor=_sensor(r.table("sensor", optional=True)),
        experiment=_experiment(r.table("experiment", optional=True)),
        board=_board(r.table("board", optional=True)),
        raw=doc,
    )
    if "robustness" in doc:
        spec = replace(spec, robustness=parse_robustness(r.table("robustness"), spec))
    return spec


def _robot(r: "_Reader") -> Robot:
    t = r.table("robot")
    _known(t, {"mass_kg", "inertia_kgm2", "wheel_radius_m", "half_length_m", "half_width_m",
               "friction_x", "friction_y", "friction_z"})
    radius = t.positive("wheel_radius_m")
    m = r.table("motor")
    _known(m, {"alpha_n_per_v", "beta_kg_per_s", "torque_const_nm_per_a", "back_emf_v_s_per_rad",
               "gear_ratio", "armature_ohm", "source"})
    direct = "alpha_n_per_v" in m.doc or "beta_kg_per_s" in m.doc
    physical = any(k in m.doc for k in ("torque_const_nm_per_a", "back_emf_v_s_per_rad",
                                         "gear_ratio", "armature_ohm"))
    if direct and physical:
        raise SpecError("motor", "give either alpha_n_per_v/beta_kg_per_s or the motor constants, not both")
    if direct:
        alpha, beta = m.positive("alpha_n_per_v"), m.positive("beta_kg_per_s")
    else:
        # eqs. 14/15 of the paper: alpha = k_t/(R R_a), beta = k_t k_e n/(R^2 R_a)
        kt = m.positive("torque_const_nm_per_a")
        ke = m.positive("back_emf_v_s_per_rad")
        n = m.positive("gear_ratio")
        ra = m.positive("armature_ohm")
        alpha = kt / (radius * ra)
        beta = kt * ke * n / (radius**2 * ra)
    m.string("source", "")
    return Robot(
        mass_kg=t.positive("mass_kg"),
        inertia_kgm2=t.positive("inertia_kgm2"),
        wheel_radius_m=radius,
        half_length_m=t.positive("half_length_m"),
        half_width_m=t.positive("half_width_m"),
        friction_x=t.nonnegative("friction_x"),
        friction_y=t.nonnegative("friction_y"),
        friction_z=t.nonnegative("friction_z"),
        alpha_n_per_v=alpha,
        beta_kg_per_s=beta,
    )


def _supply(t: "_Reader") -> Supply:
    _known(t, {"voltage_v", "saturate"})
    return Supply(voltage_v=t.positive("voltage_v"), saturate=t.boolean("saturate", True))


def _gains(t: "_Reader", kind: str, base: Gains | None) -> Gains:
    """One gain table; with ``base`` (an override) unlisted fields keep the base values."""
    cls = GAIN_TYPES[kind]
    specs = {f.name: f for f in fields(cls)}
    _known(t, set(specs) | ({"overrides"} if base is None else set()))
    values: dict[str, Any] = {}
    for name, f in specs.items():
        if name not in t.doc and base is None and f.default is MISSING:
            raise SpecError(t.field(name), f"required gain for {kind} is missing")
        default = getattr(base, name) if base is not None else (
            _REQUIRED if f.default is MISSING else f.default)
        if name in ("lambda_max", "mu_max"):
            values[name] = t.vec3(name, minimum=0.0, allow_inf=True, default=default)
        elif name in ("sigma_max", "integral_max", "integral_error_max", "error_max"):
            values[name] = t.vec3(name, positive=True, allow_inf=True, default=default)
        elif kind != "pid" and name in ("kp", "kd", "delta"):
            values[name] = t.vec3(name, positive=True, default=default)  # ratios kp/kd, sat(s/delta)
        else:
            values[name] = t.vec3(name, minimum=0.0, default=default)
    g = cls(**values)
    if kind == "arssmc":
        for j in range(3):
            if not g.lambda_min[j] <= g.lambda0[j] <= g.lambda_max[j]:
                raise SpecError(f"{t.field('lambda_min')}[{j}]",
                                f"expected lambda_min <= lambda0 <= lambda_max, got {g.lambda_min[j]:g}, "
                                f"{g.lambda0[j]:g}, {g.lambda_max[j]:g}")
    return g


def _controller(t: "_Reader") -> Controller:
    _known(t, {"kind", "rate_hz", "plant_rate_hz", "feedback", "anti_windup", "estimator_cutoff_hz",
               "failsafe_periods", "cpu_budget_fraction", "pose_gate", "soft_start_s", "shaper", *CONTROLLER_KINDS})
    kind = t.choice("kind", CONTROLLER_KINDS)
    rate = t.positive("rate_hz")
    check_control_rate(t.field("rate_hz"), rate)
    plant_rate = t.positive("plant_rate_hz", rate * 4)
    ratio = plant_rate / rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise SpecError(t.field("plant_rate_hz"),
                        f"expected a whole multiple of rate_hz={rate:g}, got {plant_rate:g} "
                        f"({ratio:g} plant steps per control period)")
    gains: dict[str, Gains] = {}
    overrides: dict[str, dict[str, Gains]] = {}
    for k in CONTROLLER_KINDS:
        if k not in t.doc:
            continue
        gt = t.table(k)
        base = _gains(gt, k, None)
        gains[k] = base
        ov = gt.table("overrides", optional=True)
        overrides[k] = {name: _gains(ov.table(name), k, base) for name in sorted(ov.doc)}
    if kind not in gains:
        raise SpecError(t.field(kind), f"controller.kind is {kind!r} but [controller.{kind}] gains are missing")
    cutoff = t.positive("estimator_cutoff_hz", 20.0)
    if cutoff >= rate / 2:
        raise SpecError(t.field("estimator_cutoff_hz"), f"expected < rate_hz/2 = {rate / 2:g}, got {cutoff:g}")
    budget = t.positive("cpu_budget_fraction", 0.7)
    if budget > 1.0:
        raise SpecError(t.field("cpu_budget_fraction"), f"expected a fraction in (0, 1], got {budget:g}")
    return Controller(
        kind=kind, rate_hz=rate, plant_rate_hz=plant_rate,
        feedback=t.choice("feedback", FEEDBACK_MODES, "pose_velocity"),
        anti_windup=t.choice("anti_windup", ANTI_WINDUP_MODES, "freeze"),
        estimator_cutoff_hz=cutoff,
        failsafe_periods=t.integer("failsafe_periods", 3, minimum=1),
        cpu_budget_fraction=budget, gains=gains, overrides=overrides,
        pose_gate=t.boolean("pose_gate", True),
        soft_start_s=t.nonnegative("soft_start_s", 0.1),
        shaper=_shaper(t.table("shaper", optional=True)),
    )


def _shaper(t: "_Reader") -> Shaper:
    _known(t, {"enabled", "speed_max", "accel_max"})
    return Shaper(enabled=t.boolean("enabled", False),
                  speed_max=t.vec3("speed_max", positive=True, default=None),
                  accel_max=t.vec3("accel_max", positive=True, default=None))


def _sensor(t: "_Reader") -> Sensor:
    _known(t, {"position_noise_m", "angle_noise_rad", "position_quantum_m", "angle_quantum_rad",
               "latency_periods", "seed"})
    return Sensor(
        position_noise_m=t.nonnegative("position_noise_m", 0.0),
        angle_noise_rad=t.nonnegative("angle_noise_rad", 0.0),
        position_quantum_m=t.nonnegative("position_quantum_m", 0.0),
        angle_quantum_rad=t.nonnegative("angle_quantum_rad", 0.0),
        latency_periods=t.integer("latency_periods", 0, minimum=0),
        seed=t.integer("seed", 1, minimum=0),
    )


def _experiment(t: "_Reader") -> Experiment:
    _known(t, {"trajectory", "duration_s", "disturbance", "divergence_error_m", "divergence_voltage_v"})
    traj = t.string("trajectory", "I")
    duration = t.positive("duration_s", None)
    d = t.table("disturbance", optional=True)
    _known(d, {"kind", "f_ex_n", "f_ex_start_s", "f_ex_end_s", "f_ex_angle_rad", "f_ex_lever_m", "xi"})
    xi_terms = []
    for i, item in enumerate(d.array_of_tables("xi")):
        _known(item, {"axis", "shape", "amplitude", "omega_radps", "start_s", "end_s"})
        start = item.number("start_s", 0.0)
        end = item.number("end_s", INF, allow_inf=True)
        if end <= start:
            raise SpecError(item.field("end_s"), f"expected > start_s={start:g}, got {end:g}")
        xi_terms.append(XiTerm(
            axis=item.integer("axis", minimum=0, maximum=2),
            shape=item.choice("shape", ("step", "sine")),
            amplitude=item.number("amplitude"),
            omega_radps=item.nonnegative("omega_radps", 0.0),
            start_s=start, end_s=end))
    kind = d.choice("kind", DISTURBANCE_KINDS, "paper")
    if kind == "custom" and not xi_terms and "f_ex_n" not in d.doc:
        raise SpecError(d.field("kind"), "custom disturbance needs [[experiment.disturbance.xi]] terms or f_ex_n")
    f_start = d.number("f_ex_start_s", 7.0)
    f_end = d.number("f_ex_end_s", 10.0)
    if f_end < f_start:
        raise SpecError(d.field("f_ex_end_s"), f"expected >= f_ex_start_s={f_start:g}, got {f_end:g}")
    dist = Disturbance(
        kind=kind, f_ex_n=d.number("f_ex_n", 0.0 if kind == "custom" else 1.5), f_ex_start_s=f_start, f_ex_end_s=f_end,
        f_ex_angle_rad=d.number("f_ex_angle_rad", 0.0), f_ex_lever_m=d.number("f_ex_lever_m", 0.0),
        xi=tuple(xi_terms))
    return Experiment(
        trajectory=traj, duration_s=duration, disturbance=dist,
        divergence_error_m=t.positive("divergence_error_m", 2.0),
        divergence_voltage_v=t.positive("divergence_voltage_v", 1.0e4),
    )


def _board(t: "_Reader") -> Board:
    _known(t, {"name", "baud", "pwm_frequency_hz", "wheels", "telemetry_diag_every"})
    wheels = []
    for item in t.array_of_tables("wheels"):
        _known(item, {"pwm", "dir"})
        item._note("dir", "pins", _REQUIRED, "1 pin (DIR) or 2 (IN1, IN2)")
        d = item.doc.get("dir")
        dirs = (d,) if isinstance(d, int) and not isinstance(d, bool) else d
        if (not isinstance(dirs, (list, tuple)) or not 1 <= len(dirs) <= 2
                or not all(isinstance(p, int) and not isinstance(p, bool) for p in dirs)):
            raise SpecError(item.field("dir"), f"expected a pin number or a list of 1-2 pin numbers, got {d!r}")
        wheels.append(WheelPins(pwm=item.integer("pwm", minimum=0), dir=tuple(dirs)))
    if not wheels:  # default wiring: a PWM + DIR driver per wheel on timer 3/4 pins
        wheels = [WheelPins(2, (22,)), WheelPins(3, (23,)), WheelPins(5, (24,)), WheelPins(6, (25,))]
    if len(wheels) != 4:
        raise SpecError(t.field("wheels"), f"expected 4 [[board.wheels]] entries (wheels 1..4), got {len(wheels)}")
    return Board(
        name=t.choice("name", ("megaADK",), "megaADK"),
        baud=t.integer("baud", 115200, minimum=300, maximum=2_000_000),
        pwm_frequency_hz=t.positive("pwm_frequency_hz", 490.0),
        wheels=tuple(wheels),
        telemetry_diag_every=t.integer("telemetry_diag_every", 0, minimum=0),
    )


# ---------------------------------------------------------------------------- robustness
@dataclass(frozen=True)
class Distribution:
    """How one quantity of a robustness study is drawn.

    ``shape``: ``"uniform"`` (a factor on the nominal value, uniform on ``1 +- spread``),
    ``"normal"`` (a factor ``1 + spread N(0, 1)``, redrawn beyond ``+-3 spread``), ``"range"``
    (the value itself, uniform on ``[low, high]``), ``"choice"`` (one of ``values``, equally
    likely). ``relative`` says whether the nominal value multiplies the draw.
    """

    shape: str
    spread: float = 0.0
    low: float = 0.0
    high: float = 0.0
    values: tuple[float, ...] = ()

    @property
    def relative(self) -> bool:
        return self.shape in ("uniform", "normal")

    def support(self, nominal: float) -> tuple[float, float]:
        """The smallest and largest value a draw can take, for the nominal value ``nominal``."""
        if self.shape == "uniform":
            ends = (nominal * (1.0 - self.spread), nominal * (1.0 + self.spread))
        elif self.shape == "normal":
            ends = (nominal * (1.0 - 3.0 * self.spread), nominal * (1.0 + 3.0 * self.spread))
        elif self.shape == "range":
            ends = (self.low, self.high)
        else:
            ends = (min(self.values), max(self.values))
        return (min(ends), max(ends))

    def describe(self) -> str:
        """In words, for the spec reference: ``uniform 1 +- 0.2``, ``one of 0, 1``, ..."""
        if self.shape in ("uniform", "normal"):
            return f"{self.shape} 1 ± {self.spread:g}" if self.spread else "nominal"
        if self.shape == "range":
            return f"uniform on [{self.low:g}, {self.high:g}]"
        return "one of " + ", ".join(f"{v:g}" for v in self.values)


@dataclass(frozen=True)
class Robustness:
    """The ``[robustness]`` table: what a robustness study varies (``arssmc robustness``).

    Robot and supply quantities (the plant's; the controller keeps the spec's values):
    ``mass_kg``, ``inertia_kgm2``, ``friction`` (each of x, y, z drawn apart),
    ``alpha_n_per_v``, ``beta_kg_per_s`` (motor constants), ``wheel_radius_m``,
    ``supply_voltage_v``. Conditions: ``sensor_noise`` (a factor on the spec's noise
    deviations; every sample has its own noise stream), ``latency_periods`` (whole control
    periods), ``output_delay_periods`` (periods until new voltages act), ``disturbances`` (the
    scenarios a sample draws from: ``"spec"``, the spec's, or ``"none"``), ``f_ex_n`` (a factor
    on the external force). ``failure_error_m``: a run fails when a tracking error exceeds it
    (m, and rad for phi) or it diverges.
    """

    mass_kg: Distribution = Distribution("uniform", 0.2)
    inertia_kgm2: Distribution = Distribution("uniform", 0.2)
    friction: Distribution = Distribution("uniform", 0.2)
    alpha_n_per_v: Distribution = Distribution("uniform", 0.2)
    beta_kg_per_s: Distribution = Distribution("uniform", 0.2)
    wheel_radius_m: Distribution = Distribution("uniform", 0.2)
    supply_voltage_v: Distribution = Distribution("uniform", 0.0)
    sensor_noise: Distribution = Distribution("uniform", 0.0)
    latency_periods: Distribution = Distribution("choice", values=(0.0,))
    output_delay_periods: Distribution = Distribution("choice", values=(0.0,))
    disturbances: tuple[str, ...] = ("spec",)
    f_ex_n: Distribution = Distribution("uniform", 0.0)
    failure_error_m: float = 0.1


# the robot parameters a bare ``--spread S`` sets
ROBUSTNESS_PARAMETERS = ("mass_kg", "inertia_kgm2", "friction", "alpha_n_per_v", "beta_kg_per_s",
                         "wheel_radius_m")
# relative quantities: field -> (physical lower bound, bound excluded, unit)
_ROBUSTNESS_FIELDS = {
    "mass_kg": (0.0, True, "kg"), "inertia_kgm2": (0.0, True, "kg m^2"), "friction": (0.0, False, "N s/m"),
    "alpha_n_per_v": (0.0, True, "N/V"), "beta_kg_per_s": (0.0, True, "kg/s"),
    "wheel_radius_m": (0.0, True, "m"), "supply_voltage_v": (0.0, True, "V"),
    "sensor_noise": (0.0, False, "x the spec's noise"), "f_ex_n": (-math.inf, False, "x the spec's F_ex"),
}
DISTURBANCE_SCENARIOS = ("spec", "none")


def robustness_nominals(spec: "Spec") -> dict[str, tuple[float, ...]]:
    """The nominal values each relative distribution of :class:`Robustness` multiplies."""
    r = spec.robot
    return {"mass_kg": (r.mass_kg,), "inertia_kgm2": (r.inertia_kgm2,),
            "friction": (r.friction_x, r.friction_y, r.friction_z), "alpha_n_per_v": (r.alpha_n_per_v,),
            "beta_kg_per_s": (r.beta_kg_per_s,), "wheel_radius_m": (r.wheel_radius_m,),
            "supply_voltage_v": (spec.supply.voltage_v,), "sensor_noise": (1.0,), "f_ex_n": (1.0,)}


def parse_robustness(t: "_Reader", spec: "Spec", base: Robustness | None = None) -> Robustness:
    """Validate a ``[robustness]`` table (or the ``--spread`` items, with ``base``) for ``spec``.

    Every quantity is a number (a relative spread: uniform on ``1 +- s``), a table
    ``{spread = s, shape = "uniform" | "normal"}`` or ``{min = a, max = b}`` (absolute), or a
    list of values (a choice). A distribution that can give a non-physical value (a mass of 0
    or less, a negative friction, ...) is refused with the field named.
    """
    _known(t, set(_ROBUSTNESS_FIELDS) | {"latency_periods", "output_delay_periods", "disturbances",
                                         "failure_error_m"})
    base = base or Robustness(latency_periods=Distribution(
        "choice", values=(float(spec.sensor.latency_periods),)))
    nominals = robustness_nominals(spec)
    values: dict[str, Any] = {}
    for name, (lower, strict, unit) in _ROBUSTNESS_FIELDS.items():
        if name not in t.doc:
            continue
        d = _distribution(t, name)
        for nom in nominals[name]:
            lo, _ = d.support(nom if d.relative else 1.0)
            if lo < lower or (strict and lo <= lower):
                what = (f"{nom:g} x (1 - {3 * d.spread if d.shape == 'normal' else d.spread:g})"
                        if d.relative else "its lowest value")
                raise SpecError(t.field(name), f"the distribution reaches {name} = {lo:g} {unit} "
                                               f"({what}); expected a value {'>' if strict else '>='} "
                                               f"{lower:g}".replace(" ;", ";"))
        values[name] = d
    if "latency_periods" in t.doc:
        d = _distribution(t, "latency_periods", absolute=True)
        lo, hi = d.support(1.0)
        if lo < 0 or hi > 100 or (d.shape == "choice" and any(v != int(v) for v in d.values)):
            raise SpecError(t.field("latency_periods"), f"expected whole periods 0 .. 100, got "
                                                         f"{t.doc['latency_periods']!r}")
        values["latency_periods"] = d
    if "output_delay_periods" in t.doc:
        d = _distribution(t, "output_delay_periods", absolute=True)
        lo, hi = d.support(1.0)
        if lo < 0 or hi > 10:
            raise SpecError(t.field("output_delay_periods"), f"expected periods in 0 .. 10, got "
                                                              f"{t.doc['output_delay_periods']!r}")
        values["output_delay_periods"] = d
    if "disturbances" in t.doc:
        v = t.doc["disturbances"]
        items = [v] if isinstance(v, str) else v
        if (not isinstance(items, list) or not items
                or not all(isinstance(x, str) and x in DISTURBANCE_SCENARIOS for x in items)):
            raise SpecError(t.field("disturbances"), f"expected a list of {', '.join(DISTURBANCE_SCENARIOS)}, "
                                                      f"got {v!r}")
        values["disturbances"] = tuple(dict.fromkeys(items))
    if "failure_error_m" in t.doc:
        values["failure_error_m"] = t.positive("failure_error_m")
    for f in fields(Robustness):  # for the spec reference: every field and its default
        default = getattr(base, f.name)
        kind = {"disturbances": "list", "failure_error_m": "number"}.get(f.name, "distribution")
        t._note(f.name, kind, default.describe() if isinstance(default, Distribution) else default,
                "> 0" if f.name == "failure_error_m" else "")
    return replace(base, **values)


def _distribution(t: "_Reader", name: str, absolute: bool = False) -> Distribution:
    """One quantity of a robustness table (see :func:`parse_robustness`); ``absolute``: a bare
    number is the value itself, not a spread."""
    v = t.doc[name]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        x = t.number(name)
        if absolute:
            return Distribution("choice", values=(x,))
        if x < 0:
            raise SpecError(t.field(name), f"expected a relative spread >= 0, got {x:g}")
        return Distribution("uniform", x)
    if isinstance(v, list):
        if not v or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                            for x in v):
            raise SpecError(t.field(name), f"expected a non-empty list of finite numbers, got {v!r}")
        return Distribution("choice", values=tuple(float(x) for x in v))
    if isinstance(v, dict):
        d = t.table(name)
        if "spread" in d.doc and not absolute:
            _known(d, {"spread", "shape"})
            s = d.nonnegative("spread")
            return Distribution(d.choice("shape", ("uniform", "normal"), "uniform"), s)
        _known(d, {"min", "max"})
        lo, hi = d.number("min"), d.number("max")
        if hi < lo:
            raise SpecError(d.field("max"), f"expected >= min = {lo:g}, got {hi:g}")
        return Distribution("range", low=lo, high=hi)
    raise SpecError(t.field(name), "expected a spread, a {spread = S} or {min = A, max = B} table, "
                                   f"or a list of values, got {v!r}")


# ---------------------------------------------------------------------------- reader
_REQUIRED = object()


@dataclass(frozen=True)
class FieldInfo:
    """One spec field as the validation reads it: type, constraint, default."""

    path: str  # dotted, e.g. "controller.rate_hz" or "board.wheels[0].pwm"
    kind: str  # "number", "integer", "string", "boolean", "choice", "vec3"
    constraint: str  # e.g. "> 0", "one of: freeze, none", "" for none
    required: bool
    default: Any  # None when required or when the default is computed


class _Reader:
    """Typed access to one TOML table, with errors that name the dotted field. With a
    ``record`` dict, every field read is noted there (:class:`FieldInfo`)."""

    def __init__(self, doc: Any, path: str, record: dict[str, FieldInfo] | None = None):
        if not isinstance(doc, dict):
            raise SpecError(path or "spec", f"expected a table, got {type(doc).__name__}")
        self.doc = doc
        self.path = path
        self.record = record

    def _note(self, key: str, kind: str, default: Any, constraint: str = "") -> None:
        if self.record is not None:
            required = default is _REQUIRED
            self.record[self.field(key)] = FieldInfo(
                self.field(key), kind, constraint, required, None if required else default)

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def table(self, key: str, optional: bool = False) -> "_Reader":
        if key not in self.doc:
            if optional:
                return _Reader({}, self.field(key), self.record)
            raise SpecError(self.field(key), "required table is missing")
        return _Reader(self.doc[key], self.field(key), self.record)

    def array_of_tables(self, key: str) -> list["_Reader"]:
        items = self.doc.get(key, [])
        if not isinstance(items, list):
            raise SpecError(self.field(key), f"expected an array of tables, got {type(items).__name__}")
        return [_Reader(it, f"{self.field(key)}[{i}]", self.record) for i, it in enumerate(items)]

    def _get(self, key: str, default: Any) -> Any:
        if key in self.doc:
            return self.doc[key]
        if default is _REQUIRED:
            raise SpecError(self.field(key), "required field is missing")
        return default

    def number(self, key: str, default: Any = _REQUIRED, allow_inf: bool = False) -> float:
        self._note(key, "number", default, "finite or inf" if allow_inf else "finite")
        if key not in self.doc:
            return self._get(key, default)
        v = self.doc[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SpecError(self.field(key), f"expected a number, got {v!r}")
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise SpecError(self.field(key), f"expected a finite number, got {v!r}")
        return float(v)

    def positive(self, key: str, default: Any = _REQUIRED) -> float:
        v = self.number(key, default)
        self._note(key, "number", default, "> 0")
        if key in self.doc:
            _check_positive(self.field(key), v)
        return v

    def nonnegative(self, key: str, default: Any = _REQUIRED) -> float:
        v = self.number(key, default)
        self._note(key, "number", default, ">= 0")
        if key in self.doc and v < 0:
            raise SpecError(self.field(key), f"expected a number >= 0, got {v:g}")
        return v

    def integer(self, key: str, default: Any = _REQUIRED, minimum: int | None = None,
                maximum: int | None = None) -> int:
        bounds = [f">= {minimum}" if minimum is not None else "", f"<= {maximum}" if maximum is not None else ""]
        self._note(key, "integer", default, ", ".join(b for b in bounds if b))
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise SpecError(self.field(key), f"expected an integer, got {v!r}")
        if minimum is not None and v < minimum:
            raise SpecError(self.field(key), f"expected an integer >= {minimum}, got {v}")
        if maximum is not None and v > maximum:
            raise SpecError(self.field(key), f"expected an integer <= {maximum}, got {v}")
        return v

    def string(self, key: str, default: Any = _REQUIRED) -> str:
        self._note(key, "string", default)
        v = self._get(key, default)
        if not isinstance(v, str):
            raise SpecError(self.field(key), f"expected a string, got {v!r}")
        return v

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        self._note(key, "boolean", default)
        v = self._get(key, default)
        if not isinstance(v, bool):
            raise SpecError(self.field(key), f"expected true or false, got {v!r}")
        return v

    def choice(self, key: str, options: tuple[str, ...], default: Any = _REQUIRED) -> str:
        v = self.string(key, default)
        self._note(key, "choice", default, "one of: " + ", ".join(options))
        if v not in options:
            raise SpecError(self.field(key), f"expected one of {', '.join(options)}, got {v!r}")
        return v

    def vec3(self, key: str, positive: bool = False, minimum: float | None = None,
             allow_inf: bool = False, default: Any = _REQUIRED) -> Vec3:
        """A number (broadcast to the three axes) or a list of 3; ``default`` (a 3-tuple) when
        the field is absent."""
        limits = "> 0" if positive else (f">= {minimum:g}" if minimum is not None else "")
        self._note(key, "vec3", default, limits + (", inf allowed" if allow_inf else ""))
        if key not in self.doc and default is not _REQUIRED:
            return default
        v = self._get(key, _REQUIRED)
        items = [v, v, v] if isinstance(v, (int, float)) and not isinstance(v, bool) else v
        if not isinstance(items, list) or len(items) != 3:
            raise SpecError(self.field(key), f"expected a number or a list of 3 numbers (x, y, phi), got {v!r}")
        out = []
        for i, x in enumerate(items):
            name = f"{self.field(key)}[{i}]"
            if isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x):
                raise SpecError(name, f"expected a number, got {x!r}")
            if math.isinf(x) and not allow_inf:
                raise SpecError(name, f"expected a finite number, got {x!r}")
            if positive and not x > 0:
                raise SpecError(name, f"expected a number > 0, got {x:g}")
            if minimum is not None and x < minimum:
                raise SpecError(name, f"expected a number >= {minimum:g}, got {x:g}")
            out.append(float(x))
        return (out[0], out[1], out[2])


MAX_RATE_HZ = 65535  # the HELLO frame's u16


def check_control_rate(name: str, rate_hz: float) -> None:
    """The control rates every command accepts: those the firmware can run, a whole number
    of Hz in 1..65535 whose period is a whole number of microseconds (so it also divides the
    16 MHz clock). The model, the rig and the generator refuse the same rates."""
    if abs(rate_hz - round(rate_hz)) > 1e-9 or not 1 <= round(rate_hz) <= MAX_RATE_HZ:
        raise SpecError(name, f"expected a whole number of Hz in 1..{MAX_RATE_HZ} (the firmware's "
                              f"range), got {rate_hz:g}")
    period_us = 1e6 / round(rate_hz)
    if abs(period_us - round(period_us)) > 1e-6:
        raise SpecError(name, f"expected a rate whose period is a whole number of microseconds "
                              f"(a divisor of 1000000), got {rate_hz:g} Hz ({period_us:g} us)")


def _check_positive(name: str, v: float) -> None:
    if not v > 0:
        raise SpecError(name, f"expected a number > 0, got {v:g}")


def _known(t: _Reader, allowed: set[str]) -> None:
    for key in sorted(t.doc):
        if key not in allowed:
            raise SpecError(t.field(key), f"unknown field; expected one of {', '.join(sorted(allowed))}")


GATE_SPEED_FACTOR = 2.0  # the pose gate allows twice the robot's top speed
GATE_MARGIN_M = 0.05  # plus this, and six noise standard deviations and one quantum
GATE_MARGIN_RAD = 0.1
GATE_NOISE_SIGMAS = 6.0


def top_speeds(spec: "Spec") -> tuple[float, float]:
    """``(v_max m/s, w_max rad/s)``: the fastest the robot can move on the supply voltage.

    A wheel's rim speed settles where the motor force ``alpha V`` meets the back-EMF force
    ``beta v`` (friction only lowers it): ``v_rim <= alpha V / beta``; Mecanum kinematics bound
    each body speed by it, ``|vx|, |vy| <= v_rim`` and ``|wz| <= v_rim / (half_length + half_width)``.
    """
    r = spec.robot
    v = r.alpha_n_per_v * spec.supply.voltage_v / r.beta_kg_per_s
    return v, v / (r.half_length_m + r.half_width_m)


def pose_gate_limits(spec: "Spec") -> tuple[float, float, float, float]:
    """``(xy per period m, xy margin m, phi per period rad, phi margin rad)``: the board takes a
    pose only when each of x, y moved at most ``n per_period + margin`` from the last one used
    (or its prediction), n the periods since then; per period = 2 x top speed x h (:func:`top_speeds`),
    margin = a fixed allowance + 6 sigma of the sensor noise + one quantum."""
    v, w = top_speeds(spec)
    h = spec.controller.period_s
    sn = spec.sensor
    xy_margin = GATE_MARGIN_M + GATE_NOISE_SIGMAS * sn.position_noise_m + sn.position_quantum_m
    phi_margin = GATE_MARGIN_RAD + GATE_NOISE_SIGMAS * sn.angle_noise_rad + sn.angle_quantum_rad
    return GATE_SPEED_FACTOR * v * h, xy_margin, GATE_SPEED_FACTOR * w * h, phi_margin
