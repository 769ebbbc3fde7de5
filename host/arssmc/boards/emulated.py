"""The emulated board: a firmware ELF on simavr's ATmega2560, driven from Python.

Contract: :class:`EmulatedBoard` starts the harness ``host/simavr_board/build/arssmc-board``
(built from ``host/simavr_board/*.c`` on first use, :func:`~arssmc.boards.simavr_harness.harness_path`),
which runs the firmware at 16 MHz, bridges USART0 to a pty of its own and answers a
line-based control channel on stdin/stdout; the board speaks that channel, one command at a
time, and gives the results as dataclasses (:mod:`arssmc.boards.harness_replies`). It never
leaves the harness waiting: :meth:`EmulatedBoard.close` (or the end of the ``with`` block)
stops it and never hangs.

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
is lost before the host opens the pty (the Mega's DTR auto-reset does the same). As a
serial device (the Mega ADK's boot loader, a reset on every open): :mod:`arssmc.boards.mega_adk`.

Example::

    with EmulatedBoard("fw.elf", pwm_pins=(2, 3, 5, 6), dir_pins=(22, 23)) as board:
        port = board.open_serial()
        res = board.run_seconds(0.005)      # one 200 Hz control period
        print(res.pwm_duties, res.dir_levels, port.read(4096))

Determinism: a lockstep slice waits until every byte written through an
:meth:`EmulatedBoard.open_serial` port has reached the harness (pty writes arrive with a
small kernel delay), and returns only when all the firmware's output of the slice is
readable. Bytes written to the pty by other means should be announced with
:meth:`EmulatedBoard.count_written`.

Measuring aids (used by ``arssmc timing``):

- stack painting (``stack_paint_from``): the harness fills the data space from that address
  up to RAMEND with 0xA5 before the CPU first runs and after every reset;
  :meth:`EmulatedBoard.stack` reports the lowest address that lost the pattern, i.e. the
  stack's high-water mark (:func:`~arssmc.boards.emulated_elf.stack_paint_address` reads ``__heap_start``/``__bss_end``);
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

import os
from pathlib import Path
from typing import Iterable

from .emulated_mcu import F_CPU, PWM_PINS
from .emulated_serial import CountingSerial, WriteCounter
from .harness_replies import (CallStats, IsrStats, RegionPair, RegionStats, SliceResult, Snapshot, StackMark, parse_calls,
                              parse_isr, parse_pairs, parse_regions, parse_snaps, parse_stack, reply_fields, slice_result)
from .simavr_harness import EmulatorError, HarnessChannel, harness_path


class EmulatedBoard(HarnessChannel):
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
        Harness executable; default :func:`~arssmc.boards.simavr_harness.harness_path`.
    stack_paint_from : int or None
        Paint the data space from this address to RAMEND (0xA5) before the CPU runs and at
        every reset, for :meth:`stack` (:func:`~arssmc.boards.emulated_elf.stack_paint_address` gives the firmware's
        heap start).
    profile_pcs : iterable of int
        Flash byte addresses of functions whose calls :meth:`calls` times (at most 8;
        needs ``batch_cycles=1``).
    snap_region : int or None
        Region id at whose every begin the harness records running totals
        (:meth:`snapshots`).
    bootloader : str or os.PathLike or None
        Boot loader image (Intel hex) to put into flash; the MCU resets into it as the
        ``fuses`` say (:data:`~arssmc.boards.emulated_mcu.MEGA_ADK_BOOTLOADER` is the Mega ADK's own,
        stk500v2).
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
        (:func:`~arssmc.boards.rt_priority.set_realtime_priority`; where the system allows it, else at the normal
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
        super().__init__(reply_timeout_s)
        self._harness = Path(harness) if harness is not None else None
        self._serials: list = []
        self._written = WriteCounter()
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
        self.ready = reply_fields(self._spawn(cmd, self.rt_priority))
        self.pty_path = self.ready["pty"]
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        """Close the ports of :meth:`open_serial`, stop the harness (QUIT, then SIGTERM, then
        SIGKILL) and clean up. Never hangs."""
        for s in self._serials:
            try:
                s.close()
            except Exception:
                pass
        self._serials.clear()
        super().close(timeout_s)

    def __enter__(self) -> "EmulatedBoard":
        if self._proc is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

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
        f = reply_fields(self._command(f"FLASH {int(addr)} {int(length)}"))
        data = bytes.fromhex(f["data"])
        if len(data) != int(length):
            raise EmulatorError(f"FLASH: expected {length} bytes, got {len(data)}")
        return data

    def regions(self) -> dict[int, RegionStats]:
        """Per-region cycle statistics; starts a new window for the ``window_*`` fields.

        Also updates :attr:`unmatched_region_ends` (end markers seen without a begin).
        """
        self.unmatched_region_ends, out = parse_regions(self._command("REGIONS"))
        return out

    def region_pairs(self) -> list[RegionPair]:
        """Every region occurrence completed since the last call, in order of completion:
        region id, begin and end cycle, and the ISR runs inside it (:class:`RegionPair`).

        Needs ``record_pairs > 0``; occurrences beyond that capacity are dropped (and
        counted in :attr:`pairs_dropped`).
        """
        if not self.record_pairs:
            raise EmulatorError("region_pairs: construct the board with record_pairs > 0")
        self.pairs_dropped, pairs = parse_pairs(self._command("PAIRS"))
        return pairs

    def frame_error_at(self, feed_index: int) -> int:
        """Give the received byte of ``feed_index`` (0-based count of the bytes fed to USART0
        since start) a frame error, as a broken stop bit would: the MCU sees FE0 set with it.
        One such byte is pending at a time. Returns the bytes fed so far."""
        return int(reply_fields(self._command(f"FRAMEERR {int(feed_index)}"))["rx_fed"])

    def reset(self) -> int:
        """Reset the MCU (the pty stays open); returns the cycle count (not rewound)."""
        return int(reply_fields(self._command("RESET"))["cycle"])

    def stack(self, from_addr: int | None = None) -> StackMark:
        """The stack's high-water mark (needs ``stack_paint_from``, or give ``from_addr``)."""
        cmd = "STACK" if from_addr is None else f"STACK {int(from_addr)}"
        return parse_stack(self._command(cmd))

    def interrupts(self) -> dict[int, IsrStats]:
        """Per interrupt vector, every ISR run since start (see :class:`IsrStats`)."""
        return parse_isr(self._command("ISR"))

    def calls(self) -> dict[int, CallStats]:
        """Per profiled function (``profile_pcs``), its calls since start (see :class:`CallStats`)."""
        return parse_calls(self._command("CALLS"))

    def snapshots(self) -> list[Snapshot]:
        """Totals recorded at each begin of ``snap_region`` since the last call (buffer of
        ``record_pairs`` entries, 4096 if 0; the overflow is counted in :attr:`snaps_dropped`)."""
        if self.snap_region is None:
            raise EmulatorError("snapshots: construct the board with snap_region")
        dropped, snaps = parse_snaps(self._command("SNAPS"))
        self.snaps_dropped += dropped
        return snaps

    def stats(self) -> dict[str, str]:
        """Harness counters (cycle, bytes in/out, XOFF events, emulation speed...)."""
        return reply_fields(self._command("STATS"))

    # -- control channel ----------------------------------------------------------

    def _slice(self, line: str) -> SliceResult:
        f = reply_fields(line)
        try:
            return slice_result(f, line)
        finally:
            if "opens" in f:
                self._opens = int(f["opens"])

