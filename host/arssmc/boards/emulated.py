"""The emulated board: a firmware ELF on simavr's ATmega2560, driven from Python.

The harness ``host/simavr_board/build/arssmc-board`` (built from ``board.c`` with
``make -C host/simavr_board``) runs the firmware at 16 MHz, bridges USART0 to a pty of
its own and answers a line-based control channel on stdin/stdout. This module starts it,
speaks that channel and gives the results as dataclasses.

Two ways to run:

- ``mode="lockstep"``: the CPU runs only inside :meth:`EmulatedBoard.run_cycles` /
  :meth:`EmulatedBoard.run_seconds` slices, so the plant's time is the emulator's time and
  a closed-loop run is deterministic and independent of host load. Bytes written to the
  pty before a slice are fed to the UART during it (at the line's frame time); bytes the
  firmware sent during the slice are on the pty when the call returns.
- ``mode="realtime"``: :meth:`EmulatedBoard.run_seconds` paces the emulator to the wall
  clock (use :meth:`EmulatedBoard.start_seconds` / :meth:`EmulatedBoard.wait` to talk to
  the board over the pty meanwhile).

The CPU is held after start until the first slice, so nothing the firmware prints at boot
is lost before the host opens the pty (the Mega's DTR auto-reset does the same).

As a serial device (:func:`emulated_mega_adk`, ``python -m arssmc.boards.emulated``): the
Mega ADK's own stk500v2 boot loader with its fuses, a reset on every open of the pty, real
time at a real-time priority; ``arssmc flash`` uploads through the boot loader and
``arssmc hil --board serial`` runs on the same pty (``docs/emulated-board.md``).

Example::

    with EmulatedBoard("fw.elf", pwm_pins=(2, 3, 5, 6), dir_pins=(22, 23)) as board:
        port = board.open_serial()
        res = board.run_seconds(0.005)      # one 200 Hz control period
        print(res.pwm_duties, res.dir_levels, port.read(4096))

Control channel of the harness (one reply line per command; ``board.c`` has the details)::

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

Determinism: a lockstep slice waits until every byte written through an
:meth:`EmulatedBoard.open_serial` port has reached the harness (pty writes arrive with a
small kernel delay), and returns only when all the firmware's output of the slice is
readable. Bytes written to the pty by other means should be announced with
:meth:`EmulatedBoard.count_written`.

Regions: the firmware writes ``v`` (1..127) to GPIOR0 to begin region ``v`` and
``0x80 | v`` to end it; a duration counts the cycles between the two marker writes
(from the end of the begin-marker instruction to the start of the end-marker one),
interrupts included. Each recorded occurrence (:meth:`EmulatedBoard.region_pairs`) also
carries the ISR runs that took place inside it, so :attr:`RegionPair.net_cycles` gives the
cycles of the region's own code exactly.

Measuring aids (used by ``arssmc timing``):

- stack painting (``stack_paint_from``): the harness fills the data space from that address
  up to RAMEND with 0xA5 before the CPU first runs and after every reset;
  :meth:`EmulatedBoard.stack` reports the lowest address that lost the pattern, i.e. the
  stack's high-water mark (:func:`elf_symbols` reads ``__heap_start``/``__bss_end``);
- interrupt accounting (always on): :meth:`EmulatedBoard.interrupts` gives per vector the
  count and cycles of every ISR run, split by what it interrupted (a marked region, a
  profiled call, neither);
- call profiling (``profile_pcs``, lockstep with ``batch_cycles=1``): every call of the
  functions at those byte addresses is timed; :meth:`EmulatedBoard.calls`;
- snapshots (``snap_region``): at every begin of that region the harness records the
  running totals of the profiled calls made outside regions and of the ISRs per context,
  so the work between two control steps can be told apart exactly;
  :meth:`EmulatedBoard.snapshots`.
"""

from __future__ import annotations

import fcntl
import math
import os
import select
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, NamedTuple

import serial  # pyserial

from arssmc.core import elf, resources
from arssmc.core.errors import BoardError

F_CPU = 16_000_000
"""CPU clock of the emulated ATmega2560 in Hz (the Mega ADK's crystal)."""

PWM_PINS = (2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 44, 45, 46)
"""Arduino Mega pins whose PWM duty the harness can recover."""

