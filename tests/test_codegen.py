"""The firmware generator: banners, determinism, version lock, constants, host compile.

Unit tier (no marker) for everything that only renders; ``sil`` for the tests that compile
the generated C++ with the host g++ (``-Wall -Wextra -Werror``) and run it.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import select
import shutil
import subprocess
import sys
import termios
import time
import tty
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from arssmc.core.controllers import make_controller
from arssmc.core.errors import SpecError
from arssmc.core.estimator import VelocityEstimator
from arssmc.core.scenario import Disturbances
from arssmc.core.spec import load_spec
from arssmc.core.trajectory import load_trajectory
from arssmc_codegen import __version__ as GEN_VERSION
from arssmc_codegen.generate import RUNTIME_DEST, generate, generated_files, runtime_digest
from arssmc_codegen.literals import c_float, parse_c_float
from arssmc_codegen.reftable import compile_table
from arssmc_codegen.model import (RUNTIME_DIR, build_model, last_tick_at_or_before, pwm_scale_fields,
                                  runtime_version)
from arssmc_codegen.render import file_pairs, render

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "profiles" / "paper.toml"
KINDS = ("arssmc", "arsmc", "pid")
AXES = ("X", "Y", "PHI")
needs_gxx = pytest.mark.skipif(shutil.which("g++") is None, reason="no host g++ on PATH")


@pytest.fixture(scope="module")
def spec():
    return load_spec(PAPER)


@pytest.fixture(scope="module")
def paper_files(spec):
    return generated_files(build_model(spec))


def parse_defines(text: str) -> dict[str, str]:
    out = {}
    for m in re.finditer(r"^#define (\w+) (.+?)(?: /\*.*\*/)?$", text, re.MULTILINE):
        out[m.group(1)] = m.group(2).strip()
    return out


def _num(text: str):
    text = text.strip()
    if text.startswith("{"):
        return tuple(_num(t) for t in text.strip("{} ").split(","))
    if re.fullmatch(r"\d+u?l?", text):
        return int(text.rstrip("ul"))
    if re.fullmatch(r"0x[0-9a-f]+ul?", text):
        return int(text[2:].rstrip("ul"), 16)
    return parse_c_float(text)


# ----------------------------------------------------------------------------- literals
@pytest.mark.parametrize("x", [0.3, 1.0, 2000.0, 5e-4, 1.25e-7, 12.566370614359172, 1e10,
                               -0.8, 34.48275862068966, 0.0])
def test_float_literals_round_trip(x):
    lit = c_float(x)
    assert lit.endswith("f") or lit.endswith("f)")
    assert parse_c_float(lit) == float(np.float32(x))
    assert c_float(math.inf) == "CTL_INF"


def test_tick_of_a_corner_follows_the_sim_clock():
    # sample k is at t = k / rate; the corner at 20 s belongs to the left segment
    assert last_tick_at_or_before(20.0, 2000.0) == 40000
    assert last_tick_at_or_before(41.2, 200.0) == 8240
    assert last_tick_at_or_before(0.0, 200.0) == 0
    for rate in (200.0, 500.0, 2000.0, 333.0):
        for t1 in (0.1, 7.3, 41.2, 99.999):
            k = last_tick_at_or_before(t1, rate)
            assert k / rate <= t1 < (k + 1) / rate


# ----------------------------------------------------------------------------- layout + banners
def test_project_layout(paper_files):
    assert sorted(paper_files) == [
        "README.md", "arssmc_project.json", "platformio.ini", "src/config.h",
        "src/control_core.cpp", "src/control_core.h", "src/control_law.h",
        "src/main.cpp", "src/protocol_messages.h", "src/reference.h"]


def test_banner_on_every_generated_file(spec, paper_files):
    model = build_model(spec)
    templates = dict((out, tpl) for tpl, out in file_pairs(model))
    for path, text in paper_files.items():
        head = "\n".join(text.splitlines()[:8])
        assert "do not edit" in head, path
        assert f"arssmc_codegen {GEN_VERSION}" in head, path
        if path in templates:  # ours (the protocol header carries the protocol file's hash)
            assert templates[path] in head, path
            assert spec.sha256 in head and "'paper'" in head, path


def test_no_timestamps_or_machine_paths(paper_files):
    date = re.compile(r"\b(19|20)\d\d-\d\d-\d\d\b|\b\d\d:\d\d:\d\d\b|\b(Mon|Tue|Wed|Thu|Fri|Sat|Sun),? ")
    for path, text in paper_files.items():
        assert not date.search(text), (path, date.search(text))
        assert str(ROOT) not in text and "/tmp/" not in text, path
        assert "\r" not in text and text.endswith("\n"), path


def test_platformio_ini_is_the_standard_one(paper_files):
    ini = paper_files["platformio.ini"]
    for line in ("[platformio]", "default_envs = megaADK", "[env:megaADK]", "platform = atmelavr",
                 "board = megaADK", "framework = arduino", "build_src_flags = -Wall -Wextra -Werror",
                 "monitor_speed = 115200", "upload_speed = 115200", "[env:host]", "platform = native"):
        assert line in ini.splitlines(), line
    assert "@" not in ini  # no pinned platform version
    assert "platform_packages" not in ini


def test_version_lock(paper_files):
    n = runtime_version()
    main = paper_files["src/main.cpp"]
    assert f"#if ARSSMC_RT_VERSION != {n}\n#error \"runtime/generator version mismatch: regenerate\"" in main
    assert '#include "arssmc_rt.h"' in main
    assert parse_defines(paper_files["src/config.h"])["CTL_RT_VERSION_REQUIRED"] == str(n)
    assert f"ARSSMC_RT_VERSION != {n}" in paper_files["src/protocol_messages.h"]


CORE_RUNTIME = ROOT / "firmware" / "include"  # the control core's static parts: ctl_*.h


def _core_runtime() -> dict[str, str]:
    return {p.name: p.read_text(encoding="utf-8") for p in sorted(CORE_RUNTIME.glob("ctl_*.h"))}


def test_core_is_pure(paper_files):
    runtime = _core_runtime()
    assert {"ctl_core.h", "ctl_float32.h", "ctl_phases.h", "ctl_step.h", "ctl_law_arssmc.h"} <= set(runtime)
    texts = {path: paper_files[path] for path in ("src/control_core.cpp", "src/control_core.h",
                                                  "src/control_law.h", "src/reference.h", "src/config.h")}
    texts.update({f"firmware/include/{name}": text for name, text in runtime.items()})
    for path, text in texts.items():
        includes = re.findall(r'^#include [<"]([^>"]+)[>"]', text, re.MULTILINE)
        assert set(includes) <= {"stdint.h", "math.h", "string.h", "avr/pgmspace.h", "config.h",
                                 "control_core.h", "control_law.h", "reference.h", *runtime}, (path, includes)
        assert "double" not in re.sub(r"/\*.*?\*/", "", text, flags=re.S), path
    # float literals only: no bare 1.0 / 2e3 double constants in the C++ code
    for path, text in texts.items():
        if path == "src/control_core.h":
            continue
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        code = re.sub(r'"[^"\n]*"', "", code)
        code = re.sub(r'R"ASM\(.*?\)ASM"', "", code, flags=re.S)  # assembler text
        for m in re.finditer(r"(?<![\w.])(\d+\.\d*(?:e[-+]?\d+)?|\d+e[-+]?\d+)(?![\w.])", code):
            raise AssertionError(f"{path}: double literal {m.group(0)!r}")


def test_generated_core_includes_the_runtime_parts(paper_files):
    runtime = _core_runtime()
    core = paper_files["src/control_core.cpp"] + paper_files["src/control_core.h"] + paper_files["src/control_law.h"]
    used = set(re.findall(r'^#include "(ctl_[a-z0-9_]+\.h)"', core, re.MULTILINE))
    assert used and used <= set(runtime), used
    assert '#include "ctl_law_arssmc.h"' in paper_files["src/control_law.h"]


def test_main_marks_every_phase(paper_files):
    main = paper_files["src/main.cpp"]
    assert main.rstrip().endswith('#include "rt_app.h"')  # the board application, marks and all
    app = (ROOT / "firmware" / "include" / "rt_app.h").read_text()
    for name in ("STEP", "DECODE", "ESTIMATOR", "REFERENCE", "LAW", "HEUN", "PWM", "TELEMETRY"):
        assert f"rt_hal_mark_begin(CTL_PHASE_{name})" in app
        assert f"rt_hal_mark_end(CTL_PHASE_{name})" in app
    for text in (main, app):
        assert text.count("cosf(") + text.count("sinf(") == 0  # the core does the trig
    runtime = _core_runtime()
    core = paper_files["src/control_core.cpp"] + "".join(runtime.values())
    assert core.count("cosf(") + core.count("sinf(") == 0  # its own polynomial, not libm's
    # one sin/cos pair of phi per step (ctl_law); the figure eight needs none (Taylor table)
    phases = runtime["ctl_phases.h"]
    law = phases[phases.index("void ctl_law("):]
    assert law.count("ctl_sincos(") == 1
    ref = paper_files["src/reference.h"] + (RUNTIME_DIR / "include" / "ctl_reftable_eval.h").read_text()
    code = re.sub(r"/\*.*?\*/", "", ref[ref.index("reference_eval("):], flags=re.DOTALL)
    assert ref.count("ctl_sincos(") == 0 and "/" not in code  # and no division


def test_pwm_mode_and_frequency_explicit(paper_files):
    main = paper_files["src/main.cpp"]
    for t in (3, 4):
        assert f"TCCR{t}A = (uint8_t)((TCCR{t}A & 0xfcu) | 0x01u);" in main
        assert f"TCCR{t}B = (uint8_t)((TCCR{t}B & 0xe0u) | 0x03u);" in main
    assert "prescaler 64 -> 490.2 Hz" in main
    assert "TCCR0" not in main and "TCCR1" not in main


# ----------------------------------------------------------------------------- determinism
_GEN_SCRIPT = """
import sys
from arssmc_codegen.generate import generate
for kind in ("arssmc", "pid"):
    for traj in ("I", "II"):
        generate(sys.argv[1], f"{sys.argv[2]}/{kind}-{traj}", kind, traj)
