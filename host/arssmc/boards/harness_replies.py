"""The harness's control channel, host side: its reply lines and what they decode to.

Contract: one function per reply (:func:`slice_result`, :func:`parse_regions`,
:func:`parse_pairs`, :func:`parse_stack`, :func:`parse_isr`, :func:`parse_calls`,
:func:`parse_snaps`) turns an ``OK ...`` line of the harness into frozen dataclasses /
named tuples; a malformed slice reply raises :class:`EmulatorError`. No I/O here: the
board (:class:`arssmc.boards.emulated.EmulatedBoard`) sends the commands and reads the lines.

Control channel of the harness (one reply line per command; ``host/simavr_board/command.c``
has the details)::

    READY pty=<path> pid=<n> f_cpu=16000000 baud=<b> frame_cycles=<n> pwm=<pins> dir=<pins>
          max_cycles=<n> batch=<n>
    RUN <cycles> [rx=<total>]
                      -> OK cycle=<n> state=<s> pwm=<d,..> dir=<0101..> pwm_changed=<c,..>
                            dir_changed=<c,..> rxq=<n> txq=<n> rx_total=<n> tx_total=<n>
    REALTIME <s> [rx=<total>]
                      -> as RUN, plus wall_s=<f> lag_max_us=<n> interrupted=<0|1> opens=<n>
                            reanchors=<n> lost_s=<f>   (the next command ends it early)
    STOP              -> OK cycle=<n> opens=<n>
    FLASH <addr> <len> -> OK addr=<a> len=<n> data=<hex>
    REGIONS           -> OK regions=<k> unmatched=<u> <id>:<count>:<last>:<min>:<max>:<sum>:
                            <wcount>:<wmin>:<wmax>:<wsum> ...
    PAIRS             -> OK pairs=<k> dropped=<d> <id>:<begin>:<end>:<isr_cycles>:<isr_count> ...
    RESET             -> OK cycle=<n> resets=<k>
    STATS             -> OK cycle=<n> state=<s> key=value ...
    STACK [lo]        -> OK from=<lo> lowest=<a> ramend=<r> used=<n>   (needs --paint ADDR)
    ISR               -> OK vectors=<k> <vec>:<count>:<sum>:<max>:<c0>:<s0>:<c1>:<s1>:<c2>:<s2> ...
    CALLS             -> OK calls=<k> <pc>:<count>:<sum>:<min>:<max>:<ocount>:<osum>:<omin>:<omax> ...
    SNAPS             -> OK snaps=<k> dropped=<d> <cycle>:<pcount>:<psum>:<c0>:<s0>:<c1>:<s1>:<c2>:<s2> ...
    QUIT              -> OK bye
    (any error)       -> ERR <reason>

PWM duties come from the timer registers (simavr does not toggle phase-correct PWM pins):
phase-correct modes give ``OCR / TOP``, fast PWM modes ``(OCR + 1) / (TOP + 1)`` (what the
pin really does; timer 0, pins 4 and 13, under Arduino's init), inverted for COM = 3; a
disconnected channel (Arduino's ``analogWrite(0)`` / ``(255)``) gives its PORT bit, 0 or 1.
TOP follows the waveform mode (0xFF/0x1FF/0x3FF, ICRn or OCRnA).

Regions: the firmware writes ``v`` (1..127) to GPIOR0 to begin region ``v`` and
``0x80 | v`` to end it; a duration counts the cycles between the two marker writes
(from the end of the begin-marker instruction to the start of the end-marker one),
interrupts included. Each recorded occurrence (:meth:`EmulatedBoard.region_pairs`) also
carries the ISR runs that took place inside it, so :attr:`RegionPair.net_cycles` gives the
cycles of the region's own code exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .emulated_mcu import F_CPU, SIMAVR_ISR_CHARGE_CYCLES
from .simavr_harness import EmulatorError


@dataclass(frozen=True)
class SliceResult:
    """State of the board at the end of a run slice.

    Attributes
    ----------
    cycle : int
        CPU cycle count at the end of the slice (cycles since start; a RESET does not
        rewind it).
    pwm_duties : tuple of float
        Duty in [0, 1] per requested PWM pin, the value held at the end of the slice
        (NaN if the timer is in a non-PWM waveform mode with the channel connected).
    dir_levels : tuple of int
        PORT bit (0/1) per requested direction pin.
    state : str
        ``running``, ``sleeping``, ``crashed``, ``done`` or ``capped`` (``--max-cycles``).
    pwm_changed : tuple of int
        Cycle of the last change of each PWM duty (0 = never changed).
    dir_changed : tuple of int
        Cycle of the last change of each direction pin (0 = never changed).
    rx_pending : int
        Host bytes not yet fed to the UART (waiting for frame time or XON).
    tx_pending : int
        Firmware bytes not yet written to the pty (only if the host stopped reading).
    rx_total : int
        Bytes taken from the pty since start (host -> board).
    tx_total : int
        Bytes written to the pty since start (board -> host).
    wall_s : float or None
        Wall-clock duration of a realtime slice.
    lag_max_us : float or None
        Worst lag behind the wall clock during a realtime slice.
    interrupted : bool
        The realtime slice was ended early by :meth:`EmulatedBoard.stop`.
    reanchors, lost_s : int, float
        Since start: how often realtime pacing gave up catching up (``max_lag_us``) and
        the wall time given up that way.
    """

    cycle: int
    pwm_duties: tuple[float, ...]
    dir_levels: tuple[int, ...]
    state: str
    pwm_changed: tuple[int, ...] = ()
    dir_changed: tuple[int, ...] = ()
    rx_pending: int = 0
    tx_pending: int = 0
    rx_total: int = 0
    tx_total: int = 0
    wall_s: float | None = None
    lag_max_us: float | None = None
    interrupted: bool = False
    reanchors: int = 0
    lost_s: float = 0.0

    @property
    def time_s(self) -> float:
        """Emulated time at the end of the slice, in seconds."""
        return self.cycle / F_CPU


@dataclass(frozen=True)
class StackMark:
    """Stack high-water mark from painting (:meth:`EmulatedBoard.stack`).

    Attributes
    ----------
    from_addr : int
        First data address scanned (the paint start).
    lowest_addr : int
        Lowest address at or above ``from_addr`` that no longer holds the pattern
        (``ramend + 1`` when none).
    ramend : int
        Last SRAM address (0x21FF on the ATmega2560).
    used_bytes : int
        ``ramend + 1 - lowest_addr``: deepest stack since start or the last reset.
    """

    from_addr: int
    lowest_addr: int
    ramend: int
    used_bytes: int

    @property
    def free_bytes(self) -> int:
        """Painted bytes never touched: the gap left between static data and the stack."""
        return self.lowest_addr - self.from_addr


@dataclass(frozen=True)
class IsrStats:
    """Cycles of one interrupt vector's ISR runs since start (:meth:`EmulatedBoard.interrupts`).

    Durations run from the vector entry to the start of the RETI as simavr times them; the
    ATmega2560 adds 5 cycles of interrupt response and 5 of RETI to each
    (:data:`ISR_HW_OVERHEAD_CYCLES`).

    Attributes
    ----------
    vector, count, sum_cycles, max_cycles : int
    in_region_count, in_region_cycles : int
        Runs that began while a GPIOR0-marked region was open.
    in_call_count, in_call_cycles : int
        Runs that began outside regions during a profiled call.
    idle_count, idle_cycles : int
        Runs that began outside both.
    """

    vector: int
    count: int
    sum_cycles: int
    max_cycles: int
    in_region_count: int
    in_region_cycles: int
    in_call_count: int
    in_call_cycles: int
    idle_count: int
    idle_cycles: int

    @property
    def mean_cycles(self) -> float:
        return self.sum_cycles / self.count if self.count else math.nan


@dataclass(frozen=True)
class CallStats:
    """Cycles of the calls of one profiled function (:meth:`EmulatedBoard.calls`).

    A call lasts from the end of its CALL to the end of its RET (interrupts included);
    ``outside_*`` covers the calls that began while no GPIOR0 region was open.
    """

    pc: int
    count: int
    sum_cycles: int
    min_cycles: int
    max_cycles: int
    outside_count: int
    outside_sum_cycles: int
    outside_min_cycles: int
    outside_max_cycles: int


@dataclass(frozen=True)
class Snapshot:
    """Running totals at one begin of the ``snap_region`` (:meth:`EmulatedBoard.snapshots`).

    ``call_*``: profiled calls that began outside any region (count, cycles); ``isr_*``:
    ISR runs per context as in :class:`IsrStats`, summed over the vectors.
    """

    cycle: int
    call_count: int
    call_cycles: int
    isr_in_region_count: int
    isr_in_region_cycles: int
    isr_in_call_count: int
    isr_in_call_cycles: int
    isr_idle_count: int
    isr_idle_cycles: int


@dataclass(frozen=True)
class RegionStats:
    """Cycle statistics of one GPIOR0-marked code region.

    Attributes
    ----------
    count, last_cycles, min_cycles, max_cycles, sum_cycles : int
        Since the start of the run.
    window_count, window_min_cycles, window_max_cycles, window_sum_cycles : int
        Since the previous :meth:`EmulatedBoard.regions` call (0 when empty).
    """

    count: int
    last_cycles: int
    min_cycles: int
    max_cycles: int
    sum_cycles: int
    window_count: int
    window_min_cycles: int
    window_max_cycles: int
    window_sum_cycles: int

    @property
    def mean_cycles(self) -> float:
        """Mean duration since the start, in cycles (NaN if never completed)."""
        return self.sum_cycles / self.count if self.count else math.nan

    @property
    def max_s(self) -> float:
        """Longest duration since the start, in seconds."""
        return self.max_cycles / F_CPU


class RegionPair(NamedTuple):
    """One completed occurrence of a GPIOR0-marked region (:meth:`EmulatedBoard.region_pairs`).

    ``isr_cycles`` / ``isr_count``: the outermost ISR runs that the CPU entered while this
    occurrence was open and that returned before it ended (regions nest: a run inside a
    phase also belongs to the enclosing step), their durations as :class:`IsrStats` times
    them (vector entry to the start of RETI) and their number.
    """

    region: int
    begin: int
    end: int
    isr_cycles: int
    isr_count: int

    @property
    def cycles(self) -> int:
        """Duration, interrupts included (``end - begin``)."""
        return self.end - self.begin

    @property
    def net_cycles(self) -> int:
        """Cycles of the region's own code: the duration minus its ISR runs and simavr's
        response + RETI charge for each (:data:`SIMAVR_ISR_CHARGE_CYCLES`), which the
        duration holds but ``isr_cycles`` does not. Exact on simavr's timeline."""
        return self.cycles - self.isr_cycles - SIMAVR_ISR_CHARGE_CYCLES * self.isr_count