ARDUINO_AVR_DIR = Path(os.environ.get("ARSSMC_ARDUINO_AVR_DIR") or "/usr/share/arduino/hardware/arduino/avr")
"""Arduino AVR core tree (Debian package arduino-core-avr; ``$ARSSMC_ARDUINO_AVR_DIR`` overrides)."""
MEGA_ADK_BOOTLOADER = ARDUINO_AVR_DIR / "bootloaders" / "stk500v2" / "stk500boot_v2_mega2560.hex"
"""The boot loader ``boards.txt`` names for the Mega ADK (megaADK.bootloader.file)."""
MEGA_ADK_FUSES = (0xFF, 0xD8, 0xFD)
"""Low, high, extended fuses of the Mega ADK (boards.txt): BOOTRST programmed, 4096-word boot
section at byte 0x3E000."""

_BOARD_DIR = resources.harness_source_dir()
_BUILD_DIR = resources.harness_build_dir()
_HARNESS = _BUILD_DIR / "arssmc-board"
_SOURCES = ("board.c", "Makefile")
_HARNESS_ENV = "ARSSMC_BOARD_HARNESS"


class EmulatorError(BoardError):
    """The emulated board could not be built, started or driven."""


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


ISR_HW_OVERHEAD_CYCLES = 10
"""Cycles to add to a measured ISR duration (vector entry to the start of RETI) for the
ATmega2560's real cost: 5 of interrupt response (3-byte PC push and jump) and 5 of RETI."""

SLEEP_WAKE_CYCLES = 5
"""Extra interrupt response when the interrupt wakes the CPU from a sleep mode (ATmega2560
datasheet: +5 cycles; IDLE mode has no start-up time). The firmware sleeps in IDLE between
periods (rt_hal_idle), and simavr does not charge it: arssmc.timing adds it to every ISR
outside the step and the decoding, an upper bound (some of them interrupt the polling loop)."""

SIMAVR_ISR_SHORTFALL_CYCLES = 5
"""Cycles per interrupt by which simavr's timeline is shorter than the ATmega2560's: simavr
charges 5 for response + RETI together (a ``sei; nop; nop; cli`` region with one empty ISR
takes 12 cycles in simavr, 17 on the MCU; hil_tests/test_timing_emulated.py), the MCU 10. A
marked region that an ISR ran in is this much longer on the real MCU per ISR."""

SIMAVR_ISR_CHARGE_CYCLES = ISR_HW_OVERHEAD_CYCLES - SIMAVR_ISR_SHORTFALL_CYCLES
"""Cycles simavr charges per interrupt for response + RETI (5): on simavr's timeline they lie
inside a region an ISR ran in, but outside the ISR's measured duration (vector entry to the
start of RETI). The ``sei; nop; nop; cli`` region above: 12 = 4 of its own code + the empty
ISR's 3 + 5."""

VECTOR_NAMES = {23: "TIMER0_OVF", 25: "USART0_RX", 26: "USART0_UDRE", 27: "USART0_TX"}
"""ATmega2560 vector numbers of the interrupts an Arduino firmware normally runs."""


def elf_symbols(elf_path: str | os.PathLike) -> dict[str, int]:
    """``{name: value}`` of the ELF's symbol table (:func:`arssmc.core.elf.symbols`).

    Data-space symbols keep their 0x800000 offset (``__bss_end`` = 0x8005b3); subtract it for
    a data address.
    """
    try:
        return elf.symbols(elf_path)
    except elf.ElfError as exc:
        raise EmulatorError(str(exc)) from None


def set_realtime_priority(pid: int, priority: int) -> bool:
    """Put process ``pid`` (0 = this one) under ``SCHED_RR`` at ``priority`` (1..99); False,
    and nothing changed, where that is not permitted (no CAP_SYS_NICE) or not available."""
    try:
        os.sched_setscheduler(pid, os.SCHED_RR, os.sched_param(int(priority)))
    except (AttributeError, OSError, ValueError):
        return False
    return True


BOARD_RT_PRIORITY = 2
"""Real-time priority of a free-running emulated Mega (:func:`emulated_mega_adk`): above
:data:`HOST_RT_PRIORITY`, so the host program never delays the board's clock."""
HOST_RT_PRIORITY = 1
"""Real-time priority for a host program driving that board in real time."""


def emulated_mega_adk(elf_path: str | os.PathLike | None = None, **kwargs) -> "EmulatedBoard":
    """An emulated Mega ADK that behaves like the real one on a serial port: Arduino's
    stk500v2 boot loader with the Mega ADK fuses, a reset on every open of its pty (the DTR
    pulse), real time at :data:`BOARD_RT_PRIORITY` with simavr batching, and the application
    section erased unless ``elf_path`` is given. Start it, then
    ``start_seconds(...)`` to let it run while ``arssmc flash`` / ``arssmc hil --board serial``
    use :attr:`EmulatedBoard.pty_path`. ``kwargs`` override the constructor's arguments."""
    opts = dict(bootloader=MEGA_ADK_BOOTLOADER, reset_on_open=True, mode="realtime",
                batch_cycles=1000, rt_priority=BOARD_RT_PRIORITY)
    opts.update(kwargs)
    return EmulatedBoard(elf_path, **opts)