"""


def test_same_spec_same_bytes_across_processes(tmp_path):
    outs = []
    for i, seed in enumerate(("1", "12345")):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        out = tmp_path / f"run{i}"
        subprocess.run([sys.executable, "-c", _GEN_SCRIPT, str(PAPER), str(out)], check=True, env=env,
                       cwd=tmp_path)
        outs.append(out)
    a = {p.relative_to(outs[0]).as_posix(): p.read_bytes() for p in sorted(outs[0].rglob("*")) if p.is_file()}
    b = {p.relative_to(outs[1]).as_posix(): p.read_bytes() for p in sorted(outs[1].rglob("*")) if p.is_file()}
    assert sorted(a) == sorted(b) and len(a) > 40
    diff = [k for k in a if a[k] != b[k]]
    assert not diff, diff


def test_regenerate_rewrites_nothing(tmp_path, spec):
    generate(spec, tmp_path)
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    time.sleep(0.01)
    generate(spec, tmp_path)
    assert stamps == {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}


def test_runtime_copied_whole(tmp_path, spec):
    res = generate(spec, tmp_path)
    digest = runtime_digest()
    assert sorted(res.runtime) == sorted(digest)
    assert any(p.endswith("arssmc_rt.h") for p in digest)
    stale = tmp_path / RUNTIME_DEST / "src" / "rt_old.cpp"
    stale.write_text("int old;\n")
    generate(spec, tmp_path)
    assert not stale.exists()


def test_regenerate_removes_generated_files_no_longer_generated(tmp_path, spec):
    """A src/ file with the generator's banner that the generator no longer writes (the float
    routines, now in the runtime) goes; a user's own source in src/ stays."""
    generate(spec, tmp_path)
    old = tmp_path / "src" / "ctl_fastfp.S"
    old.write_text("/*\n * src/ctl_fastfp.S\n * generated by arssmc_codegen 0.1.0 from template "
                   "ctl_fastfp.S.j2\n */\n")
    mine = tmp_path / "src" / "user_extra.cpp"
    mine.write_text("int user_extra;\n")
    generate(spec, tmp_path)
    assert not old.exists()
    assert mine.read_text() == "int user_extra;\n"
    assert (tmp_path / RUNTIME_DEST / "src" / "ctl_fastfp.S").is_file()


# ----------------------------------------------------------------------------- constants
def _reference_constants(spec, kind, traj_name):
    dist = Disturbances(spec.experiment.disturbance, traj_name)
    gains = spec.controller.gains_for(kind, traj_name)
    ctl = make_controller(kind, gains, spec.robot, spec.supply, spec.controller.anti_windup,
                          spec.controller.period_s, np.float32, dist.psi_rad, dist.lever_m)
    return ctl.constants


