"""Trajectory I's reference on the board: the fixed-point table and its evaluation.

The board evaluates the figure eight in integers (reference_eight.h.j2: assembler on the AVR, C
on the host); :func:`arssmc_codegen.model.eight_eval_fixed` is the same arithmetic in Python.
Unit tier: the table's formats, the integer arithmetic's error against the float64 curve within
the generator's budget. ``sil``: the host C gives the Python model's floats bit for bit.
``emulator``: so does the assembler on simavr (and its cycles are printed).
"""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from arssmc.core.spec import load_spec
from arssmc.core.trajectory import EightTrajectory, load_trajectory
from arssmc_codegen.generate import generate
from arssmc_codegen.model import (EIGHT_NODES_PER_QUARTER, EIGHT_R_MAX, _eight_b_powers, _eight_coord,
                                  _eight_limits_ok, _eight_offset, eight_eval_fixed, eight_fixed)

PAPER = Path(__file__).resolve().parents[1] / "profiles" / "paper.toml"
needs_gxx = pytest.mark.skipif(shutil.which("g++") is None, reason="no host g++ on PATH")


@pytest.fixture(scope="module")
def fx():
    tr = load_trajectory("I")
    return eight_fixed(tr.ax, tr.ay)


def _phases(n: int, seed: int = 7) -> np.ndarray:
    """u values (rounded phase word + 2^21): every quadrant's edge nodes and offsets (half a node
    either way, zero, one unit), then uniform random words."""
    edges = []
    for q in range(4):
        for k in (0, 1, 2, 127, 128, 129, 254, 255):
            for r in (-EIGHT_R_MAX, -EIGHT_R_MAX + 1, -4097, -1, 0, 1, 4097, EIGHT_R_MAX - 2, EIGHT_R_MAX - 1):
                edges.append((q << 30) | (k << 22) | (r + EIGHT_R_MAX))
    rng = np.random.default_rng(seed)
    return np.concatenate([np.array(edges, dtype=np.uint32),
                           rng.integers(0, 2 ** 32, n, dtype=np.uint64).astype(np.uint32)])


def _model_floats(fx, us) -> np.ndarray:
    out = np.zeros((len(us), 6), dtype=np.float32)
    for i, u in enumerate(us):
        x, y = eight_eval_fixed(fx, int(u))
        out[i] = (*x, *y)
    return out


def test_formats_and_table_size(fx):
    """The paper's amplitudes take the base formats (the finest that fit: one bit more would
    overflow), 257 rows (40 bytes each in C: static_assert), every coefficient in its width."""
    assert fx.shift == 0
    assert fx.q == {"pos": 32, "vel": 31, "acc": 30, "j": 20, "s": 12, "c": 7}
    assert len(fx.rows) == EIGHT_NODES_PER_QUARTER + 1
    for row in fx.rows:
        for j, s, c, a0, v0, p0 in row:
            assert abs(j) < 2 ** 23 and abs(s) < 2 ** 15 and abs(c) < 2 ** 15
            assert max(abs(a0), abs(v0), abs(p0)) < 2 ** 31
    # one bit more precision everywhere would overflow (A0 + acc reaches 1.8 m/s^2 in Q30)
    finer = tuple(tuple(tuple(2 * v for v in coord) for coord in row) for row in fx.rows)
    assert not _eight_limits_ok(finer, *_eight_b_powers(EIGHT_R_MAX))
    # x(0) = ax, y'(0) = ay
    assert fx.rows[0][0][5] == round(0.3 * 2 ** 32) and fx.rows[0][1][4] == round(0.4 * 2 ** 31)