def elf_flash_image(elf_path: str | os.PathLike) -> bytes:
    """The bytes an ELF puts into flash from address 0 (:func:`arssmc.core.elf.flash_image`):
    what a programmer writes and reads back."""
    try:
        return elf.flash_image(elf_path)
    except elf.ElfError as exc:
        raise EmulatorError(str(exc)) from None


def stack_paint_address(elf_path: str | os.PathLike) -> int:
    """Data address where a firmware's free RAM begins (end of .data/.bss/.noinit, the heap start)."""
    syms = elf_symbols(elf_path)
    names = ("__heap_start", "__noinit_end", "_end", "__bss_end", "__data_end")
    found = [syms[n] & 0xFFFF for n in names if n in syms and syms[n] >= 0x800000]
    if not found:
        raise EmulatorError(f"{elf_path}: none of {', '.join(names)} in its symbol table")
    return max(found)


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

    @property
    def max_s(self) -> float:
        """Longest duration since the start, in seconds."""
        return self.max_cycles / F_CPU


def _newest_source_mtime() -> float:
    return max((_BOARD_DIR / s).stat().st_mtime for s in _SOURCES if (_BOARD_DIR / s).exists())


def _simavr_dev_present() -> bool:
    if Path("/usr/include/simavr/sim_avr.h").exists():
        return True
    pc = shutil.which("pkg-config")
    if pc is None:
        return False
    return subprocess.run([pc, "--exists", "simavr"], capture_output=True).returncode == 0


def harness_path(build: bool = True) -> Path:
    """Path of the ``arssmc-board`` harness, building it with make if missing or stale.

    Parameters
    ----------
    build : bool
        Run ``make -C host/simavr_board`` when the binary is missing or older than its
        sources. With ``False`` a missing binary raises.

    Returns
    -------
    pathlib.Path
        The executable. ``$ARSSMC_BOARD_HARNESS`` overrides the location (no build then).

    Raises
    ------
    EmulatorError
        If libsimavr-dev is missing, or make fails.
    """
    override = os.environ.get(_HARNESS_ENV)
    if override:
        p = Path(override)
        if not os.access(p, os.X_OK):
            raise EmulatorError(f"${_HARNESS_ENV}={override}: expected an executable harness")
        return p
    stale = not _HARNESS.exists() or _HARNESS.stat().st_mtime < _newest_source_mtime()
    if not stale:
        return _HARNESS
    if not build:
        raise EmulatorError(f"{_HARNESS} is missing or stale: run make -C {_BOARD_DIR} BUILD={_BUILD_DIR}")
    if not _simavr_dev_present():
        raise EmulatorError(
            "libsimavr-dev is missing: expected /usr/include/simavr/sim_avr.h "
            "(apt-get install libsimavr-dev libelf-dev pkg-config)")
    make = shutil.which("make")
    if make is None:
        raise EmulatorError("make is missing: expected GNU make to build the simavr harness")
    _BUILD_DIR.mkdir(parents=True, exist_ok=True)
    # one build at a time, also across processes (parallel test workers)
    with open(_BUILD_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if _HARNESS.exists() and _HARNESS.stat().st_mtime >= _newest_source_mtime():
                return _HARNESS
            proc = subprocess.run([make, "-C", str(_BOARD_DIR), f"BUILD={_BUILD_DIR}"],
                                  capture_output=True, text=True)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    if proc.returncode != 0 or not _HARNESS.exists():
        raise EmulatorError(
            f"building the simavr harness failed (make -C {_BOARD_DIR}, exit "
            f"{proc.returncode}):\n{proc.stdout[-2000:]}{proc.stderr[-4000:]}")
    return _HARNESS


class _Counter:
    """Bytes the host wrote through the ports of one board (shared by its ports)."""

    def __init__(self):
        self.value = 0
        self._lock = threading.Lock()

    def add(self, n: int) -> None:
        with self._lock:
            self.value += n


class CountingSerial(serial.Serial):
    """A pyserial port that adds every byte written through it to its board's counter."""

    arssmc_counter: _Counter | None = None

    def write(self, data):
        n = super().write(data)
        if self.arssmc_counter is not None and n:
            self.arssmc_counter.add(n)
        return n


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",")) if text else ()


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",")) if text else ()