def _rounding_carries(sig: int) -> bool:
    """Whether some M sig (M a 24-bit significand), normalized to [2^31, 2^32), rounds to
    nearest even up out of 24 bits: every M, by brute force."""
    m = np.arange(2 ** 23, 2 ** 24, dtype=np.uint64)
    p = m * np.uint64(sig)
    p = np.where(p < 2 ** 31, p << np.uint64(1), p)
    low, top = p & np.uint64(0xFF), p >> np.uint64(8)
    up = (low > 128) | ((low == 128) & (top & np.uint64(1) == 1))
    return bool(np.any(up & (top == 0xFFFFFF)))


@pytest.mark.parametrize("vmax, fields", [
    (12.0, (170, 121)), (24.0, (170, 122)), (5.0, (204, 120)), (15.0, (136, 121)), (8.5, (240, 121)),
    (7.4, None), (11.1, None), (400.0, None),  # 255 / V needs more than 8 significand bits
    (255.0 / 173.0, None), (255.0 / 129.0, None)])  # 173, 129: M sig can round up out of 24 bits
def test_pwm_scale_fields_choose_the_integer_duty(spec, vmax, fields):
    """The duty is computed in integers (CTL_PWM_INT, CTL_PWM_SIG, CTL_PWM_EU_MIN) exactly when
    float32(255 / V) is CTL_PWM_SIG 2^(118 - CTL_PWM_EU_MIN) with CTL_PWM_SIG in 128..255 and
    no product M CTL_PWM_SIG rounds up out of 24 bits (brute force over M)."""
    s32 = np.float32(255.0 / vmax)
    bits = int(np.array(s32).view(np.uint32))
    sig = 0x80 | (bits >> 16) & 0x7F
    short = bits & 0xFFFF == 0
    assert pwm_scale_fields(vmax) == fields
    assert (fields is not None) == (short and not _rounding_carries(sig))
    if fields is not None:
        assert fields[0] * 2.0 ** (118 - fields[1]) == float(s32)
    d = parse_defines(render(build_model(replace(spec, supply=replace(spec.supply, voltage_v=vmax))))
                      ["src/config.h"])
    assert d["CTL_PWM_INT"] == ("1" if fields else "0")
    assert (d.get("CTL_PWM_SIG"), d.get("CTL_PWM_EU_MIN")) == (
        (f"{fields[0]}u", f"{fields[1]}u") if fields else (None, None))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("traj", ("I", "II"))