def reply_fields(line: str) -> dict[str, str]:
    """The ``key=value`` tokens of a reply line (after its first word)."""
    out: dict[str, str] = {}
    for tok in line.split()[1:]:
        key, sep, val = tok.partition("=")
        if sep:
            out[key] = val
    return out


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",")) if text else ()


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",")) if text else ()


def slice_result(f: dict[str, str], line: str) -> SliceResult:
    """The :class:`SliceResult` of a RUN / REALTIME reply ``line`` (its fields ``f``)."""
    try:
        return SliceResult(
            cycle=int(f["cycle"]), pwm_duties=_floats(f["pwm"]),
            dir_levels=tuple(int(c) for c in f["dir"]), state=f["state"],
            pwm_changed=_ints(f["pwm_changed"]), dir_changed=_ints(f["dir_changed"]),
            rx_pending=int(f["rxq"]), tx_pending=int(f["txq"]),
            rx_total=int(f["rx_total"]), tx_total=int(f["tx_total"]),
            wall_s=float(f["wall_s"]) if "wall_s" in f else None,
            lag_max_us=float(f["lag_max_us"]) if "lag_max_us" in f else None,
            interrupted=f.get("interrupted") == "1",
            reanchors=int(f.get("reanchors", 0)), lost_s=float(f.get("lost_s", 0.0)))
    except (KeyError, ValueError) as e:
        raise EmulatorError(f"unexpected slice reply {line!r}: {e}") from None