def _fields(line: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for tok in line.split()[1:]:
        key, sep, val = tok.partition("=")
        if sep:
            out[key] = val
    return out


class EmulatedBoard:
    """An Arduino Mega ADK emulated by simavr, as a context manager.

    Parameters
    ----------
    elf_path : str or os.PathLike or None
        Firmware ELF built for the ATmega2560 (with ``bootloader``: the application already
        in flash, or ``None`` for an erased application section).
    pwm_pins : iterable of int
        Arduino Mega pins (2..13, 44..46) whose PWM duty is reported, in this order.
    dir_pins : iterable of int
        Arduino Mega digital pins (0..69) whose PORT level is reported, in this order.
    baud : int
        Line rate used to pace bytes from the host (one byte per 11 bit times).
    mode : {"lockstep", "realtime"}
        How :meth:`run_seconds` runs: exact slices, or paced to the wall clock.
    max_cycles : int or None
        Safety cap on the total emulated cycles (state ``capped`` once reached).
    record_pairs : int
        Capacity of the buffer of completed region occurrences read by
        :meth:`region_pairs`; 0 disables recording.
    batch_cycles : int
        simavr's ``run_cycle_limit``: how many cycles one ``avr_run`` call may execute
        before returning (it still stops at every cycle timer and pending interrupt).
        1 is stock simavr; about 1000 runs some 1.5-1.8x faster and gave bit-identical
        transcripts on the test fixtures (see the test), but is opt-in.
    reply_timeout_s : float
        Longest wait for one control reply (a slice), in wall seconds.
    harness : str or os.PathLike or None
        Harness executable; default :func:`harness_path`.
    stack_paint_from : int or None
        Paint the data space from this address to RAMEND (0xA5) before the CPU runs and at
        every reset, for :meth:`stack` (:func:`stack_paint_address` gives the firmware's
        heap start).
    profile_pcs : iterable of int
        Flash byte addresses of functions whose calls :meth:`calls` times (at most 8;
        needs ``batch_cycles=1``).
    snap_region : int or None
        Region id at whose every begin the harness records running totals
        (:meth:`snapshots`).
    bootloader : str or os.PathLike or None
        Boot loader image (Intel hex) to put into flash; the MCU resets into it as the
        ``fuses`` say (:data:`MEGA_ADK_BOOTLOADER` is the Mega ADK's own, stk500v2).
    fuses : (int, int, int) or None
        Low, high and extended fuse bytes (default the Mega ADK's ``MEGA_ADK_FUSES``).
    reset_on_open : bool
        Reset the MCU whenever another process opens the pty, as the Mega's USB bridge
        does on the DTR pulse of an open (see ``docs/emulated-board.md``).
    max_lag_us : int
        Realtime: once the emulator has fallen this far behind the wall clock (a starved
        host), it goes on from there instead of running fast to catch up, so the board's
        clock never runs fast (0: always catch up).
    rt_priority : int or None
        Run the harness under the real-time round-robin scheduler at this priority
        (:func:`set_realtime_priority`; where the system allows it, else at the normal
        priority): a realtime board keeps real time on a loaded host. Give the host
        program that talks to it a lower one.
    """

    def __init__(self, elf_path: str | os.PathLike | None, pwm_pins: Iterable[int] = (),
                 dir_pins: Iterable[int] = (), baud: int = 115200, mode: str = "lockstep",
                 *, max_cycles: int | None = None, record_pairs: int = 0,
                 batch_cycles: int = 1, reply_timeout_s: float = 120.0,
                 harness: str | os.PathLike | None = None,
                 stack_paint_from: int | None = None, profile_pcs: Iterable[int] = (),
                 snap_region: int | None = None,
                 bootloader: str | os.PathLike | None = None,
                 fuses: tuple[int, int, int] | None = None, reset_on_open: bool = False,
                 max_lag_us: int = 0, rt_priority: int | None = None):
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode: expected 'lockstep' or 'realtime', got {mode!r}")
        if elf_path is None and bootloader is None:
            raise ValueError("elf_path: expected a firmware ELF (None only with a bootloader)")
        if fuses is not None and (bootloader is None or len(fuses) != 3
                                  or any(not 0 <= int(f) <= 0xFF for f in fuses)):
            raise ValueError(f"fuses: expected three bytes (low, high, extended) with a "
                             f"bootloader, got {fuses!r}")
        self.elf_path = None if elf_path is None else Path(elf_path)
        self.bootloader = None if bootloader is None else Path(bootloader)
        self.fuses = None if fuses is None else tuple(int(f) for f in fuses)
        self.reset_on_open = bool(reset_on_open)
        if int(max_lag_us) < 0:
            raise ValueError(f"max_lag_us: expected >= 0, got {max_lag_us}")
        self.max_lag_us = int(max_lag_us)
        self.rt_priority = rt_priority
        self.pwm_pins = tuple(int(p) for p in pwm_pins)
        self.dir_pins = tuple(int(p) for p in dir_pins)
        for p in self.pwm_pins:
            if p not in PWM_PINS:
                raise ValueError(f"pwm_pins: expected pins among {PWM_PINS}, got {p}")
        for p in self.dir_pins:
            if not 0 <= p <= 69:
                raise ValueError(f"dir_pins: expected Arduino Mega pins 0..69, got {p}")
        if not 300 <= int(baud) <= 2_000_000:
            raise ValueError(f"baud: expected 300..2000000, got {baud}")
        if not 1 <= int(batch_cycles) <= 1_000_000:
            raise ValueError(f"batch_cycles: expected 1..1000000, got {batch_cycles}")
        if record_pairs < 0:
            raise ValueError(f"record_pairs: expected >= 0, got {record_pairs}")
        if stack_paint_from is not None and not 0x200 <= int(stack_paint_from) <= 0x21FF:
            raise ValueError(f"stack_paint_from: expected an SRAM address 0x200..0x21FF, got {stack_paint_from!r}")
        self.profile_pcs = tuple(int(pc) for pc in profile_pcs)
        if len(self.profile_pcs) > 8 or any(not 0 <= pc < 1 << 18 for pc in self.profile_pcs):
            raise ValueError(f"profile_pcs: expected at most 8 flash byte addresses, got {profile_pcs!r}")
        if self.profile_pcs and int(batch_cycles) != 1:
            raise ValueError("profile_pcs: call profiling needs batch_cycles=1")
        self.stack_paint_from = None if stack_paint_from is None else int(stack_paint_from)
        if snap_region is not None and not 1 <= int(snap_region) <= 127:
            raise ValueError(f"snap_region: expected a region id 1..127, got {snap_region!r}")
        self.snap_region = None if snap_region is None else int(snap_region)
        self.snaps_dropped = 0
        self.baud = int(baud)
        self.mode = mode
        self.max_cycles = max_cycles
        self.record_pairs = int(record_pairs)
        self.batch_cycles = int(batch_cycles)
        self.reply_timeout_s = float(reply_timeout_s)
        self._harness = Path(harness) if harness is not None else None
        self._proc: subprocess.Popen | None = None
        self._tmpdir: Path | None = None
        self._stderr = None
        self._buf = b""
        self._lock = threading.Lock()
        self._pending: str | None = None   # command whose reply is still due
        self._serials: list = []
        self._written = _Counter()
        self.unmatched_region_ends = 0
        self.pairs_dropped = 0
        self.pty_path: str | None = None
        self.ready: dict[str, str] = {}
        self._opens = 0

    # -- life cycle ---------------------------------------------------------------

    def start(self) -> "EmulatedBoard":
        """Spawn the harness, wait for READY and return (the CPU stays held)."""
        if self._proc is not None:
            raise EmulatorError("start: the board is already started")
        if self.elf_path is not None and not self.elf_path.is_file():
            raise EmulatorError(f"elf_path: expected a firmware ELF file, got {self.elf_path}")
        if self.bootloader is not None and not self.bootloader.is_file():
            raise EmulatorError(f"bootloader: expected an Intel hex file, got {self.bootloader}"
                                f" (Debian package arduino-core-avr ships the Mega ADK's)")
        exe = self._harness if self._harness is not None else harness_path()
        self._tmpdir = Path(tempfile.mkdtemp(prefix="arssmc-emu-"))
        self._stderr = open(self._tmpdir / "harness.stderr", "w+b")
        cmd = [str(exe), "--baud", str(self.baud),
               "--pwm", ",".join(map(str, self.pwm_pins)),
               "--dir", ",".join(map(str, self.dir_pins))]
        if self.max_cycles:
            cmd += ["--max-cycles", str(int(self.max_cycles))]
        if self.record_pairs:
            cmd += ["--pairs", str(self.record_pairs)]
        if self.batch_cycles != 1:
            cmd += ["--batch", str(self.batch_cycles)]
        if self.stack_paint_from is not None:
            cmd += ["--paint", str(self.stack_paint_from)]
        if self.profile_pcs:
            cmd += ["--profile", ",".join(map(str, self.profile_pcs))]
        if self.snap_region is not None:
            cmd += ["--snap", str(self.snap_region)]
        if self.bootloader is not None:
            cmd += ["--bootloader", str(self.bootloader)]
        if self.fuses is not None:
            cmd += ["--fuses", ",".join(f"0x{f:02X}" for f in self.fuses)]
        if self.reset_on_open:
            cmd.append("--reset-on-open")
        if self.max_lag_us:
            cmd += ["--max-lag-us", str(self.max_lag_us)]
        if self.elf_path is not None:
            cmd.append(str(self.elf_path))
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._stderr, cwd=self._tmpdir,
                                      start_new_session=True)
        if self.rt_priority is not None:
            set_realtime_priority(self._proc.pid, self.rt_priority)
        try:
            line = self._read_line(min(self.reply_timeout_s, 30.0))
            if not line.startswith("READY"):
                raise EmulatorError(f"harness did not start: {line}{self._stderr_tail()}")
        except EmulatorError:
            self._kill()
            self.close()
            raise
        self.ready = _fields(line)
        self.pty_path = self.ready["pty"]
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the harness (QUIT, then SIGTERM, then SIGKILL) and clean up. Never hangs."""
        for s in self._serials:
            try:
                s.close()
            except Exception:
                pass
        self._serials.clear()
        proc = self._proc
        if proc is not None:
            if proc.poll() is None and self._pending is not None:
                # a slice is running: QUIT would wait behind it, SIGTERM stops it now
                proc.send_signal(signal.SIGTERM)
            if proc.poll() is None:
                try:
                    assert proc.stdin is not None
                    proc.stdin.write(b"QUIT\n")
                    proc.stdin.flush()
                except (BrokenPipeError, OSError, ValueError):
                    pass
                try:
                    proc.stdin.close()
                except (BrokenPipeError, OSError, ValueError):
                    pass
            try:
                proc.wait(timeout=timeout_s / 2)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=timeout_s / 2)
                except subprocess.TimeoutExpired:
                    self._kill()
            if proc.stdout is not None:
                proc.stdout.close()
            self._proc = None
            self._pending = None
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def _kill(self) -> None:
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.kill()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def __enter__(self) -> "EmulatedBoard":
        if self._proc is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            if self._proc is not None and self._proc.poll() is None:
                self._proc.kill()
        except Exception:
            pass

    @property
    def tmpdir(self) -> Path | None:
        """This instance's private temporary folder (harness stderr lives there)."""
        return self._tmpdir

    @property
    def stderr_text(self) -> str:
        """Everything the harness printed on stderr so far (diagnostics)."""
        if self._stderr is None:
            return ""
        self._stderr.flush()
        pos = self._stderr.tell()
        self._stderr.seek(0)
        data = self._stderr.read()
        self._stderr.seek(pos)
        return data.decode("utf-8", "replace")

    # -- serial -------------------------------------------------------------------

    def open_serial(self, **kwargs):
        """Open the board's pty with pyserial (``timeout=0``); closed again by :meth:`close`.

        The port is a :class:`CountingSerial` (a :class:`serial.Serial`) that counts the bytes written through it, so
        a lockstep slice waits until all of them have reached the board's side of the pty
        (the kernel delivers pty writes with a small delay): what was written before
        :meth:`run_cycles` is fed during that slice, deterministically.
        """
        if self.pty_path is None:
            raise EmulatorError("open_serial: start() the board first")
        kwargs.setdefault("timeout", 0)
        port = CountingSerial(self.pty_path, baudrate=self.baud, **kwargs)
        port.arssmc_counter = self._written
        self._serials.append(port)
        return port

    # -- running ------------------------------------------------------------------

    def count_written(self, n: int) -> None:
        """Tell the board that ``n`` more bytes were written to its pty by other means
        than an :meth:`open_serial` port (which counts by itself), so the next slice
        waits for them too."""
        self._written.add(int(n))

    def run_cycles(self, n: int) -> SliceResult:
        """Run exactly ``n`` more cycles, in lockstep whatever the mode.

        Slices are laid end to end on absolute targets: a slice that ended a few cycles
        late (instructions are not divisible) makes the next one shorter, so after k
        calls of ``n`` the board is within one instruction of ``k * n`` cycles.
        """
        n = int(n)
        if n < 0:
            raise ValueError(f"n: expected >= 0 cycles, got {n}")
        return self._slice(self._command(f"RUN {n} rx={self._written.value}"))

    def run_seconds(self, s: float) -> SliceResult:
        """Run ``s`` emulated seconds: an exact slice (lockstep) or paced (realtime)."""
        if not s >= 0:
            raise ValueError(f"s: expected >= 0 seconds, got {s}")
        if self.mode == "lockstep":
            return self.run_cycles(round(s * F_CPU))
        return self._slice(self._command(f"REALTIME {float(s)!r} rx={self._written.value}"))

    def start_seconds(self, s: float) -> None:
        """Start a realtime run of ``s`` emulated seconds without waiting (see :meth:`wait`)."""
        if not s >= 0:
            raise ValueError(f"s: expected >= 0 seconds, got {s}")
        self._send(f"REALTIME {float(s)!r} rx={self._written.value}")

    def wait(self, timeout_s: float | None = None) -> SliceResult:
        """Wait for the slice started by :meth:`start_seconds` and return its result."""
        if self._pending is None:
            raise EmulatorError("wait: no run in progress")
        return self._slice(self._receive(timeout_s))

    def stop(self, timeout_s: float | None = None) -> SliceResult:
        """End the realtime slice started by :meth:`start_seconds` now and return its result
        (``interrupted`` in the harness reply; the board keeps its state and cycle count)."""
        if self._pending is None or not self._pending.startswith("REALTIME"):
            raise EmulatorError("stop: no realtime run in progress")
        proc = self._proc
        assert proc is not None and proc.stdin is not None
        try:
            proc.stdin.write(b"STOP\n")
            proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise EmulatorError(f"STOP: harness gone ({e}){self._stderr_tail()}") from None
        res = self._slice(self._receive(timeout_s))
        self._read_line(self.reply_timeout_s)   # STOP's own reply
        return res

    @property
    def opens(self) -> int:
        """Opens of the pty by other processes seen so far (``reset_on_open``: each one reset
        the MCU); from the last realtime reply."""
        return self._opens

    def read_flash(self, addr: int, length: int) -> bytes:
        """``length`` flash bytes from byte address ``addr`` (what a programmer reads back)."""
        f = _fields(self._command(f"FLASH {int(addr)} {int(length)}"))
        data = bytes.fromhex(f["data"])
        if len(data) != int(length):
            raise EmulatorError(f"FLASH: expected {length} bytes, got {len(data)}")
        return data

    def regions(self) -> dict[int, RegionStats]:
        """Per-region cycle statistics; starts a new window for the ``window_*`` fields.

        Also updates :attr:`unmatched_region_ends` (end markers seen without a begin).
        """
        line = self._command("REGIONS")
        self.unmatched_region_ends = int(_fields(line)["unmatched"])
        out: dict[int, RegionStats] = {}
        for tok in line.split()[3:]:
            vals = [int(v) for v in tok.split(":")]
            out[vals[0]] = RegionStats(*vals[1:10])
        return out

    def region_pairs(self) -> list[RegionPair]:
        """Every region occurrence completed since the last call, in order of completion:
        region id, begin and end cycle, and the ISR runs inside it (:class:`RegionPair`).

        Needs ``record_pairs > 0``; occurrences beyond that capacity are dropped (and
        counted in :attr:`pairs_dropped`).
        """
        if not self.record_pairs:
            raise EmulatorError("region_pairs: construct the board with record_pairs > 0")
        line = self._command("PAIRS")
        self.pairs_dropped = int(_fields(line)["dropped"])
        return [RegionPair(*(int(v) for v in tok.split(":"))) for tok in line.split()[3:]]

    def frame_error_at(self, feed_index: int) -> int:
        """Give the received byte of ``feed_index`` (0-based count of the bytes fed to USART0
        since start) a frame error, as a broken stop bit would: the MCU sees FE0 set with it.
        One such byte is pending at a time. Returns the bytes fed so far."""
        return int(_fields(self._command(f"FRAMEERR {int(feed_index)}"))["rx_fed"])

    def reset(self) -> int:
        """Reset the MCU (the pty stays open); returns the cycle count (not rewound)."""
        return int(_fields(self._command("RESET"))["cycle"])

    def stack(self, from_addr: int | None = None) -> StackMark:
        """The stack's high-water mark (needs ``stack_paint_from``, or give ``from_addr``)."""
        cmd = "STACK" if from_addr is None else f"STACK {int(from_addr)}"
        f = _fields(self._command(cmd))
        return StackMark(int(f["from"]), int(f["lowest"]), int(f["ramend"]), int(f["used"]))

    def interrupts(self) -> dict[int, IsrStats]:
        """Per interrupt vector, every ISR run since start (see :class:`IsrStats`)."""
        line = self._command("ISR")
        out: dict[int, IsrStats] = {}
        for tok in line.split()[2:]:
            vals = [int(v) for v in tok.split(":")]
            out[vals[0]] = IsrStats(*vals)
        return out

    def calls(self) -> dict[int, CallStats]:
        """Per profiled function (``profile_pcs``), its calls since start (see :class:`CallStats`)."""
        line = self._command("CALLS")
        out: dict[int, CallStats] = {}
        for tok in line.split()[2:]:
            vals = [int(v) for v in tok.split(":")]
            out[vals[0]] = CallStats(*vals)
        return out

    def snapshots(self) -> list[Snapshot]:
        """Totals recorded at each begin of ``snap_region`` since the last call (buffer of
        ``record_pairs`` entries, 4096 if 0; the overflow is counted in :attr:`snaps_dropped`)."""
        if self.snap_region is None:
            raise EmulatorError("snapshots: construct the board with snap_region")
        line = self._command("SNAPS")
        self.snaps_dropped += int(_fields(line)["dropped"])
        return [Snapshot(*(int(v) for v in tok.split(":"))) for tok in line.split()[3:]]

    def stats(self) -> dict[str, str]:
        """Harness counters (cycle, bytes in/out, XOFF events, emulation speed...)."""
        return _fields(self._command("STATS"))

    # -- control channel ----------------------------------------------------------

    def _slice(self, line: str) -> SliceResult:
        f = _fields(line)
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
        finally:
            if "opens" in f:
                self._opens = int(f["opens"])

    def _command(self, text: str) -> str:
        self._send(text)
        return self._receive(None)

    def _send(self, text: str) -> None:
        proc = self._proc
        if proc is None or proc.poll() is not None:
            raise EmulatorError(f"{text.split()[0]}: the board is not running{self._stderr_tail()}")
        with self._lock:
            if self._pending is not None:
                raise EmulatorError(f"{text.split()[0]}: {self._pending} is still running")
            try:
                assert proc.stdin is not None
                proc.stdin.write(text.encode() + b"\n")
                proc.stdin.flush()
            except (BrokenPipeError, OSError) as e:
                raise EmulatorError(f"{text}: harness gone ({e}){self._stderr_tail()}") from None
            self._pending = text

    def _receive(self, timeout_s: float | None) -> str:
        cmd = self._pending
        line = self._read_line(self.reply_timeout_s if timeout_s is None else timeout_s)
        self._pending = None
        if line.startswith("ERR"):
            raise EmulatorError(f"{cmd}: {line}")
        return line

    def _read_line(self, timeout_s: float) -> str:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise EmulatorError(f"no reply from the harness within {timeout_s:.1f} s"
                                    f"{self._stderr_tail()}")
            r, _, _ = select.select([fd], [], [], min(left, 1.0))
            if not r:
                if proc.poll() is not None:
                    raise EmulatorError(f"harness exited with {proc.returncode}"
                                        f"{self._stderr_tail()}")
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                proc.poll()
                raise EmulatorError(f"harness closed its control channel (exit "
                                    f"{proc.returncode}){self._stderr_tail()}")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return line.decode("utf-8", "replace").rstrip("\r")

    def _stderr_tail(self) -> str:
        text = self.stderr_text.strip()
        return f"\nharness stderr:\n{text[-2000:]}" if text else ""