def test_every_constant_matches_the_python_reference(spec, kind, traj):
    """config.h against independently computed values: the float32 reference controller's own
    folded constants, the estimator's, the spec's and the trajectory's."""
    files = render(build_model(spec, kind, traj))
    d = {k: _num(v) for k, v in parse_defines(files["src/config.h"]).items()
         if not v.startswith('"') and k not in ("CTL_INF",)}
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    ref = _reference_constants(spec, kind, traj)
    # gains, per axis, exactly the float32 of the reference's float64 constants (its float32
    # path, the firmware's arithmetic)
    names = {
        "arssmc": {"kp_over_kd": "KP_OVER_KD", "kih2_over_kd": "KIH2_OVER_KD", "kaph2": "KAPH2",
                   "c_kp_over_kd": "C_KP_OVER_KD", "c_kp_over_kd_drag": "C_KP_OVER_KD_DRAG", "c_over_h2": "C_OVER_H2",
                   "c_h2_rho_h2_kd3": "C_H2_RHO_H2_KD3",
                   "c_h2_gamma_over_delta_kd2": "C_H2_GAMMA_OVER_DELTA_KD2", "delta_over_kd": "DELTA_OVER_KD",
                   "c_kd_lambda_max_h": "C_KD_LAMBDA_MAX_H", "c_kd_mu_max_over_delta": "C_KD_MU_MAX_OVER_DELTA",
                   "c_kd_lambda0_h": "C_KD_LAMBDA0_H", "c_kd_mu0_over_delta": "C_KD_MU0_OVER_DELTA",
                   "c_scale": "C_SCALE", "kd_h": "KD_H", "kd": "KD", "inv_c_kd_h": "INV_C_KD_H",
                   "delta_over_c_kd": "DELTA_OVER_C_KD", "c_kd_lambda_min_h": "C_KD_LAMBDA_MIN_H",
                   "sigma_max_over_h_kd": "SIGMA_MAX_OVER_H_KD", "error_max": "ERROR_MAX", "h_leakage": "H_LEAKAGE"},
        "arsmc": {"kp_over_kd": "KP_OVER_KD", "kih2_over_kd": "KIH2_OVER_KD", "c_kp_over_kd": "C_KP_OVER_KD",
                  "c_kp_over_kd_drag": "C_KP_OVER_KD_DRAG",
                  "c_ki_over_kd": "C_KI_OVER_KD", "c_kd_lam": "C_KD_LAM", "lam": "LAM",
                  "c_h2_gamma_over_delta_kd2": "C_H2_GAMMA_OVER_DELTA_KD2", "delta_over_kd": "DELTA_OVER_KD",
                  "c_kd_mu_max_over_delta": "C_KD_MU_MAX_OVER_DELTA", "c_kd_mu0_over_delta": "C_KD_MU0_OVER_DELTA",
                  "c_scale": "C_SCALE", "kd": "KD", "delta_over_c_kd": "DELTA_OVER_C_KD", "error_max": "ERROR_MAX",
                  "ki_integral_max_over_kd": "KI_INTEGRAL_MAX_OVER_KD", "h_leakage": "H_LEAKAGE",
                  "kd_over_ki": "KD_OVER_KI"},
        "pid": {"kp_scaled": "KP_SCALED", "kd_scaled": "KD_SCALED", "kih2_scaled": "KIH2_SCALED",
                "integral_error_max": "INTEGRAL_ERROR_MAX", "ki_integral_max_scaled": "KI_INTEGRAL_MAX_SCALED",
                "inv_c_ki": "INV_C_KI"},
    }[kind]
    bounds = {"arssmc": ("SIGMA_MAX_OVER_H_KD", "ERROR_MAX"), "arsmc": ("ERROR_MAX", "KI_INTEGRAL_MAX_OVER_KD"),
              "pid": ("INTEGRAL_ERROR_MAX", "KI_INTEGRAL_MAX_SCALED")}[kind]
    for rname, cname in names.items():
        for i, ax in enumerate(AXES):
            assert d[f"CTL_{cname}_{ax}"] == f32(ref[rname][i]), (cname, ax)
    per_axis = {k[:-len("_PHI")] for k in d if k.endswith("_PHI")}  # every per-axis constant
    assert per_axis == ({f"CTL_{c}" for c in names.values()} | ({"CTL_DELTA_BITS"} if kind != "pid" else set())
                        | {f"CTL_{c}_BITS" for c in bounds})
    for c in bounds:  # the bit patterns of the magnitude bounds
        for ax in AXES:
            assert d[f"CTL_{c}_BITS_{ax}"] == int(np.array(np.float32(d[f"CTL_{c}_{ax}"])).view(np.uint32))
    if kind != "pid":
        for i, ax in enumerate(AXES):
            bits = int(np.array(np.float32(ref["delta_over_kd"][i])).view(np.uint32))
            assert d[f"CTL_DELTA_BITS_{ax}"] == bits
    for rname in ("kfx", "kfy", "kfz", "kcx", "ksy", "kpsi", "ku", "kr",
                  "kfx_u", "kfy_u", "kfz_r", "kcx_u", "ksy_u", "kpsi_r"):
        assert d[f"CTL_{rname.upper()}"] == f32(ref[rname]), rname
    assert d["CTL_KF_ISOTROPIC"] == (f32(ref["kfx_u"]) == f32(ref["kfy_u"]))
    assert d["CTL_KCX_NONZERO"] == (f32(ref["kcx_u"]) != 0) and d["CTL_KSY_NONZERO"] == (f32(ref["ksy_u"]) != 0)
    assert d["CTL_KPSI_NONZERO"] == (f32(ref["kpsi_r"]) != 0)
    # the firmware's sin/cos: coefficients and reduction tables from arssmc.core.controllers
    from arssmc.core import controllers as C
    assert [d[f"CTL_SC_S{i}"] for i in (1, 2, 3)] == [f32(v) for v in C.SINCOS_S]
    assert [d["CTL_SC_T1"], d["CTL_SC_T2"]] == [f32(v) for v in C.SINCOS_SHORT_S]
    assert [d["CTL_SC_D1"], d["CTL_SC_D2"]] == [f32(v) for v in C.SINCOS_SHORT_C]
    assert d["CTL_SC_TINY_LIMIT_BITS"] == int(np.array(np.float32(C.SINCOS_TINY_LIMIT)).view(np.uint32))
    assert d["CTL_SC_U1"] == f32(C.SINCOS_TINY_S) and f32(C.SINCOS_TINY_LIMIT) == C.SINCOS_TINY_LIMIT
    assert d["CTL_SC_SHORT_LIMIT_BITS"] == int(np.array(np.float32(C.SINCOS_SHORT_LIMIT)).view(np.uint32))
    assert [d[f"CTL_SC_C{i}"] for i in (1, 2, 3)] == [f32(v) for v in C.SINCOS_C]
    assert d["CTL_SC_N_TABLE"] == C.SINCOS_N_TABLE
    assert d["CTL_SC_LIMIT_BITS"] == tuple(int(np.array(np.float32(v)).view(np.uint32)) for v in C.SINCOS_LIMITS)
    assert d["CTL_SC_NP1"] == tuple(f32(v) for v in C.SINCOS_NP1)
    assert d["CTL_SC_NP2"] == tuple(f32(v) for v in C.SINCOS_NP2)
    assert all(f32(v) == v for v in C.SINCOS_NP1)  # n P1 exact
    assert d["CTL_H"] == f32(ref["h"]) and d["CTL_H2"] == f32(ref["h2"])
    assert d["CTL_VMAX"] == f32(ref["vmax"])
    assert d["CTL_VMAX_BITS"] == int(np.array(np.float32(ref["vmax"])).view(np.uint32))
    assert d["CTL_INV_H"] == f32(1.0 / ref["h"])
    est = VelocityEstimator(spec.controller.estimator_cutoff_hz, spec.controller.period_s)
    assert d["CTL_EST_A"] == f32(est.constants["a"]) and d["CTL_EST_B"] == f32(est.constants["b"])
    # loop, link, supply
    assert d["CTL_RATE_HZ"] == 2000 and d["CTL_PERIOD_US"] == 500 and d["CTL_PERIOD_CYCLES"] == 8000
    assert d["CTL_BAUD"] == spec.board.baud
    assert d["CTL_FAILSAFE_PERIODS"] == spec.controller.failsafe_periods
    assert d["CTL_PWM_SCALE"] == f32(255.0 / spec.supply.voltage_v)
    # 12 V: 255 / V = 21.25 = 170 2^-3, an 8-bit significand: the duty in integers
    assert (d["CTL_PWM_INT"], d["CTL_PWM_SIG"], d["CTL_PWM_EU_MIN"]) == (1, 170, 121)
    assert d["CTL_PWM_SIG"] * 2.0 ** (118 - d["CTL_PWM_EU_MIN"]) == d["CTL_PWM_SCALE"]
    assert d["CTL_FREEZE"] == (spec.controller.anti_windup == "freeze")
    assert d["CTL_FEEDBACK_POSE"] == (spec.controller.feedback == "pose")
    assert d["CTL_CONTROLLER_KIND_ID"] == {"arssmc": 1, "arsmc": 2, "pid": 3}[kind]
    assert d["CTL_PWM_PINS"] == (2, 3, 5, 6) and d["CTL_DIR_PINS_A"] == (22, 23, 24, 25)
    sha8 = parse_defines(files["src/config.h"])["CTL_SPEC_SHA8_INIT"]
    assert bytes(int(x, 16) for x in re.findall(r"0x([0-9a-f]{2})u", sha8)) == bytes.fromhex(spec.sha256[:16])
    # reference: the trajectory's polynomials compiled to the table (arssmc_codegen.reftable)
    tr = load_trajectory(traj)
    table = compile_table(tr.polynomials(), 2000.0)
    assert d["CTL_REF_N_PIECES"] == len(table.pieces)
    rows = re.findall(r"^\s*\{ (\d+)ul, (\d+)u, \{ ([^}]*) \}, \{ (.*) \} \},", files["src/reference.h"], re.MULTILINE)
    assert len(rows) == len(table.pieces)
    for (first, shift, q, c), p in zip(rows, table.pieces):
        assert (int(first), int(shift)) == (p.first, p.shift)
        assert tuple(int(v) for v in q.split(",")) == p.q
        assert tuple(int(v) for v in re.findall(r"-?\d+", c)) == tuple(v for axis in p.c for v in axis)
    step = (d["CTL_REF_STEP_HI"] << 32) | d["CTL_REF_STEP_LO"]
    if traj == "I":
        # periodic: step round(2^64 h / 2 pi), within a unit of the exact value
        assert d["CTL_REF_PERIODIC"] == 1
        assert abs(step - 2.0 ** 64 / (2 * math.pi * 2000.0)) <= 1.0
    else:
        # a table that ends: the index's high word is the tick; the last piece holds the end pose
        assert d["CTL_REF_PERIODIC"] == 0 and step == 1 << 32
        assert table.pieces[-1].first == round(120.0 * 2000) + 1
        hold = table.pieces[-1]
        assert all(v == 0 for axis in hold.c for v in axis[1:])