def test_amplitudes_move_every_format_together():
    """Larger amplitudes shift every Q down by the same e (the products keep their shifts);
    smaller ones gain precision; the evaluation stays within its budget."""
    big, small = eight_fixed(2.0, 1.5), eight_fixed(0.05, 0.03)
    for f, e in ((big, 3), (small, -2)):
        assert f.shift == e
        assert f.q == {n: b - e for n, b in {"pos": 32, "vel": 31, "acc": 30, "j": 20, "s": 12, "c": 7}.items()}
    tr = EightTrajectory(2.0, 1.5)
    bp = _eight_b_powers(EIGHT_R_MAX)
    k = 100
    for n in range(2):
        pos, vel, acc = _eight_coord(big.rows[k][n], bp, 1)
        want = tr.reference(k * (math.pi / 2) / 256 + EIGHT_R_MAX * 2 * math.pi / 2 ** 32)
        for v, name, w in zip((pos, vel, acc), ("pos", "vel", "acc"), want):
            assert abs(v * 2.0 ** -big.q[name] - w[n]) <= big.budget[name]["total"]


def test_integer_arithmetic_within_its_budget(fx):
    """The integers the board computes (before the float32 rounding), against the float64 curve
    at the same offset, over every node and 200 offsets each (both ends included): within the
    generator's budget (which also covers the phase's own rounding, absent here)."""
    tr = load_trajectory("I")
    n = EIGHT_NODES_PER_QUARTER
    rs = np.unique(np.concatenate([np.linspace(-EIGHT_R_MAX, EIGHT_R_MAX, 101).astype(np.int64),
                                   np.random.default_rng(3).integers(-EIGHT_R_MAX, EIGHT_R_MAX + 1, 99)]))
    worst = dict.fromkeys(("pos", "vel", "acc"), 0.0)
    for k in range(n + 1):
        for r in rs:
            sg, bp = _eight_offset(int(r))
            want = tr.reference(k * (math.pi / 2) / n + int(r) * 2 * math.pi / 2 ** 32)
            for c in range(2):
                for v, name, w in zip(_eight_coord(fx.rows[k][c], bp, sg), ("pos", "vel", "acc"), want):
                    worst[name] = max(worst[name], abs(v * 2.0 ** -fx.q[name] - w[c]))
    print(f"\n  fixed point against float64 (m, m/s, m/s^2): {worst}; budget "
          f"{ {k: v['total'] for k, v in fx.budget.items()} }")
    for name, w in worst.items():
        assert w <= fx.budget[name]["total"], (name, w, fx.budget[name])


def test_phases_reach_the_mantissa_carry():
    """The AVR test's phases (30k, the larger amplitudes) include integers whose float32
    rounding carries into the next power of two (the assembler's separate path for it): 4 of
    them; none at the paper's amplitudes."""
    def carries(fx, us):
        n = 0
        for u in us:
            u = int(u)
            k, r = (u >> 22) & 255, (u & 0x3FFFFF) - EIGHT_R_MAX
            if u >> 30 & 1:
                k, r = 256 - k, -r
            sg, bp = _eight_offset(r)
            for c in range(2):
                for v in map(abs, _eight_coord(fx.rows[k][c], bp, sg)):
                    sh = max(v.bit_length() - 24, 0)
                    # 24 ones above the rounding point, the rest at least half (a tie rounds to even: up)
                    n += sh > 0 and v >> sh == 0xFFFFFF and (v & ((1 << sh) - 1)) * 2 >= 1 << sh
        return n

    us = _phases(30_000)
    assert carries(eight_fixed(2.0, 1.5), us) == 4
    assert carries(eight_fixed(0.3, 0.4), us) == 0


_HOST_DRIVER = r"""
#include "control_core.cpp"

extern "C" void eight_eval_many(const uint32_t *u, float *out, int n)
{
    for (int i = 0; i < n; ++i) {
        ctl_eight_eval(u[i], kEight, out + 6 * i, out + 6 * i + 3);
    }
}
"""


AMPLITUDES = [(0.3, 0.4), (2.0, 1.5)]  # the paper's (formats at e = 0) and larger ones (e = 3)