def serve_main(argv: list[str] | None = None) -> int:
    """``python -m arssmc.boards.emulated [--elf ELF] [--seconds S]``: run an emulated Mega ADK
    (:func:`emulated_mega_adk`) in real time, print its serial port, serve until Ctrl-C /
    SIGTERM or ``S`` seconds; then ``arssmc flash DIR --port PTY`` and
    ``arssmc hil --board serial --port PTY`` talk to it as to a real board."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m arssmc.boards.emulated",
                                     description="an emulated Arduino Mega ADK on a pty (boot "
                                                 "loader, reset on open, real time)")
    parser.add_argument("--elf", default=None, help="application already in flash (default: erased)")
    parser.add_argument("--seconds", type=float, default=3600.0, help="serve this long (default 3600)")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        with emulated_mega_adk(args.elf) as board:
            board.start_seconds(args.seconds)
            print(f"pty: {board.pty_path}", flush=True)
            deadline = time.monotonic() + args.seconds
            while not stop.is_set() and time.monotonic() < deadline:
                stop.wait(0.2)
            res = board.stop() if stop.is_set() else board.wait()
            print(f"served {res.time_s:.1f} s of board time; {board.opens} opens (resets); "
                  f"worst lag behind the wall clock {res.lag_max_us / 1000:.1f} ms", flush=True)
    except EmulatorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(serve_main())