def test_manifest_lists_constants(spec, paper_files):
    import json
    doc = json.loads(paper_files["arssmc_project.json"])
    fw = doc["firmware"]
    assert fw["controller"] == "arssmc" and fw["rate_hz"] == 2000 and fw["spec"]["sha256"] == spec.sha256
    assert fw["constants"]["CTL_KP_OVER_KD_X"] == float(np.float32(121.4 / 23.4))
    assert fw["constants"]["CTL_C_KD_MU_MAX_OVER_DELTA_X"] == "inf"
    assert fw["phase_ids"]["step"] == 1 and fw["phase_ids"]["telemetry"] == 8
    assert "do not edit" in doc["_generated"]


def test_generate_refuses_what_the_firmware_cannot_do(spec):
    with pytest.raises(SpecError) as info:
        build_model(spec.with_rate(333.0))  # period 3003.003 us
    assert info.value.field == "controller.rate_hz"
    with pytest.raises(SpecError) as info:
        build_model(spec, "nope")
    assert info.value.field == "controller.kind"
    bad = replace(spec, board=replace(spec.board, pwm_frequency_hz=1000.0))
    with pytest.raises(SpecError) as info:
        build_model(bad)
    assert info.value.field == "board.pwm_frequency_hz"


def test_commands_generate_and_errors(tmp_path, capsys):
    from arssmc_codegen.commands import main, usage_line
    assert main(["generate", "--spec", str(PAPER), "--out", str(tmp_path / "p"), "--controller", "pid",
                 "--trajectory", "II"]) == 0
    out = capsys.readouterr().out
    assert "PID firmware" in out and "trajectory II" in out
    assert (tmp_path / "p" / "src" / "control_law.h").read_text().count("PID baseline") == 1
    assert main(["build", str(tmp_path / "nothing")]) == 2
    assert "no platformio.ini" in capsys.readouterr().err
    assert main(["flash", str(tmp_path / "p")]) == 2
    assert "needs --port" in capsys.readouterr().err
    assert main(["flash", str(tmp_path / "p"), "--port", str(tmp_path / "ttyNONE")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace("pwm = 6", "pwm = 50"))
    assert main(["generate", "--spec", str(bad), "--out", str(tmp_path / "q")]) == 2
    assert "board.wheels[3].pwm" in capsys.readouterr().err
    assert usage_line(12345, 1234) == "flash 12345 / 253952 B (4.9 %), RAM 1234 / 8192 B (15.1 %)"


# ----------------------------------------------------------------------------- host compile (sil)
def _compile_project(project: Path, out: Path, extra=()) -> subprocess.CompletedProcess:
    srcs = sorted(str(p) for p in (project / "src").glob("*.cpp"))
    srcs += sorted(str(p) for p in (project / "lib" / "arssmc_rt" / "src").glob("*.cpp"))
    cmd = ["g++", "-std=gnu++11", "-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off",
           "-I", str(project / "src"), "-I", str(project / "lib" / "arssmc_rt" / "include"),
           *extra, *srcs, "-o", str(out), "-lm"]
    return subprocess.run(cmd, capture_output=True, text=True)


VARIANTS = [(k, t, fb) for k in KINDS for t in ("I", "II") for fb in ("pose_velocity",)] + [
    ("arssmc", "I", "pose"), ("arsmc", "II", "pose")]


@pytest.mark.sil
@needs_gxx
@pytest.mark.parametrize("kind,traj,feedback", VARIANTS)
def test_whole_project_compiles_on_the_host(tmp_path, spec, kind, traj, feedback):
    s = replace(spec, controller=replace(spec.controller, feedback=feedback))
    if feedback == "pose":  # also the DIAG path, two direction pins and a frozen-adaptation build
        s = replace(s, board=replace(s.board, telemetry_diag_every=10, wheels=(
            replace(s.board.wheels[0], dir=(30, 31)), *s.board.wheels[1:])),
            controller=replace(s.controller, anti_windup="freeze"))
    generate(s, tmp_path / "p", kind, traj)
    proc = _compile_project(tmp_path / "p", tmp_path / "program")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "program").is_file()


@pytest.mark.sil
@needs_gxx
def test_user_trajectory_and_odd_names_compile(tmp_path, spec):
    """A waypoint file becomes a table that ends (non-integer corner times in ticks); names that
    would break C strings or comments are escaped."""
    from arssmc.sil import SilController

    traj = tmp_path / "path.toml"
    traj.write_text('[trajectory]\nname = "sq\\"uare */ ??="\n'
                    "waypoints = [[0, 0, 0, 0], [1.0003, 0.1, 0, 0], [2.5, 0.1, 0.2, 0.5]]\n")
    s = replace(spec, name='odd "name" */ ??=', controller=replace(spec.controller, rate_hz=500.0,
                                                                   plant_rate_hz=2000.0))
    res = generate(s, tmp_path / "p", "arsmc", str(traj))
    assert res.model.trajectory_kind == "held"
    proc = _compile_project(tmp_path / "p", tmp_path / "program")
    assert proc.returncode == 0, proc.stderr
    sil = SilController(tmp_path / "p", build_dir=tmp_path / "lib")
    tr = load_trajectory(str(traj))
    for k in range(1400):  # past the end: the last pose is held
        sil.step(((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0))
        pos, vel, _ = tr.reference(k / 500.0)
        assert sil.reference()[0] == pytest.approx(pos, abs=2e-7), k
        assert sil.reference()[1] == pytest.approx(vel, abs=1e-7), k


@pytest.mark.sil
@needs_gxx
def test_version_mismatch_stops_the_build(tmp_path, spec):
    generate(spec, tmp_path / "p")
    hdr = tmp_path / "p" / RUNTIME_DEST / "include" / "arssmc_rt.h"
    n = runtime_version()
    hdr.write_text(hdr.read_text().replace(f"#define ARSSMC_RT_VERSION {n}", f"#define ARSSMC_RT_VERSION {n + 1}"))
    proc = _compile_project(tmp_path / "p", tmp_path / "program")
    assert proc.returncode != 0
    assert "version mismatch: regenerate" in proc.stderr


class _Pty:
    def __init__(self):
        self.fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd, termios.TCSANOW)
        self.path = os.ttyname(self.slave_fd)

    def read_frames(self, rx, timeout_s: float, want=lambda frames: False):
        frames, end = [], time.monotonic() + timeout_s
        while time.monotonic() < end and not want(frames):
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if r:
                frames += rx.feed(os.read(self.fd, 4096))
        return frames

    def close(self):
        os.close(self.fd)
        os.close(self.slave_fd)