def parse_regions(line: str) -> tuple[int, dict[int, RegionStats]]:
    """REGIONS reply: the count of unmatched end markers, and the statistics per region."""
    unmatched = int(reply_fields(line)["unmatched"])
    out: dict[int, RegionStats] = {}
    for tok in line.split()[3:]:
        vals = [int(v) for v in tok.split(":")]
        out[vals[0]] = RegionStats(*vals[1:10])
    return unmatched, out


def parse_pairs(line: str) -> tuple[int, list[RegionPair]]:
    """PAIRS reply: the occurrences dropped for want of room, and the recorded ones."""
    dropped = int(reply_fields(line)["dropped"])
    return dropped, [RegionPair(*(int(v) for v in tok.split(":"))) for tok in line.split()[3:]]


def parse_stack(line: str) -> StackMark:
    """STACK reply."""
    f = reply_fields(line)
    return StackMark(int(f["from"]), int(f["lowest"]), int(f["ramend"]), int(f["used"]))


def parse_isr(line: str) -> dict[int, IsrStats]:
    """ISR reply: the statistics per interrupt vector."""
    out: dict[int, IsrStats] = {}
    for tok in line.split()[2:]:
        vals = [int(v) for v in tok.split(":")]
        out[vals[0]] = IsrStats(*vals)
    return out


def parse_calls(line: str) -> dict[int, CallStats]:
    """CALLS reply: the statistics per profiled function (by its byte address)."""
    out: dict[int, CallStats] = {}
    for tok in line.split()[2:]:
        vals = [int(v) for v in tok.split(":")]
        out[vals[0]] = CallStats(*vals)
    return out


def parse_snaps(line: str) -> tuple[int, list[Snapshot]]:
    """SNAPS reply: the snapshots dropped for want of room, and the recorded ones."""
    dropped = int(reply_fields(line)["dropped"])
    return dropped, [Snapshot(*(int(v) for v in tok.split(":"))) for tok in line.split()[3:]]
