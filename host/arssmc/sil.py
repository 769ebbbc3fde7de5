"""Software in the loop: the generated control core, built for this computer, driven from Python.

``SilController(project_dir)`` compiles ``src/control_core.cpp`` of a generated project (it
includes only the generated ``config.h``, ``control_core.h``, ``control_law.h`` and
``reference.h`` and the runtime's ``ctl_*.h`` headers (the core's static parts and the
reference-table evaluator): pure C++, no Arduino, nothing else of the runtime) into a
shared library and calls its C ABI through ctypes. It has
the interface of the Python reference controllers (:mod:`arssmc.core.controllers`)::

    ctl = SilController("build/paper")
    ctl.reset()
    out = ctl.step((pose3, vel3, f_ex_n), ref)   # -> ControlOutput(u_v, sigma, lam, mu, sigmadot)

``ref`` is ignored: the core evaluates the reference trajectory compiled into it from its own
tick count (sample ``k`` after a reset is ``t = k / rate``), which is part of what SIL checks.
:attr:`SilController.last` holds the whole ``ctl_out`` of the last step (the reference and
velocity the core used, the applied voltages, duties, direction bits and flags).

Build: ``g++ -O2 -shared -fPIC -Wall -Wextra -Werror -ffp-contract=off`` (no FMA contraction:
every float operation rounds as on the AVR) into ``build_dir`` if given, else a cache directory
(``$ARSSMC_SIL_CACHE``, default ``~/.cache/arssmc/sil``) keyed by the sha256 of the sources
(the generated ones and the runtime's headers),
the flags and the compiler's version, so an unchanged core is compiled once.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from .core.controllers import ControlOutput

ABI_VERSION = 2
CORE_SOURCES = ("src/control_core.cpp", "src/control_core.h", "src/config.h", "src/control_law.h",
                "src/reference.h")  # generated; with them the runtime's CORE_HEADERS
RUNTIME_INCLUDE = "lib/arssmc_rt/include"  # in a generated project: the runtime's headers
CORE_HEADERS = "ctl_*.h"  # the control core's static parts among them
CXXFLAGS = ("-std=c++11", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-Werror",
            "-ffp-contract=off")
LIB_NAME = "libarssmc_control_core.so"

FLAG_SATURATED = 0x01
FLAG_ADAPT_FROZEN = 0x02
FLAG_NONFINITE = 0x04


class SilBuildError(RuntimeError):
    """The control core did not compile (the message carries the compiler's output)."""


class CtlMeas(ctypes.Structure):
    """Mirror of ``ctl_meas`` (control_core.h)."""

    _fields_ = [("pose", ctypes.c_float * 3), ("vel", ctypes.c_float * 3), ("f_ex_n", ctypes.c_float)]


class CtlOut(ctypes.Structure):
    """Mirror of ``ctl_out`` (control_core.h, CTL_ABI_VERSION 2)."""

    _fields_ = [
        ("u_v", ctypes.c_float * 4),
        ("u_applied_v", ctypes.c_float * 4),
        ("sigma", ctypes.c_float * 3),
        ("lam", ctypes.c_float * 3),
        ("mu", ctypes.c_float * 3),
        ("sigmadot", ctypes.c_float * 3),
        ("ref_pos", ctypes.c_float * 3),
        ("ref_vel", ctypes.c_float * 3),
        ("ref_acc", ctypes.c_float * 3),
        ("vel", ctypes.c_float * 3),
        ("tick", ctypes.c_uint32),
        ("duty", ctypes.c_uint8 * 4),
        ("dir_bits", ctypes.c_uint8),
        ("flags", ctypes.c_uint8),
        ("pad_", ctypes.c_uint8 * 2),
        ("integral", ctypes.c_float * 3),
    ]


def default_cache_dir() -> Path:
    env = os.environ.get("ARSSMC_SIL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "arssmc" / "sil"


def _compiler() -> str:
    cxx = os.environ.get("CXX") or "g++"
    if shutil.which(cxx) is None:
        raise SilBuildError(f"no C++ compiler: {cxx!r} is not on PATH (set CXX or install g++)")
    return cxx


def _compiler_version(cxx: str) -> str:
    try:
        return subprocess.run([cxx, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:  # pragma: no cover - checked by which()
        raise SilBuildError(f"{cxx} --version failed: {exc}") from exc


def core_include_dirs(project_dir: str | Path) -> list[Path]:
    """The control core's include path: the project's ``src/`` and the runtime's headers."""
    project = Path(project_dir)
    return [project / "src", project / RUNTIME_INCLUDE]


def core_sources(project_dir: str | Path) -> list[str]:
    """The files the control core is compiled from, relative to the project: the generated
    :data:`CORE_SOURCES` and the runtime's ``ctl_*.h``."""
    project = Path(project_dir)
    headers = sorted(p.relative_to(project).as_posix() for p in (project / RUNTIME_INCLUDE).glob(CORE_HEADERS))
    if not headers:
        raise SilBuildError(f"{project / RUNTIME_INCLUDE} has no {CORE_HEADERS}: is {project} a generated project?")
    return [*CORE_SOURCES, *headers]


def _include_flags(dirs) -> list[str]:
    return [arg for d in dirs for arg in ("-I", str(d))]


def source_key(project_dir: str | Path, cxx: str | None = None) -> str:
    """sha256 over the core's sources (and the runtime's headers), the flags and the compiler
    version."""
    project = Path(project_dir)
    cxx = cxx or _compiler()
    h = hashlib.sha256()
    for rel in core_sources(project):
        path = project / rel
        if not path.is_file():
            raise SilBuildError(f"{path} is missing: is {project} a generated project?")
        h.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(" ".join(CXXFLAGS).encode() + b"\0" + _compiler_version(cxx).encode())
    return h.hexdigest()


def build_core_library(project_dir: str | Path, build_dir: str | Path | None = None) -> Path:
    """Compile the project's control core into a shared library; returns its path."""
    project = Path(project_dir).resolve()
    cxx = _compiler()
    key = source_key(project, cxx)
    out_dir = Path(build_dir) if build_dir is not None else default_cache_dir() / key[:24]
    lib = out_dir / LIB_NAME
    stamp = out_dir / (LIB_NAME + ".key")
    if lib.is_file() and stamp.is_file() and stamp.read_text() == key:
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=LIB_NAME + ".", suffix=".tmp", dir=out_dir)
    os.close(fd)
    cmd = [cxx, *CXXFLAGS, *_include_flags(core_include_dirs(project)),
           str(project / "src" / "control_core.cpp"), "-o", tmp, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        Path(tmp).unlink(missing_ok=True)
        raise SilBuildError(f"compiling the control core of {project} failed:\n$ {' '.join(cmd)}\n"
                            f"{proc.stdout}{proc.stderr}")
    os.replace(tmp, lib)
    stamp.write_text(key)
    return lib


class SilController:
    """The generated control core behind the reference controllers' ``reset``/``step``."""

    float32 = True  # the core computes in float32 (as the AVR): arssmc.core.sim records it so

    def __init__(self, project_dir: str | Path, build_dir: str | Path | None = None):
        self.project_dir = Path(project_dir)
        manifest = self.project_dir / "arssmc_project.json"
        self.manifest = json.loads(manifest.read_text())["firmware"] if manifest.is_file() else {}
        self.kind = self.manifest.get("controller")
        self.rate_hz = self.manifest.get("rate_hz")
        self.library_path = build_core_library(self.project_dir, build_dir)
        lib = ctypes.CDLL(str(self.library_path))
        for name, res in (("ctl_state_size", ctypes.c_uint16), ("ctl_out_size", ctypes.c_uint16),
                          ("ctl_meas_size", ctypes.c_uint16), ("ctl_abi_version", ctypes.c_uint16),
                          ("ctl_controller_kind", ctypes.c_uint8)):
            getattr(lib, name).restype = res
            getattr(lib, name).argtypes = []
        if lib.ctl_abi_version() != ABI_VERSION:
            raise SilBuildError(f"control core ABI {lib.ctl_abi_version()} != {ABI_VERSION} of arssmc.sil")
        if lib.ctl_out_size() != ctypes.sizeof(CtlOut) or lib.ctl_meas_size() != ctypes.sizeof(CtlMeas):
            raise SilBuildError(f"struct layout mismatch: ctl_out {lib.ctl_out_size()} vs "
                                f"{ctypes.sizeof(CtlOut)}, ctl_meas {lib.ctl_meas_size()} vs "
                                f"{ctypes.sizeof(CtlMeas)}")
        lib.ctl_reset.argtypes = [ctypes.c_void_p]
        lib.ctl_reset.restype = None
        lib.ctl_step.argtypes = [ctypes.c_void_p, ctypes.POINTER(CtlMeas), ctypes.POINTER(CtlOut)]
        lib.ctl_step.restype = None
        self._lib = lib
        self._state = ctypes.create_string_buffer(lib.ctl_state_size())
        self._meas = CtlMeas()
        self.last = CtlOut()
        self.state_size = lib.ctl_state_size()
        self.controller_kind_id = lib.ctl_controller_kind()
        self.reset()

    def reset(self) -> None:
        self._lib.ctl_reset(self._state)

    def step(self, meas, ref=None) -> ControlOutput:
        """One control sample; ``meas = (pose3, vel3 | None, f_ex_n)``, ``ref`` ignored."""
        pose, vel, fex = meas
        m = self._meas
        m.pose[0], m.pose[1], m.pose[2] = pose[0], pose[1], pose[2]
        if vel is None:
            m.vel[0] = m.vel[1] = m.vel[2] = 0.0
        else:
            m.vel[0], m.vel[1], m.vel[2] = vel[0], vel[1], vel[2]
        m.f_ex_n = fex
        self._lib.ctl_step(self._state, ctypes.byref(m), ctypes.byref(self.last))
        o = self.last
        return ControlOutput(tuple(o.u_v), tuple(o.sigma), tuple(o.lam), tuple(o.mu), tuple(o.sigmadot))

    def integral_states(self) -> tuple:
        """The integral state per axis after the last step (ctl_out.integral: ARSSMC sigma,
        ARSMC and PID z), as the reference controllers' ``integral_states``."""
        return tuple(float(v) for v in self.last.integral)

    def reference(self) -> tuple[tuple, tuple, tuple]:
        """The reference (pos, vel, acc) the core used at the last step."""
        o = self.last
        return tuple(o.ref_pos), tuple(o.ref_vel), tuple(o.ref_acc)


def closed_loop(spec, trajectory, controller, duration_s: float | None = None):
    """Close the loop of ``controller`` (e.g. a :class:`SilController`) with the Python plant.

    :func:`arssmc.core.sim.simulate` with ``controller=``: the same sample order, sensor, plant and
    divergence checks as the model run. With pose-only feedback the core ignores the velocity
    the sim passes (the generated core runs its own estimator). Returns the
    :class:`arssmc.core.sim.RunResult` with ``board = "sil"``.
    """
    from dataclasses import replace

    from .core.sim import simulate

    run = simulate(spec, trajectory, getattr(controller, "kind", None), duration_s=duration_s,
                   controller=controller)
    return replace(run, board="sil")


# ============================================================================ the core on simavr
# The same generated control core, compiled for the ATmega2560 with avr-g++ (the flags of the
# PlatformIO build, the runtime's ctl_fastfp.S linked before avr-libc as in the firmware) and run
# step by step on simavr: the AVR arithmetic checked against the host build, and the exact
# cycles of every phase. run_float_ops_on_avr checks the float routines alone against numpy.

AVR_CXXFLAGS = ("-std=gnu++11", "-fno-exceptions", "-fno-threadsafe-statics", "-Os", "-mmcu=atmega2560",
                "-ffunction-sections", "-fdata-sections", "-flto", "-Wall", "-Wextra", "-Werror",
                "-DF_CPU=16000000L")
AVR_LDFLAGS = ("-Os", "-mmcu=atmega2560", "-Wl,--gc-sections", "-flto", "-fuse-linker-plugin")
AVR_ASFLAGS = ("-mmcu=atmega2560", "-x", "assembler-with-cpp")
AVR_FASTFP = "lib/arssmc_rt/src/ctl_fastfp.S"  # in a generated project: the runtime's float routines
AVR_PHASES = (("step", 1), ("estimator", 3), ("reference", 4), ("law", 5), ("heun", 6), ("pwm", 7))

_AVR_DRIVER = r"""
/* arssmc.sil: drives the generated control core on the emulated ATmega2560, one sample per
 * request. GPIOR1 = 1: the harness writes the next ctl_meas into g_in (or ends the run);
 * GPIOR1 = 2: g_out holds the sample's output. GPIOR0: region marks, as in rt_app.h. */
#include <avr/io.h>
#include "control_core.h"

volatile uint8_t g_in[sizeof(ctl_meas)];
volatile uint8_t g_out[sizeof(ctl_out)];
static ctl_state g_st;

int main(void)
{
    ctl_reset(&g_st);
    for (;;) {
        GPIOR1 = 1;
        ctl_meas m;
        for (uint8_t i = 0; i < sizeof m; ++i) {
            ((uint8_t *)&m)[i] = g_in[i];
        }
        ctl_out out;
        GPIOR0 = 1;
        GPIOR0 = 3; ctl_input(&g_st, &m); GPIOR0 = 0x83;
        GPIOR0 = 4; ctl_reference(&g_st); GPIOR0 = 0x84;
        GPIOR0 = 6; ctl_heun(&g_st); GPIOR0 = 0x86;
        GPIOR0 = 5; ctl_law(&g_st, &out); GPIOR0 = 0x85;
        GPIOR0 = 7; ctl_output(&g_st, &out); GPIOR0 = 0x87;
        GPIOR0 = 0x81;
        ctl_diag(&g_st, &out); /* diagnostics: outside the step, as in rt_app.h */
        for (uint8_t j = 0; j < 3; ++j) {
            out.ref_pos[j] = g_st.in[j].ref_pos;
            out.ref_vel[j] = g_st.in[j].ref_vel;
            out.ref_acc[j] = g_st.in[j].ref_acc;
            out.vel[j] = g_st.in[j].vel;
        }
        for (uint8_t i = 0; i < sizeof out; ++i) {
            g_out[i] = ((const uint8_t *)&out)[i];
        }
        GPIOR1 = 2;
    }
}
"""

_AVR_HARNESS = r"""
/* arssmc.sil harness: elf in_addr out_addr in_size out_size inputs.bin outputs.bin
 * outputs.bin: per sample the ctl_out bytes, then 8 uint32 cycle counts (mark ids 1..8). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_io.h>

static avr_t *avr;
static FILE *fin, *fout;
static unsigned in_addr, out_addr, in_size, out_size;
static uint64_t begin[128];
static uint32_t cycles[9];
static int done;

static void mark(struct avr_irq_t *irq, uint32_t v, void *p)
{
    (void)irq; (void)p;
    if (v & 0x80u) { unsigned id = v & 0x7Fu; if (id >= 1 && id <= 8) cycles[id] = (uint32_t)(avr->cycle - begin[id]); }
    else begin[v & 0x7Fu] = avr->cycle;
}

static void sync(struct avr_irq_t *irq, uint32_t v, void *p)
{
    (void)irq; (void)p;
    if (v == 1) {
        unsigned char buf[4096];
        if (fread(buf, 1, in_size, fin) != in_size) { done = 1; return; }
        memcpy(avr->data + in_addr, buf, in_size);
    } else if (v == 2) {
        fwrite(avr->data + out_addr, 1, out_size, fout);
        fwrite(cycles + 1, sizeof(uint32_t), 8, fout);
        memset(cycles, 0, sizeof cycles);
    }
}

int main(int argc, char **argv)
{
    if (argc != 8) { fprintf(stderr, "usage: elf in_addr out_addr in_size out_size in out\n"); return 2; }
    elf_firmware_t f;
    memset(&f, 0, sizeof f);
    if (elf_read_firmware(argv[1], &f)) { fprintf(stderr, "cannot read %s\n", argv[1]); return 2; }
    in_addr = (unsigned)strtoul(argv[2], 0, 0); out_addr = (unsigned)strtoul(argv[3], 0, 0);
    in_size = (unsigned)strtoul(argv[4], 0, 0); out_size = (unsigned)strtoul(argv[5], 0, 0);
    fin = fopen(argv[6], "rb"); fout = fopen(argv[7], "wb");
    if (!fin || !fout || in_size > 4096) { fprintf(stderr, "bad files/sizes\n"); return 2; }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) return 2;
    avr_init(avr);
    avr_load_firmware(avr, &f);
    avr->frequency = 16000000;
    avr->log = 0;
    avr_irq_register_notify(avr_iomem_getirq(avr, 0x3E, NULL, 8), mark, NULL);  /* GPIOR0 */
    avr_irq_register_notify(avr_iomem_getirq(avr, 0x4A, NULL, 8), sync, NULL);  /* GPIOR1 */
    while (!done) {
        int st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) { fprintf(stderr, "avr stopped (state %d) at pc 0x%x\n", st, avr->pc); fclose(fout); return 3; }
    }
    fclose(fout);
    return 0;
}
"""


class AvrCoreRun:
    """Outputs of :func:`run_core_on_avr`: one :class:`CtlOut` and cycle counts per sample."""

    def __init__(self, outs: list, cycles):
        self.outs = outs
        self.cycles = cycles  # numpy (n, 8) uint32: mark ids 1..8 (0 where not marked)

    def phase_cycles(self, name: str):
        ids = dict(AVR_PHASES)
        return self.cycles[:, ids[name] - 1]


_AVR_FLOAT_DRIVER = r"""
/* arssmc.sil: float32 +, -, * and a * b + c on the emulated ATmega2560, CHUNK operand
 * triples per request (GPIOR1 = 1: g_in holds (a, b, c) triples; GPIOR1 = 2: g_out holds
 * a+b, a-b, a*b, a*b+c, and a+b, a-b once more from one add-subtract, of each). Region marks:
 * 1 adds, 2 subtracts, 3 multiplies, 4 multiply-adds, 5 add-subtracts of a chunk. */
#include <avr/io.h>
#include <stdint.h>

#define CHUNK 48
volatile float g_in[3 * CHUNK];
volatile float g_out[6 * CHUNK];
typedef struct {
    float diff, sum;
} pm;
#if defined(CTL_HAVE_MUL_ADD) /* linked with ctl_fastfp.S: its ctl_mul_add and ctl_add_sub */
extern "C" float ctl_mul_add(float a, float b, float c);
extern "C" pm ctl_add_sub(float a, float b);
#define MULADD(a, b, c) ctl_mul_add((a), (b), (c))
#else
#define MULADD(a, b, c) ((a) * (b) + (c))
static pm ctl_add_sub(float a, float b)
{
    pm r = { a - b, a + b };
    return r;
}
#endif

int main(void)
{
    for (;;) {
        GPIOR1 = 1;
        GPIOR0 = 1;
        for (uint8_t i = 0; i < CHUNK; ++i) {
            g_out[6 * i] = g_in[3 * i] + g_in[3 * i + 1];
        }
        GPIOR0 = 0x81;
        GPIOR0 = 2;
        for (uint8_t i = 0; i < CHUNK; ++i) {
            g_out[6 * i + 1] = g_in[3 * i] - g_in[3 * i + 1];
        }
        GPIOR0 = 0x82;
        GPIOR0 = 3;
        for (uint8_t i = 0; i < CHUNK; ++i) {
            g_out[6 * i + 2] = g_in[3 * i] * g_in[3 * i + 1];
        }
        GPIOR0 = 0x83;
        GPIOR0 = 4;
        for (uint8_t i = 0; i < CHUNK; ++i) {
            g_out[6 * i + 3] = MULADD(g_in[3 * i], g_in[3 * i + 1], g_in[3 * i + 2]);
        }
        GPIOR0 = 0x84;
        GPIOR0 = 5;
        for (uint8_t i = 0; i < CHUNK; ++i) {
            const pm r = ctl_add_sub(g_in[3 * i], g_in[3 * i + 1]);
            g_out[6 * i + 4] = r.sum;
            g_out[6 * i + 5] = r.diff;
        }
        GPIOR0 = 0x85;
        GPIOR1 = 2;
    }
}
"""
FLOAT_CHUNK = 48


class AvrFloatRun:
    """Outputs of :func:`run_float_ops_on_avr`: float32 bit patterns (uint32) of a+b, a-b, a*b
    and a*b+c (two roundings: the C expression), a+b and a-b of one add-subtract (as_sum,
    as_diff), and the cycles of each chunk's loops (columns: add, subtract, multiply,
    multiply-add, add-subtract)."""

    def __init__(self, res, cycles):
        self.add, self.sub, self.mul, self.muladd, self.as_sum, self.as_diff = (res[:, k].copy() for k in range(6))
        self.cycles = cycles


def run_float_ops_on_avr(a, b, work_dir: str | Path, extra_sources=(), c=None) -> AvrFloatRun:
    """``a + b``, ``a - b``, ``a * b``, ``a * b + c`` and ``(a + b, a - b)`` (float32 arrays of
    equal length; ``c`` zeros if not given) computed on simavr by avr-g++ code (-Os, the
    firmware's flags), linked with ``extra_sources`` (e.g. a project's :data:`AVR_FASTFP`)
    before avr-libc's libm; with ``ctl_fastfp.S`` among them, ``a * b + c`` is its
    ``ctl_mul_add`` and the pair its ``ctl_add_sub`` (else two operations)."""
    import numpy as np

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    (work / "avr_float_driver.cpp").write_text(_AVR_FLOAT_DRIVER)
    extra_sources = [Path(s) for s in extra_sources]
    # the driver's a * b + c is ctl_mul_add when the fast routines are linked
    defines = ["-DCTL_HAVE_MUL_ADD"] if any(s.name == Path(AVR_FASTFP).name for s in extra_sources) else []
    drv = build_avr_driver(work, [work / "avr_float_driver.cpp", *extra_sources], "float", defines=defines)
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    c = np.zeros_like(a) if c is None else np.asarray(c, dtype=np.float32)
    n = len(a)
    pad = (-n) % FLOAT_CHUNK
    triples = np.zeros((n + pad, 3), dtype="<f4")
    triples[:n, 0], triples[:n, 1], triples[:n, 2] = a, b, c
    (work / "inputs.bin").write_bytes(triples.tobytes())
    out_size = 6 * 4 * FLOAT_CHUNK
    raw = drv.run(3 * 4 * FLOAT_CHUNK, out_size, work / "inputs.bin", work / "outputs.bin",
                  "running the float test on simavr")
    rec = out_size + 32
    chunks = (n + pad) // FLOAT_CHUNK
    if len(raw) != chunks * rec:
        raise SilBuildError(f"simavr returned {len(raw) // rec} chunks of {chunks}")
    res = np.frombuffer(b"".join(raw[i * rec:i * rec + out_size] for i in range(chunks)),
                        dtype="<u4").reshape(-1, 6)[:n]
    cyc = np.frombuffer(b"".join(raw[i * rec + out_size:(i + 1) * rec] for i in range(chunks)),
                        dtype="<u4").reshape(chunks, 8)[:, :5]
    return AvrFloatRun(res, cyc)


def avr_tools_missing() -> str | None:
    """Why :func:`run_core_on_avr` cannot run here (None when it can)."""
    for tool in ("avr-g++", "avr-nm", "gcc"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (scripts/setup.sh installs gcc-avr, avr-libc, libsimavr-dev)"
    if not Path("/usr/include/simavr/sim_avr.h").is_file():
        return "libsimavr-dev is not installed (no /usr/include/simavr/sim_avr.h)"
    return None


def _run(cmd, what: str) -> None:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SilBuildError(f"{what} failed:\n$ {' '.join(str(c) for c in cmd)}\n{proc.stdout}{proc.stderr}")


class AvrDriver:
    """An AVR program built by :func:`build_avr_driver`: its ELF, the simavr harness that runs
    it, and the data addresses of its ``g_in`` / ``g_out`` buffers."""

    def __init__(self, elf: Path, harness: Path, in_addr: int, out_addr: int):
        self.elf, self.harness, self.in_addr, self.out_addr = elf, harness, in_addr, out_addr

    def run(self, in_size: int, out_size: int, inputs: Path, outputs: Path, what: str) -> bytes:
        """Feed ``inputs`` ``in_size`` bytes a request (GPIOR1 = 1); per request the harness
        writes ``out_size`` bytes of ``g_out`` and 8 uint32 region cycle counts (GPIOR1 = 2)."""
        _run([self.harness, self.elf, self.in_addr, self.out_addr, in_size, out_size, inputs, outputs], what)
        return Path(outputs).read_bytes()


def build_avr_driver(work_dir: str | Path, sources, name: str, include_dirs=(), defines=()) -> AvrDriver:
    """Compile ``sources`` (C++ with the firmware's avr-g++ flags, ``.S`` assembled) into
    ``work_dir/name.elf`` (linked before avr-libc's libm, as the firmware), and build the simavr
    harness (:data:`_AVR_HARNESS`) next to it. The program must define ``g_in`` and ``g_out``."""
    why = avr_tools_missing()
    if why:
        raise SilBuildError(why)
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    (work / "avr_harness.c").write_text(_AVR_HARNESS)
    harness = work / "avr_harness"
    _run(["gcc", "-O2", "-Wall", "-Wextra", "-o", harness, work / "avr_harness.c", "-lsimavr", "-lelf"],
         "building the simavr harness")
    include = _include_flags(include_dirs)
    objs = []
    for src in (Path(x) for x in sources):
        obj = work / (src.stem + ".o")
        if src.suffix == ".S":
            _run(["avr-gcc", *AVR_ASFLAGS, "-c", src, "-o", obj], f"assembling {src.name}")
        else:
            _run(["avr-g++", *AVR_CXXFLAGS, *defines, *include, "-c", src, "-o", obj],
                 f"compiling {src.name} for the ATmega2560")
        objs.append(obj)
    elf = work / f"{name}.elf"
    _run(["avr-g++", *AVR_LDFLAGS, *objs, "-o", elf, "-lm"], f"linking {elf.name}")
    syms = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    addr = {}
    for line in syms.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] in ("g_in", "g_out"):
            addr[parts[2]] = int(parts[0], 16) & 0xFFFF  # data space (0x800000 offset dropped)
    if set(addr) != {"g_in", "g_out"}:
        raise SilBuildError(f"g_in/g_out not found in {elf}")
    return AvrDriver(elf, harness, addr["g_in"], addr["g_out"])


def run_core_on_avr(project_dir: str | Path, measurements, work_dir: str | Path) -> AvrCoreRun:
    """Run the project's control core on simavr for each ``(pose3, vel3, f_ex_n)`` measurement.

    The core is built with avr-g++ as in the PlatformIO build (``-Os -flto``, with the project's
    :data:`AVR_FASTFP`), next to a small driver; a harness against libsimavr feeds one
    measurement per sample into the AVR's RAM and records the output and the exact cycles of
    each region (mark ids as in rt_app.h: 1 step, 3 estimator, 4 reference, 6 heun, 5 law,
    7 pwm/output; ``ctl_diag`` runs after the step, outside the marks, as in the firmware).
    """
    import numpy as np

    project = Path(project_dir).resolve()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    (work / "avr_driver.cpp").write_text(_AVR_DRIVER)
    sources = [project / "src" / "control_core.cpp", work / "avr_driver.cpp"]
    fastfp = project / AVR_FASTFP
    if fastfp.is_file():  # the firmware's float32 +, -, * (before avr-libc's, as in the build)
        sources.append(fastfp)
    drv = build_avr_driver(work, sources, "core", include_dirs=core_include_dirs(project))
    inp = bytearray()
    n = 0
    for pose, vel, fex in measurements:
        m = CtlMeas()
        m.pose[0], m.pose[1], m.pose[2] = pose
        if vel is not None:
            m.vel[0], m.vel[1], m.vel[2] = vel
        m.f_ex_n = fex
        inp += bytes(m)
        n += 1
    (work / "inputs.bin").write_bytes(bytes(inp))
    raw = drv.run(ctypes.sizeof(CtlMeas), ctypes.sizeof(CtlOut), work / "inputs.bin", work / "outputs.bin",
                  "running the core on simavr")
    rec = ctypes.sizeof(CtlOut) + 32
    if len(raw) != n * rec:
        raise SilBuildError(f"simavr returned {len(raw) // rec} samples of {n}")
    outs = [CtlOut.from_buffer_copy(raw[i * rec:i * rec + ctypes.sizeof(CtlOut)]) for i in range(n)]
    cyc = np.frombuffer(b"".join(raw[i * rec + ctypes.sizeof(CtlOut):(i + 1) * rec] for i in range(n)),
                        dtype="<u4").reshape(n, 8)
    return AvrCoreRun(outs, cyc)


_AVR_REFERENCE_DRIVER = r"""
/* The reference phase alone on the emulated ATmega2560: one tick k per request (GPIOR1 = 1:
 * g_in holds k), ctl_reference at that tick (a restart when k is not the next tick, so runs of
 * consecutive ticks walk the table as the firmware does), region 4 marking the call; GPIOR1 =
 * 2: g_out holds pos, vel, acc of x, y and phi. */
#include <avr/io.h>
#include "control_core.cpp"

volatile uint8_t g_in[4];
volatile float g_out[9];
static ctl_state g_st;

int main(void)
{
    ctl_reset(&g_st);
    uint32_t next = 0;
    for (;;) {
        GPIOR1 = 1;
        uint32_t k = 0;
        for (uint8_t i = 0; i < 4u; ++i) {
            k |= (uint32_t)g_in[i] << (8u * i);
        }
        if (k != next) {
            ctl_restart(&g_st, k);
        }
        GPIOR0 = 4;
        ctl_reference(&g_st);
        GPIOR0 = 0x84;
        for (uint8_t j = 0; j < 3u; ++j) {
            g_out[3u * j] = g_st.in[j].ref_pos;
            g_out[3u * j + 1u] = g_st.in[j].ref_vel;
            g_out[3u * j + 2u] = g_st.in[j].ref_acc;
        }
        ++g_st.tick;
        reference_advance(&g_st);
        next = k + 1u;
        GPIOR1 = 2;
    }
}
"""


def run_reference_on_avr(project_dir: str | Path, ticks, work_dir: str | Path):
    """The project's compiled reference at ``ticks`` on simavr (avr-g++ -Os -flto, as the
    firmware): ``(values, cycles)``, values (N, 9) float32 (per axis pos, vel, acc) and the exact
    cycles of each call of ``ctl_reference`` (consecutive ticks walk the table as on the board;
    a jump restarts at the tick)."""
    import numpy as np

    project = Path(project_dir).resolve()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    (work / "ref_driver.cpp").write_text(_AVR_REFERENCE_DRIVER)
    drv = build_avr_driver(work, [work / "ref_driver.cpp"], "reference", include_dirs=core_include_dirs(project))
    ticks = np.asarray(ticks, dtype="<u4")
    (work / "ticks.bin").write_bytes(ticks.tobytes())
    raw = drv.run(4, 36, work / "ticks.bin", work / "values.bin", "running the reference on simavr")
    rows = np.frombuffer(raw, dtype="<u4").reshape(-1, 9 + 8)
    if len(rows) != len(ticks):
        raise SilBuildError(f"simavr returned {len(rows)} samples of {len(ticks)}")
    return rows[:, :9].copy().view(np.float32), rows[:, 9 + 3].astype(np.int64)