@pytest.mark.sil
@needs_gxx
@pytest.mark.parametrize("amplitudes", AMPLITUDES)
def test_host_c_is_the_python_model(tmp_path, amplitudes):
    """The host build's ctl_eight_eval (C) stores the Python model's float32 values bit for bit,
    at every quadrant's edges and on 100k random phase words."""
    from arssmc.sil import CXXFLAGS

    fx = eight_fixed(*amplitudes)
    generate(load_spec(PAPER), tmp_path / "p", None, EightTrajectory(*amplitudes))
    (tmp_path / "drv.cpp").write_text(_HOST_DRIVER)
    lib = tmp_path / "eight.so"
    proc = subprocess.run([shutil.which("g++") or "g++", *CXXFLAGS, "-I", str(tmp_path / "p" / "src"),
                           str(tmp_path / "drv.cpp"), "-o", str(lib), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    us = _phases(100_000)
    got = np.zeros((len(us), 6), dtype=np.float32)
    ctypes.CDLL(str(lib)).eight_eval_many(us.ctypes.data_as(ctypes.c_void_p), got.ctypes.data_as(ctypes.c_void_p),
                                          ctypes.c_int(len(us)))
    want = _model_floats(fx, us)
    bad = np.nonzero(np.any(got.view(np.uint32) != want.view(np.uint32), axis=1))[0]
    assert len(bad) == 0, (len(bad), [(hex(int(us[i])), got[i], want[i]) for i in bad[:3]])


_AVR_EIGHT_DRIVER = r"""
/* test_reference_eight: ctl_eight_eval on the emulated ATmega2560, one phase word per request
 * (GPIOR1 = 1: g_in holds u; GPIOR1 = 2: g_out holds x pos, vel, acc, y pos, vel, acc).
 * Region 4 marks the call. */
#include <avr/io.h>
#include "control_core.cpp"

volatile uint8_t g_in[4];
volatile float g_out[6];

int main(void)
{
    for (;;) {
        GPIOR1 = 1;
        uint32_t u = 0;
        for (uint8_t i = 0; i < 4u; ++i) {
            u |= (uint32_t)g_in[i] << (8u * i);
        }
        float out[6];
        GPIOR0 = 4;
        ctl_eight_eval(u, kEight, out, out + 3);
        GPIOR0 = 0x84;
        for (uint8_t i = 0; i < 6u; ++i) {
            g_out[i] = out[i];
        }
        GPIOR1 = 2;
    }
}
"""


@pytest.mark.emulator
@pytest.mark.parametrize("amplitudes", AMPLITUDES)
def test_avr_assembler_is_the_python_model(tmp_path, amplitudes):
    """The AVR's ctl_eight_eval (assembler, built as the firmware: avr-g++ -Os -flto with
    ctl_fastfp.S) stores the Python model's float32 values bit for bit, at every quadrant's
    edges and on 30k random phase words; its cycles per call are printed."""
    from arssmc import sil

    why = sil.avr_tools_missing()
    if why:
        pytest.skip(why)
    fx = eight_fixed(*amplitudes)
    generate(load_spec(PAPER), tmp_path / "p", None, EightTrajectory(*amplitudes))
    proj = tmp_path / "p"
    src = proj / "src"
    work = tmp_path / "avr"
    work.mkdir()
    (work / "drv.cpp").write_text(_AVR_EIGHT_DRIVER)
    drv = sil.build_avr_driver(work, [work / "drv.cpp", proj / sil.AVR_FASTFP], "eight", include_dir=src)
    us = _phases(30_000)
    (work / "in.bin").write_bytes(us.astype("<u4").tobytes())
    drv.run(4, 24, work / "in.bin", work / "out.bin", "running on simavr")
    raw = np.frombuffer((work / "out.bin").read_bytes(), dtype="<u4").reshape(-1, 6 + 8)
    assert len(raw) == len(us)
    got, cycles = raw[:, :6], raw[:, 6 + 3]
    want = _model_floats(fx, us).view(np.uint32)
    bad = np.nonzero(np.any(got != want, axis=1))[0]
    assert len(bad) == 0, (len(bad), [(hex(int(us[i])), got[i].view(np.float32), want[i].view(np.float32))
                                      for i in bad[:3]])
    print(f"\n  ctl_eight_eval on the AVR: {int(cycles.max())} cycles max, {cycles.mean():.0f} mean")
    assert cycles.max() < 2000
