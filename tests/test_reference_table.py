"""The compiled reference (arssmc_codegen.reftable): one table format for every trajectory.

- Trajectory I's table stays within 1e-7 m and 1e-7 m/s of the closed form (eq. 38) over 63 s
  and over an hour, at the paper's 2 kHz and the default 200 Hz (the Python model is the
  board's arithmetic bit for bit, checked below; the float32 rounding is included).
- The Python model, the host build of the core (SIL) and the emulated ATmega2560 store the same
  float32 bits on I, II and a cubic piecewise polynomial, across pieces, corners, the period's
  wrap and the hold after the end, walking consecutive ticks and restarting at jumps.
- A table larger than the flash is refused (exit 2) saying how long a stretch would fit.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from arssmc.core.errors import SpecError
from arssmc.core.ppoly import PiecewisePolynomial
from arssmc.core.spec import load_spec
from arssmc.core.trajectory import Trajectory, load_trajectory, trajectory_i
from arssmc_codegen.generate import generate
from arssmc_codegen.reftable import RECORD_BYTES, TABLE_BYTES_MAX, compile_table, evaluate

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "profiles" / "paper.toml"
DEFAULT = ROOT / "profiles" / "mega-adk.toml"


class PolyTrajectory(Trajectory):
    """A trajectory given directly as piecewise polynomials."""

    def __init__(self, name: str, pp: PiecewisePolynomial):
        self.name = name
        self.pp = pp
        self.duration_s = pp.breaks_s[-1]
        self.initial_pose = pp.evaluate(0.0)[0]

    def polynomials(self) -> PiecewisePolynomial:
        return self.pp

    def reference(self, t):
        return self.pp.evaluate(t)


def cubic_path(n: int = 40, dt: float = 0.37, seed: int = 3) -> PolyTrajectory:
    """``n`` cubic pieces of ``dt`` s (not a multiple of any tick), C1 at the breaks, random."""
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.normal(0.0, 0.05, (n + 1, 3)), axis=0)
    vel = rng.normal(0.0, 0.1, (n + 1, 3))
    breaks = tuple(float(i * dt) for i in range(n + 1))
    coeffs = []
    for i in range(n):
        rows = []
        for j in range(3):  # Hermite cubic from (p, v) at both ends
            p0, p1, v0, v1 = pts[i, j], pts[i + 1, j], vel[i, j], vel[i + 1, j]
            a2 = (3 * (p1 - p0) / dt - 2 * v0 - v1) / dt
            a3 = (2 * (p0 - p1) / dt + v0 + v1) / dt ** 2
            rows.append((float(p0), float(v0), float(a2), float(a3)))
        coeffs.append(tuple(rows))
    return PolyTrajectory("cubic", PiecewisePolynomial(breaks, breaks[:-1], tuple(coeffs)))


def _closed_form(traj, ticks, rate):
    """(N, 9) float64, per axis pos, vel, acc (the board's order)."""
    out = np.empty((len(ticks), 9))
    for n, k in enumerate(ticks):
        p, v, a = traj.reference(int(k) / rate)
        out[n, 0::3], out[n, 1::3], out[n, 2::3] = p, v, a
    return out


@pytest.mark.parametrize("rate,seconds", [(2000.0, 63.0), (200.0, 63.0), (200.0, 3600.0), (2000.0, 3600.0)])
def test_eight_table_within_1e7_of_the_closed_form(rate, seconds):
    tr = trajectory_i()
    table = compile_table(tr.polynomials(), rate)
    n = int(seconds * rate)
    ticks = np.unique(np.concatenate([np.linspace(0, n, 40_000).astype(np.int64), np.arange(n - 2000, n + 1)]))
    got = evaluate(table, ticks).astype(np.float64)
    err = np.abs(got - _closed_form(tr, ticks, rate)).reshape(-1, 3, 3).max(axis=(0, 1))
    assert err[0] <= 1e-7 and err[1] <= 1e-7, err  # pos m, vel m/s (today's figures: ~1.8e-8 both)
    assert err[2] <= 2e-6, err  # acc m/s^2: the degree-5 pieces' truncation (5.6e-7) and rounding
    assert np.all(got[:, 6:] == 0.0) and not np.any(np.signbit(got[:, 6:]))  # phi: +0
    assert table.phi_zero and not table.acc_zero


def test_time_index_is_exact_over_the_tick_range():
    """k step mod 2^64 at any tick (the board's index after k advances, or a seek)."""
    from arssmc_codegen.reftable import index_words

    table = compile_table(trajectory_i().polynomials(), 200.0)
    ks = np.array([0, 1, 720_000, 2 ** 31 + 5, 2 ** 32 - 1], dtype=np.uint64)
    hi, lo = index_words(table, ks)
    for k, h, lw in zip(ks, hi, lo):
        a = (int(k) * table.step) % 2 ** 64
        assert (int(h), int(lw)) == (a >> 32, a & 0xFFFFFFFF)
    # the phase of the hour's last tick is that of t = 3600 s to 1e-12 rad
    a = 720_000 * table.step % 2 ** 64
    assert abs(a / 2 ** 64 * 2 * math.pi - math.fmod(3600.0, 2 * math.pi)) < 1e-12


def test_pieces_shorter_than_a_period_or_too_many_are_refused():
    pp = PiecewisePolynomial((0.0, 0.001, 1.0), (0.0, 0.001), (((0.0,),) * 3, ((0.0,),) * 3), period_s=1.0)
    with pytest.raises(SpecError, match="shorter than one control period"):
        compile_table(pp, 200.0)
    n = TABLE_BYTES_MAX // RECORD_BYTES + 500
    breaks = tuple(float(i) * 0.01 for i in range(n + 1))
    big = PiecewisePolynomial(breaks, breaks[:-1], tuple(((0.001 * i, 0.1), (0.0,), (0.0,)) for i in range(n)))
    with pytest.raises(SpecError, match=r"at most [\d,]+ are available: the first \d+\.\d s of this trajectory would fit"):
        compile_table(big, 200.0)


def test_generate_refuses_a_table_beyond_the_flash_with_exit_2(tmp_path):
    import subprocess
    import sys

    n = TABLE_BYTES_MAX // RECORD_BYTES + 200
    pts = ", ".join(f"[{i * 0.5}, {0.01 * (i % 7)}, 0, 0]" for i in range(n + 1))
    path = tmp_path / "long.toml"
    path.write_text(f'[trajectory]\nwaypoints = [{pts}]\n')
    proc = subprocess.run([sys.executable, "-m", "arssmc", "generate", "--spec", str(DEFAULT), "--out",
                           str(tmp_path / "p"), "--trajectory", str(path)], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "of this trajectory would fit" in proc.stderr


CASES = [("I", PAPER), ("II", DEFAULT), ("cubic", DEFAULT)]


def _trajectory(name):
    if name == "cubic":
        return cubic_path()
    if name == "cubic-far":  # 420 pieces, 81 KB of table: read beyond 64 KB of flash
        return cubic_path(420, 0.05)
    return load_trajectory(name)


def _ticks(name, rate):
    """Consecutive runs over the interesting places and a few jumps (restarts)."""
    if name == "I":
        per = 2 * math.pi * rate
        starts = [0, int(per) - 30, int(63 * rate) - 40, int(3600 * rate) - 40]
    elif name == "II":
        starts = [0, int(20 * rate) - 20, int(40 * rate) - 20, int(120 * rate) - 20]
    elif name == "cubic-far":
        end = int(420 * 0.05 * rate)
        starts = [0, end // 2, end - 300, end - 20]
    else:
        starts = [0, int(0.37 * rate) - 20, int(7.4 * rate) - 20, int(40 * 0.37 * rate) - 20]
    return np.concatenate([np.arange(s, s + 60) for s in starts] + [np.arange(0, 3000)])


@pytest.mark.sil
@pytest.mark.skipif(shutil.which("g++") is None, reason="no host g++ on PATH")
@pytest.mark.parametrize("name,profile", CASES)
def test_host_core_stores_the_model_bits(tmp_path, name, profile):
    from arssmc.sil import SilController

    spec = load_spec(profile)
    traj = _trajectory(name)
    generate(spec, tmp_path / "p", trajectory=traj)
    ctl = SilController(tmp_path / "p", build_dir=tmp_path / "b")
    rate = spec.controller.rate_hz
    n = int(min(traj.duration_s, 30.0) * rate) + 200
    ctl.reset()
    got = np.empty((n, 9), dtype=np.float32)
    for k in range(n):
        pos, vel, _ = traj.reference(k / rate)
        ctl.step((pos, vel, 0.0))
        rp, rv, ra = ctl.reference()
        got[k, 0::3], got[k, 1::3], got[k, 2::3] = rp, rv, ra
    want = evaluate(compile_table(traj.polynomials(), rate), np.arange(n))
    bad = np.nonzero(np.any(got.view(np.uint32) != want.view(np.uint32), axis=1))[0]
    assert len(bad) == 0, (len(bad), bad[:5])


@pytest.mark.emulator
@pytest.mark.parametrize("name,profile", CASES + [("cubic-far", DEFAULT)])
def test_avr_stores_the_model_bits(tmp_path, name, profile):
    from arssmc import sil

    why = sil.avr_tools_missing()
    if why:
        pytest.skip(why)
    spec = load_spec(profile)
    traj = _trajectory(name)
    rate = spec.controller.rate_hz
    generate(spec, tmp_path / "p", trajectory=traj)
    ticks = _ticks(name, rate)
    got, cycles = sil.run_reference_on_avr(tmp_path / "p", ticks, tmp_path / "avr")
    table = compile_table(traj.polynomials(), rate)
    assert name != "cubic-far" or table.n_bytes > 64 * 1024
    want = evaluate(table, ticks)
    bad = np.nonzero(np.any(got.view(np.uint32) != want.view(np.uint32), axis=1))[0]
    assert len(bad) == 0, (len(bad), [(int(ticks[i]), got[i], want[i]) for i in bad[:3]])
    walk = cycles[1:][np.diff(ticks) == 1]
    print(f"\n  reference on the AVR, {name}: {int(walk.max())} cycles max, {walk.mean():.0f} mean")