@contextlib.contextmanager
def _native_program(spec, tmp_path):
    """The spec's generated firmware built for the host and started on a pty: yields the pty;
    the program is stopped and the pty closed afterwards."""
    generate(spec, tmp_path / "p")
    proc = _compile_project(tmp_path / "p", tmp_path / "program")
    assert proc.returncode == 0, proc.stderr
    pty = _Pty()
    prog = subprocess.Popen([str(tmp_path / "program"), "--port", pty.path],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        yield pty
    finally:
        prog.terminate()
        try:
            prog.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover
            prog.kill()
        pty.close()


@pytest.mark.sil
@needs_gxx
def test_native_program_talks_the_protocol(tmp_path, spec):
    """The host build of the whole firmware on a pty: HELLO at boot; after RESET_STATE + START
    and POSE frames, TELEMETRY with RUNNING and the voltages of the control core."""
    from arssmc.core.protocol import FrameEncoder, LinkReceiver
    from arssmc.sil import SilController

    # no soft start (soft_start_s = 0): the first output is the core's own, unclipped
    s = replace(spec, controller=replace(spec.controller, rate_hz=200.0, plant_rate_hz=800.0,
                                         soft_start_s=0.0))
    with _native_program(s, tmp_path) as pty:
        # poses numbered by their host tick from 0 (the board's sample clock), commands apart
        rx, enc, cmd = LinkReceiver("board_to_host"), FrameEncoder(), FrameEncoder()
        frames = pty.read_frames(rx, 5.0, lambda fs: any(f.name == "HELLO" for f in fs))
        hello = [f for f in frames if f.name == "HELLO"]
        assert hello, frames
        h = hello[0].fields
        assert bytes(h["spec_sha8"]) == bytes.fromhex(spec.sha256[:16])
        assert h["rate_hz"] == 200 and h["baud"] == 115200 and h["controller_kind"] == 1
        assert h["fw_version"] == runtime_version()
        # idle: telemetry without RUNNING
        frames = pty.read_frames(rx, 1.0, lambda fs: sum(f.name == "TELEMETRY" for f in fs) >= 3)
        tel = [f.fields for f in frames if f.name == "TELEMETRY"]
        assert tel and all(not (t["status"] & 0x01) for t in tel)
        os.write(pty.fd, cmd.encode("COMMAND", {"op": 3}) + cmd.encode("COMMAND", {"op": 1}))
        # this board needs the measured velocity: it refuses POSE_ONLY (unknown type), unfed
        os.write(pty.fd, cmd.encode("POSE_ONLY", {"x_m": 0.29, "y_m": 0.01, "phi_rad": 0.02, "f_ex_n": 0.0}))
        frames = pty.read_frames(rx, 2.0, lambda fs: any(f.name == "TELEMETRY" and f.fields["rejected"]
                                                          for f in fs))
        refused = [f.fields for f in frames if f.name == "TELEMETRY" and f.fields["rejected"]]
        assert refused and refused[0]["rejected"] == 1 and not refused[0]["status"] & 0x01
        pose = {"tick": 0, "x_m": 0.29, "y_m": 0.01, "phi_rad": 0.02, "vx_mps": 0.0,
                "vy_mps": 0.1, "wz_radps": 0.0, "f_ex_n": 0.0}
        running = []
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not running:
            os.write(pty.fd, enc.encode("POSE", pose))
            frames = pty.read_frames(rx, 0.02)
            running += [f.fields for f in frames if f.name == "TELEMETRY" and f.fields["status"] & 0x01]
        assert running, "no RUNNING telemetry after START + POSE"
        first = running[0]
        assert first["tick"] == 0
        sil = SilController(tmp_path / "p", build_dir=tmp_path / "sil")
        out = sil.step(((0.29, 0.01, 0.02), (0.0, 0.1, 0.0), 0.0))
        expect = [float(u) for u in out.u_v]  # TELEMETRY carries the command before the clip
        assert first["u_volts"] == pytest.approx(expect, abs=1e-4)
        assert list(first["duty"]) == list(sil.last.duty)
        assert first["dir_bits"] == sil.last.dir_bits
        assert first["crc_errors"] == 0 and first["rejected"] == 1  # the POSE_ONLY above
        # stop sending poses: the fail-safe trips within its periods and zeroes the motors
        frames = pty.read_frames(rx, 2.0, lambda fs: any(f.name == "TELEMETRY" and f.fields["status"] & 0x02
                                                          for f in fs))
        tripped = [f.fields for f in frames if f.name == "TELEMETRY" and f.fields["status"] & 0x02]
        assert tripped and list(tripped[0]["duty"]) == [0, 0, 0, 0]
        assert not tripped[0]["status"] & 0x01


@pytest.mark.sil
@needs_gxx
def test_native_program_under_pose_feedback_runs_on_pose_only_frames(tmp_path):
    """A board that estimates the velocity (feedback = "pose", the mega-adk profile) runs on
    POSE_ONLY frames, its first voltages those of the control core given that pose (the
    estimator starts from zero velocity: no velocity is needed), and still takes a full POSE."""
    from arssmc.core.protocol import FrameEncoder, LinkReceiver
    from arssmc.sil import SilController

    s = load_spec(ROOT / "profiles" / "mega-adk.toml")
    assert s.controller.feedback == "pose"
    s = replace(s, controller=replace(s.controller, soft_start_s=0.0))  # the core's own first output
    with _native_program(s, tmp_path) as pty:
        # poses numbered by their host tick from 0 (the board's sample clock), commands apart
        rx, enc, cmd = LinkReceiver("board_to_host"), FrameEncoder(), FrameEncoder()
        assert pty.read_frames(rx, 5.0, lambda fs: any(f.name == "HELLO" for f in fs))
        os.write(pty.fd, cmd.encode("COMMAND", {"op": 3}) + cmd.encode("COMMAND", {"op": 1}))
        pose = {"x_m": 0.29, "y_m": 0.01, "phi_rad": 0.02, "f_ex_n": 0.0}
        running = []
        end = time.monotonic() + 5.0
        while time.monotonic() < end and len(running) < 3:
            os.write(pty.fd, enc.encode("POSE_ONLY", pose))
            frames = pty.read_frames(rx, 0.02)
            running += [f.fields for f in frames if f.name == "TELEMETRY" and f.fields["status"] & 0x01]
        assert len(running) >= 3, "no RUNNING telemetry after START + POSE_ONLY"
        first = running[0]
        assert first["tick"] == 0 and first["rejected"] == 0 and first["crc_errors"] == 0
        sil = SilController(tmp_path / "p", build_dir=tmp_path / "sil")
        out = sil.step(((0.29, 0.01, 0.02), (0.0, 0.0, 0.0), 0.0))
        expect = [float(u) for u in out.u_v]  # TELEMETRY carries the command before the clip
        assert first["u_volts"] == pytest.approx(expect, abs=1e-4)
        assert list(first["duty"]) == list(sil.last.duty)
        # a full POSE is taken too (its velocity unused): its seq is echoed, nothing refused (the
        # fail-safe may have tripped meanwhile: no pose for 3 periods)
        seq = enc.seq
        os.write(pty.fd, enc.encode("POSE", {"tick": 9, **pose, "vx_mps": 1.0, "vy_mps": 0.0, "wz_radps": 0.0}))
        frames = pty.read_frames(rx, 2.0, lambda fs: any(f.name == "TELEMETRY" and f.fields["pose_seq"] == seq
                                                          for f in fs))
        echoed = [f.fields for f in frames if f.name == "TELEMETRY" and f.fields["pose_seq"] == seq]
        assert echoed and echoed[0]["rejected"] == 0


# ----------------------------------------------------------------------------- AVR (emulator tier)
def _avr_gcc_missing() -> str | None:
    if shutil.which("avr-gcc") is None or shutil.which("avr-g++") is None:
        return "avr-gcc is not installed (scripts/setup.sh installs gcc-avr and avr-libc)"
    return None


@pytest.mark.emulator
@pytest.mark.parametrize("kind", KINDS)
def test_pio_builds_the_paper_profile(tmp_path, spec, kind, capsys):
    """generate + `pio run` (offline, project-local core seeded by the pio module): an ELF for
    the ATmega2560 for every controller: the code and its other data below 64 KB of flash
    besides the reference table (read with elpm, so it may pass 64 KB), within 2 KB of RAM."""
    why = _avr_gcc_missing()
    if why:
        pytest.skip(why)
    from arssmc_codegen import pio
    from arssmc_codegen.commands import usage_line

    generate(spec, tmp_path / kind, kind)
    res = pio.build(tmp_path / kind)
    assert res.elf_path.is_file() and res.elf_path.suffix == ".elf"
    with capsys.disabled():
        print(f"\n  {kind}: {usage_line(res.flash_bytes, res.ram_bytes, res.flash_max, res.ram_max)}")
    assert res.flash_max == 253_952 and res.ram_max == 8_192
    table = compile_table(load_trajectory(spec.experiment.trajectory).polynomials(), spec.controller.rate_hz)
    assert res.flash_bytes - table.n_bytes < 64 * 1024 and res.ram_bytes <= 2 * 1024


@pytest.mark.emulator
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("traj", ("I", "II"))
def test_avr_build_of_the_core_agrees_with_the_host_build(tmp_path, spec, kind, traj):
    """The core compiled by avr-g++ (-Os -flto, as PlatformIO) with ctl_fastfp.S and run on
    simavr gives the host build's numbers to the last bit: the same IEEE float32 operations
    (the fast routines round like SSE), the same sin/cos polynomial (no libm), the same duties,
    directions and flags. This also guards the toolchain (Debian's avr-gcc 5.4 has miscompiled
    at -Os before)."""
    from arssmc.sil import SilController, avr_tools_missing, run_core_on_avr

    why = avr_tools_missing()
    if why:
        pytest.skip(why)
    from arssmc.core.sim import simulate

    run = simulate(spec, traj, kind, dtype=np.float32, duration_s=0.5)
    meas = [(tuple(run.pose[k]), tuple(run.vel[k]), 1.5 if k >= 500 else 0.0) for k in range(len(run.t))]
    generate(spec, tmp_path / "p", kind, traj)
    avr = run_core_on_avr(tmp_path / "p", meas, tmp_path / "avr")
    sil = SilController(tmp_path / "p", build_dir=tmp_path / "lib")

    def row(o):
        return (*o.u_v, *o.u_applied_v, *o.sigma, *o.lam, *o.mu, *o.sigmadot, *o.ref_pos, *o.ref_vel,
                *o.ref_acc, *o.vel, *o.duty, o.dir_bits, o.flags, o.tick)

    host = []
    for m in meas:
        sil.step(m)
        host.append(row(sil.last))
    got = [row(o) for o in avr.outs]
    assert [o.tick for o in avr.outs] == list(range(len(meas)))
    bad = [k for k, (a, b) in enumerate(zip(got, host)) if a != b]
    assert not bad, (len(bad), bad[:5], got[bad[0]] if bad else None, host[bad[0]] if bad else None)
    assert np.all(avr.cycles[:, 0] > 0)  # every step was marked


def _float_operands(rng, n):
    """Operand triples that exercise the fast float routines' paths: sparse mantissas (exact
    results and rounding ties), all-ones low bits, every exponent distance 0..27 (and 0..30 with
    full mantissas, both orders), near cancellation and the massive cancellation of exponent
    distance 0 or 1, extreme exponents (subnormals, overflow, infinities, NaN), zeros, and
    mantissas whose low byte or two low bytes are zero in a, in b or in both (the multiply's
    shorter products), over the whole exponent range too."""
    def f(sign, exp, mant):
        return ((sign.astype(np.uint32) << 31) | (exp.astype(np.uint32) << 23)
                | mant.astype(np.uint32)).view(np.float32)

    def sparse(m):
        out = np.zeros(m, dtype=np.uint32)
        for _ in range(3):
            out |= (1 << rng.integers(0, 23, m)).astype(np.uint32)
        return out * (rng.random(m) < 0.9)

    k = n // 9
    e1 = rng.integers(100, 150, k)
    e2 = np.clip(e1 + rng.integers(-27, 28, k), 1, 254)
    a = [f(rng.integers(0, 2, k), e1, sparse(k)),
         f(rng.integers(0, 2, k), rng.integers(1, 255, k), 0x7fffff - rng.integers(0, 8, k)),
         rng.standard_normal(k).astype(np.float32),
         f(rng.integers(0, 2, k), rng.integers(0, 256, k), rng.integers(0, 2 ** 23, k)),
         (rng.standard_normal(k) * 2.0 ** rng.integers(-10, 10, k)).astype(np.float32)]
    b = [f(rng.integers(0, 2, k), e2, sparse(k)),
         f(rng.integers(0, 2, k), rng.integers(1, 255, k), rng.integers(0, 2 ** 23, k)),
         (a[2] * (1 + rng.standard_normal(k).astype(np.float32) * np.float32(2.0 ** -20))).astype(np.float32),
         f(rng.integers(0, 2, k), rng.choice([0, 1, 2, 3, 25, 26, 60, 127, 200, 251, 252, 253, 254, 255], k),
           rng.integers(0, 2 ** 23, k)),
         (rng.standard_normal(k) * 2.0 ** rng.integers(-10, 10, k)).astype(np.float32)]
    # exponent distance 0..30 either way, random mantissas
    e3 = rng.integers(80, 190, k)  # (products >= 2^-126, see below)
    a.append(f(rng.integers(0, 2, k), e3, rng.integers(0, 2 ** 23, k)))
    b.append(f(rng.integers(0, 2, k), e3 + rng.integers(-30, 31, k), rng.integers(0, 2 ** 23, k)))
    # distance 0 or 1 with opposite signs: 1.000xxx - 0.1111yyy and x - x(1 + tiny)
    s4 = rng.integers(0, 2, k)
    e4 = rng.integers(70, 200, k)
    low = rng.integers(0, 2 ** rng.integers(1, 24, k))
    d4 = rng.integers(0, 2, k)
    a.append(f(s4, e4, low))
    b.append(f(1 - s4, e4 - d4, np.where(d4 == 1, 0x7fffff - rng.integers(0, 2 ** rng.integers(1, 24, k)),
                                         rng.integers(0, 2 ** rng.integers(1, 24, k)))))
    # zero low byte(s) of either factor: masks (none, low byte, two low bytes) drawn for a and b
    # (the wide range's products stay >= 2^-126: avr-libc, which the fast paths leave subnormal
    # results to, flushes a product just below 2^-149 to 0 instead of rounding it up)
    masks = np.array([0xffffffff, 0xffffff00, 0xffff0000], dtype=np.uint32)
    ea = rng.integers(1, 255, k)
    wide = [f(rng.integers(0, 2, k), ea, rng.integers(0, 2 ** 23, k)),
            f(rng.integers(0, 2, k), np.clip(rng.integers(1, 255, k), 128 - ea, 254), rng.integers(0, 2 ** 23, k))]
    for x in ([(rng.standard_normal(k) * 2.0 ** rng.integers(-20, 21, k)).astype(np.float32) for _ in range(2)],
              wide):
        for v in x:
            v.view(np.uint32)[:] &= masks[rng.choice(3, k, p=[0.2, 0.5, 0.3])]
        a.append(x[0])
        b.append(x[1])
    special = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 1e-45, -1e-45, 1.17549435e-38,
                        3.4028235e38, -3.4028235e38, 1.5, 0.5, 2.0 ** -126, 2.0 ** 127, 1.0000001,
                        0.99999994, 16777216.0, 16777215.0, 1e-40], dtype=np.float32)
    sa, sb = np.meshgrid(special, special)
    a = np.concatenate(a + [sa.ravel()])
    b = np.concatenate(b + [sb.ravel()])
    with np.errstate(all="ignore"):
        p = a * b
        r = rng.random(len(a))
        bits = rng.integers(0, 2 ** 32, len(a), dtype=np.uint64).astype(np.uint32).view(np.float32)
        c = np.where(r < 0.4, -p, np.where(r < 0.8, p * 2.0 ** rng.integers(-30, 30, len(a)), bits)).astype(np.float32)
    return a, b, c


