"""The compiled reference: any :class:`arssmc.core.ppoly.PiecewisePolynomial` as one table of
fixed-point pieces with an exact time index, and the board's evaluation of it, bit for bit.

Time index: a 64-bit integer ``A = (hi, lo)`` advanced by ``step`` every tick, so sample ``k``
has ``A_k = k step mod 2^64`` exactly (no drift, whatever the run time):

- a table that ends (``period_s`` None): ``step = 2^32``, ``hi`` is the tick count ``k``;
- a periodic table: ``step = round(2^64 h / T)``: ``hi`` counts 2^-32 of the period, ``lo``
  its fraction; after 2^32 ticks the phase is off by at most 2^31 T 2^-64 (3.4e-10 rad on
  trajectory I).

Pieces: piece ``i`` holds ``first_i <= hi < first_{i+1}`` (``first_0 = 0``). For a table
that ends the generator maps each input piece ``b_i < t <= b_{i+1}`` to the ticks it holds
(:func:`last_tick_at_or_before`: the left piece at a break, as the
model), drops the pieces that hold no tick and appends a hold piece (the last pose, zero
velocity and acceleration). Each piece is expanded about its first index ``first`` (time
``t_s``) and normalized by ``L = 2^b`` index units (``2^b > `` the piece's length):
``x = (A - first 2^32) 2^-(32 + b)`` in [0, 1) is the 32-bit ``X = (A - (first, 0)) >> b``
(exact for a table that ends). Long pieces are split until the error bound below holds.

Per piece, axis (x, y, phi) and output (pos: degree 5, vel: 4, acc: 3): an exponent ``q``
and integer coefficients ``c_m = round(a_m 2^q)`` of ``value(x) = sum a_m x^m`` (SI units),
``|sum |a_m|| 2^q <= 2^30``. The board (the runtime's ``firmware/include/ctl_reftable_eval.h``,
which the generated ``src/reference.h`` includes after the table; and :func:`evaluate`, the
same integers):

    Xh, Xl = X >> 16, X & 0xffff
    P2 = Xh Xh + ((Xh Xl) >> 15)                              x^2, 32 bits;  P2h = P2 >> 16
    P3 = P2h Xh + ((P2h Xl) >> 16) + ((P2l Xh) >> 16)         x^3, 32 bits
    P4 = (P2h P2h) >> 16, P5 = (P4 Xh) >> 16                  16 bits
    M32(c, P) = ch Ph + ((ch Pl) >> 16) + ((cl Ph) >> 16)     (ch = c >> 16 signed, cl = c & 0xffff)
    M16(c, P) = ch P + ((cl P) >> 16)
    R = c0 + M32(c1, X) + M32(c2, P2) + M32(c3, P3) + M16(c4, P4) + M16(c5, P5)   (int32)

and the output is float32(R 2^-q), rounded to nearest even once (an integer R = 0 gives
+0). Every product is 16 x 16 bits; every shift is arithmetic (floor).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from arssmc.core.errors import SpecError
from arssmc.core.ppoly import PiecewisePolynomial, reduce_heading

DEGREES = (5, 4, 3)  # pos, vel, acc
N_COEF = tuple(d + 1 for d in DEGREES)  # 6, 5, 4
N_PER_AXIS = sum(N_COEF)  # 15
RECORD_BYTES = 4 + 1 + 9 + 4 * 3 * N_PER_AXIS  # first, shift, q[9], c[3][15]: 194 (ctl_reftable.h)
CHUNK_BYTES = 32767  # one C array of the AVR at most (size_t is 16 bits)
PIECES_PER_CHUNK = 1 << int(math.log2(CHUNK_BYTES // RECORD_BYTES))  # 128
# Application flash of the Mega ADK (253,952 bytes below the boot loader) less what the
# firmware's code and other data take at most (the largest build is below 40 KB).
FLASH_APP_BYTES = 253_952
FLASH_CODE_RESERVE_BYTES = 49_152
TABLE_BYTES_MAX = FLASH_APP_BYTES - FLASH_CODE_RESERVE_BYTES
SCALE_BITS = 30  # |R| <= 2^30 over a piece
ERROR_UNITS_MAX = 24.0  # pieces are split until the arithmetic's bound is at most this many units of R


@dataclass(frozen=True)
class Piece:
    first: int  # first time-index high word of the piece
    shift: int  # b: X = (A - (first, 0)) >> b
    q: tuple[int, ...]  # 9 exponents: axis-major (x pos, vel, acc, y ..., phi ...)
    c: tuple[tuple[int, ...], ...]  # per axis: pos c0..c5, vel c0..c4, acc c0..c3
    t0_s: float  # start time of the piece (for comments)
    err: tuple[float, ...]  # bound of the fixed-point error per output (9, SI units, before float32)


@dataclass(frozen=True)
class RefTable:
    periodic: bool
    step: int  # time-index increment per tick (64 bits)
    pieces: tuple[Piece, ...]
    phi_zero: bool  # phi, its rate and acceleration are +0 everywhere
    acc_zero: bool  # every acceleration is +0
    rate_hz: float
    duration_s: float  # the input's last break (the period for a periodic table)

    @property
    def n_bytes(self) -> int:
        return RECORD_BYTES * len(self.pieces)

    def error_bounds(self) -> dict[str, float]:
        """Largest fixed-point error bound over the pieces, per output kind (SI units)."""
        out = {}
        for o, name in enumerate(("pos", "vel", "acc")):
            out[name] = max(p.err[3 * j + o] for p in self.pieces for j in range(3))
        return out

    def record(self, p: Piece) -> bytes:
        flat = [v for axis in p.c for v in axis]
        return struct.pack(f"<IB9B{len(flat)}i", p.first, p.shift, *p.q, *flat)


# ----------------------------------------------------------------------------- compile
def last_tick_at_or_before(t_s: float, rate_hz: float) -> int:
    """Largest ``k >= 0`` with ``k / rate_hz <= t_s`` in float64 (the sim's ``t_k = k / rate``)."""
    k = max(0, int(math.floor(t_s * rate_hz)))
    while (k + 1) / rate_hz <= t_s:
        k += 1
    while k > 0 and k / rate_hz > t_s:
        k -= 1
    return k


def _shift_poly(c: np.ndarray, delta: float) -> np.ndarray:
    """Coefficients of ``p(tau + delta)`` in powers of ``tau`` (``c``: ascending, float64)."""
    n = len(c)
    out = np.zeros(n)
    for j in range(n):
        out[j] = sum(math.comb(m, j) * c[m] * delta ** (m - j) for m in range(j, n))
    return out


def _quantize(a: np.ndarray) -> tuple[int, tuple[int, ...], float]:
    """``(q, ints, bound)``: the exponent, the coefficients rounded at it and the bound of the
    evaluation's error in units of 2^-q (coefficient roundings, the floors and the 16-bit
    powers' truncations)."""
    big = float(np.sum(np.abs(a)))
    if big == 0.0:
        return 0, (0,) * len(a), 0.0
    q = math.floor(math.log2(2.0 ** SCALE_BITS / big))
    if q > 126:
        q = 126
    if q < 0:
        raise SpecError("trajectory", f"a reference value of {big:g} is beyond the board's range (2^30)")
    ints = tuple(int(round(float(v) * 2.0 ** q)) for v in a)
    bound = 0.0
    for m, c in enumerate(ints):
        if c:  # a zero coefficient adds exactly 0
            bound += 0.5 + (0.0 if m == 0 else 3.0 if m <= 3 else 2.0 + (2 * m - 1) * abs(c) * 2.0 ** -16)
    return q, ints, bound


def _piece(coef: np.ndarray, t_s: float, first: int, shift: int, unit_s: float) -> Piece:
    """One table piece from the polynomial ``coef`` (3 x 6, powers of ``t - t_s``, SI)."""
    L = 2.0 ** shift * unit_s
    qs, cs, errs = [], [], []
    for j in range(3):
        a = coef[j]
        pos = np.array([a[m] * L ** m for m in range(6)])
        vel = np.array([(m + 1) * a[m + 1] * L ** m for m in range(5)])
        acc = np.array([(m + 1) * (m + 2) * a[m + 2] * L ** m for m in range(4)])
        row: list[int] = []
        for vals in (pos, vel, acc):
            q, ints, bound = _quantize(vals)
            qs.append(q)
            row.extend(ints)
            errs.append(bound * 2.0 ** -q)
        cs.append(tuple(row))
    return Piece(first, shift, tuple(qs), tuple(cs), t_s, tuple(errs))


def _split(coef: np.ndarray, t_s: float, first: int, length: int, unit_s: float, out: list[Piece]) -> None:
    """Append the pieces of index range ``[first, first + length)`` (``coef`` expanded about its
    start ``t_s``), halved until the arithmetic's bound holds (or a piece is one unit long)."""
    shift = (length - 1).bit_length()  # 2^shift >= length: x in [0, 1)
    p = _piece(coef, t_s, first, shift, unit_s)
    if length > 1 and max(e * 2.0 ** q for e, q in zip(p.err, p.q)) > ERROR_UNITS_MAX:
        half = length // 2
        _split(coef, t_s, first, half, unit_s, out)
        _split(_shift_poly_rows(coef, half * unit_s), t_s + half * unit_s, first + half, length - half,
               unit_s, out)
        return
    out.append(p)


def _coef_matrix(pp: PiecewisePolynomial, i: int) -> np.ndarray:
    out = np.zeros((3, 6))
    for j, c in enumerate(pp.coeffs[i]):
        out[j, :len(c)] = c
    return out


def _shift_poly_rows(coef: np.ndarray, delta: float) -> np.ndarray:
    return np.array([_shift_poly(coef[j], delta) for j in range(3)])


def compile_table(pp: PiecewisePolynomial, rate_hz: float, max_bytes: int | None = TABLE_BYTES_MAX,
                  field: str = "experiment.trajectory") -> RefTable:
    """The board's table of ``pp`` sampled at ``rate_hz`` (see the module docstring). Raises
    :class:`SpecError` (exit 2) when it needs more than ``max_bytes`` of flash, saying how long a
    stretch of this trajectory would fit. The heading is reduced modulo 2 pi piece by piece
    first (:func:`arssmc.core.ppoly.reduce_heading`), so a reference of any number of turns
    keeps float32's resolution on the board."""
    pp = reduce_heading(pp)
    pieces: list[Piece] = []
    if pp.period_s is None:
        h = 1.0 / rate_hz
        k_next = 0
        for i in range(pp.n_pieces):
            k_last = last_tick_at_or_before(pp.breaks_s[i + 1], rate_hz)
            if k_last < k_next:
                continue  # no tick in this piece
            if k_last >= 2 ** 31:
                raise SpecError(field, f"piece {i} ends beyond 2^31 ticks")
            t_s = k_next / rate_hz
            coef = _shift_poly_rows(_coef_matrix(pp, i), t_s - pp.origins_s[i])
            _split(coef, t_s, k_next, k_last - k_next + 1, h, pieces)
            k_next = k_last + 1
        end = pp.evaluate(pp.breaks_s[-1])[0]
        hold = np.zeros((3, 6))
        hold[:, 0] = end
        p = _piece(hold, k_next / rate_hz, k_next, 0, h)
        pieces.append(Piece(p.first, 32, p.q, p.c, p.t0_s, p.err))  # X = the tick offset, unused
        step = 1 << 32
    else:
        T = Fraction(pp.period_s)
        step = round(Fraction(2 ** 64) / (Fraction(rate_hz) * T))
        unit_s = pp.period_s / 2 ** 32
        firsts = [math.ceil(Fraction(b) * 2 ** 32 / T) for b in pp.breaks_s[:-1]] + [2 ** 32]
        for i in range(pp.n_pieces):
            length = firsts[i + 1] - firsts[i]
            if length * 2 ** 32 < step:
                raise SpecError(field, f"periodic piece {i} is shorter than one control period "
                                       f"({pp.breaks_s[i + 1] - pp.breaks_s[i]:g} s < {1.0 / rate_hz:g} s)")
            t_s = float(firsts[i] * T / 2 ** 32)
            coef = _shift_poly_rows(_coef_matrix(pp, i), t_s - pp.origins_s[i])
            _split(coef, t_s, firsts[i], length, unit_s, pieces)
    phi_zero = all(v == 0 for p in pieces for v in p.c[2])
    acc_zero = all(v == 0 for p in pieces for j in range(3) for v in p.c[j][11:])
    table = RefTable(pp.period_s is not None, step, tuple(pieces), phi_zero, acc_zero, float(rate_hz),
                     float(pp.breaks_s[-1]))
    if max_bytes is not None and table.n_bytes > max_bytes:
        fit = max_bytes // RECORD_BYTES - 1
        t_fit = pieces[fit].t0_s if fit >= 0 else 0.0
        raise SpecError(field, f"the reference table needs {table.n_bytes:,} bytes of flash "
                               f"({len(pieces):,} pieces of {RECORD_BYTES} bytes), at most {max_bytes:,} "
                               f"are available: the first {t_fit:.1f} s of this trajectory would fit "
                               f"(of {pp.breaks_s[-1]:.1f} s)")
    return table


# ----------------------------------------------------------------------------- evaluate
def _floor_shift(x: np.ndarray, n: int) -> np.ndarray:
    return np.right_shift(x, n)


def index_words(table: RefTable, k) -> tuple[np.ndarray, np.ndarray]:
    """``(hi, lo)`` of the time index ``k step mod 2^64`` at ticks ``k`` (uint64 arrays)."""
    a = np.asarray(k, dtype=np.uint64) * np.uint64(table.step)  # wraps modulo 2^64
    return a >> np.uint64(32), a & np.uint64(0xFFFFFFFF)


def evaluate(table: RefTable, k) -> np.ndarray:
    """What the board stores at ticks ``k``: (N, 9) float32, per axis pos, vel, acc."""
    k = np.atleast_1d(np.asarray(k, dtype=np.int64))
    hi, lo = index_words(table, k)
    firsts = np.array([p.first for p in table.pieces], dtype=np.uint64)
    idx = np.searchsorted(firsts, hi, side="right") - 1
    shift = np.array([p.shift for p in table.pieces], dtype=np.uint64)[idx]
    o = (((hi - firsts[idx]) & np.uint64(0xFFFFFFFF)) << np.uint64(32)) | lo
    X = ((o >> shift) & np.uint64(0xFFFFFFFF)).astype(np.int64)
    xh, xl = X >> 16, X & 0xFFFF
    p2 = xh * xh + ((xh * xl) >> 15)
    p2h = p2 >> 16
    p3 = p2h * xh + ((p2h * xl) >> 16) + (((p2 & 0xFFFF) * xh) >> 16)
    p4 = (p2h * p2h) >> 16
    p5 = (p4 * xh) >> 16
    pw32 = (X, p2, p3)
    pw16 = (p4, p5)
    C = np.array([p.c for p in table.pieces], dtype=np.int64)[idx]  # (N, 3, 15)
    Q = np.array([p.q for p in table.pieces], dtype=np.int64)[idx]  # (N, 9)
    out = np.empty((len(k), 9), dtype=np.float32)
    for j in range(3):
        base = 0
        for o_, n in enumerate(N_COEF):
            c = C[:, j, base:base + n]
            r = c[:, 0].copy()
            for m in range(1, n):
                cm = c[:, m]
                ch, cl = cm >> 16, cm & 0xFFFF
                if m <= 3:
                    P = pw32[m - 1]
                    ph, pl = P >> 16, P & 0xFFFF
                    r = r + ch * ph + ((ch * pl) >> 16) + ((cl * ph) >> 16)
                else:
                    P = pw16[m - 4]
                    r = r + ch * P + ((cl * P) >> 16)
            r = ((r + 2 ** 31) & 0xFFFFFFFF) - 2 ** 31
            out[:, 3 * j + o_] = to_float32(r, Q[:, 3 * j + o_])
            base += n
    return out


def to_float32(r: np.ndarray, q: np.ndarray) -> np.ndarray:
    """float32(r 2^-q), round to nearest even, +0 for r = 0 (the board's conversion)."""
    r = np.asarray(r, dtype=np.int64)
    f = r.astype(np.float64)  # exact: |r| < 2^53
    v = (f.astype(np.float32)).astype(np.float64)  # one rounding to 24 bits (nearest even)
    return (v * np.exp2(-q.astype(np.float64))).astype(np.float32)  # exact scaling (normal range)