@pytest.mark.emulator
def test_fast_float_routines_are_ieee_on_the_avr(tmp_path, spec):
    """ctl_fastfp.S's __addsf3, __subsf3 and __mulsf3, linked before avr-libc's, give numpy's
    float32 results bit for bit (round to nearest even; NaN results only need to be NaN) on
    ~400k structured operand pairs, and a * b + c through both and through ctl_mul_add (c: the
    negated product, scaled products, random bit patterns), and a + b, a - b through ctl_add_sub;
    and they are faster than avr-libc's (cycles per operation, printed), the add-subtract than
    an add and a subtract."""
    from arssmc.sil import AVR_FASTFP, avr_tools_missing, run_float_ops_on_avr

    why = avr_tools_missing()
    if why:
        pytest.skip(why)
    generate(spec, tmp_path / "p")
    asm = tmp_path / "p" / AVR_FASTFP
    rng = np.random.default_rng(2024)
    a, b, c = _float_operands(rng, 400_000)
    got = run_float_ops_on_avr(a, b, tmp_path / "fast", [asm], c=c)
    with np.errstate(all="ignore"):
        want = {"add": a + b, "sub": a - b, "mul": a * b, "muladd": a * b + c, "as_sum": a + b, "as_diff": a - b}
    for name, w in want.items():
        g = getattr(got, name)
        nan = np.isnan(g.view(np.float32)) & np.isnan(w)
        bad = np.nonzero((g != w.view(np.uint32)) & ~nan)[0]
        assert len(bad) == 0, (name, len(bad), [(hex(int(a.view(np.uint32)[i])), hex(int(b.view(np.uint32)[i])),
                                                hex(int(g[i])), hex(int(w.view(np.uint32)[i]))) for i in bad[:5]])
    # speed on typical control-loop operands
    x = (rng.standard_normal(4800) * 2.0 ** rng.integers(-8, 9, 4800)).astype(np.float32)
    y = (rng.standard_normal(4800) * 2.0 ** rng.integers(-8, 9, 4800)).astype(np.float32)
    fast = run_float_ops_on_avr(x, y, tmp_path / "fast", [asm]).cycles.sum(axis=0) / len(x)
    libc = run_float_ops_on_avr(x, y, tmp_path / "libc").cycles.sum(axis=0) / len(x)
    print(f"\n  cycles per loop iteration (add, sub, mul, mul-add, add-sub): fast {fast.round(1)}, "
          f"avr-libc {libc.round(1)}")
    assert np.all(fast < libc)
    assert fast[4] < fast[0] + fast[1]  # one add-subtract beats an add and a subtract


def test_reference_template_is_the_table_only():
    """reference.h.j2 writes what the trajectory decides (table, chunk addresses, flags); the
    evaluator is the runtime's ctl_reftable_eval.h (tests/test_templates.py: no long static
    stretch in any template)."""
    text = (ROOT / "codegen" / "arssmc_codegen" / "templates" / "reference.h.j2").read_text()
    assert '#include "ctl_reftable.h"' in text and '#include "ctl_reftable_eval.h"' in text
    assert "ctl_ref_sums" not in text and "ctl_ref_sums" in (RUNTIME_DIR / "include" / "ctl_reftable_eval.h").read_text()
