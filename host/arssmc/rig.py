"""The host-in-the-loop rig: the Python plant and pose sensor closed over a serial link with a board.

``run_hil(spec, trajectory, board, ...)`` drives any :class:`arssmc.boards.base.Board`:

1. opens the link and waits for the board's HELLO frame, checking that the board runs this
   spec (sha256 prefix), this controller kind and this control rate;
2. sends COMMAND START (with the host tick 0), then once per control period ``k`` (``t_k =
   k h``): measures the plant through the spec's sensor model (noise, quantisation, latency)
   and sends a POSE or POSE_ONLY frame whose seq is the host tick ``k`` (modulo 2^16; the
   board's sample clock follows it); with :class:`Jitter` the pose is measured and sent at
   ``t_k`` plus a seeded offset, or dropped, or held back and sent with the next one;
3. lets one period of board time pass. A lockstep board (the emulator) runs it in
   ``slices`` equal slices; after each, the PWM and direction registers give the voltages
   (``u = V duty``, negative where the direction pin says reverse) that the plant then
   integrates over that slice (RK4, ``plant_substeps / slices`` steps each). A real-time
   board is waited for on the wall clock, slice by slice, and the plant integrates each
   slice with the registers' voltages where the board shows them (the emulated board), else
   with those of the newest TELEMETRY frame received before the slice;
4. reads the board's frames: TELEMETRY (the commanded voltages before the clip, duties,
   status, step cycles, link counters, overruns and slips: ``link.board`` holds the last
   frame's counters, ``link.overruns`` the frames flagged OVERRUN; a frame with a non-finite
   voltage is refused and counted in ``link.nonfinite_telemetry``), DIAG (sigma, lambda, mu and
   the integral state at a board tick: the run's series of them hold the values at that tick
   and NaN at every other),
   HELLO (the MCU has reset: the run stops with status "reset");
5. writes one JSON line per period to ``log_path`` and flushes it, so a crash keeps every
   period already measured, and always a last line ``{"end": state, ...}`` with the state
   the run document gets too (:data:`END_STATES`): a board that dies, a Ctrl-C or a rig error
   ends the run (``HilResult.error`` holds the exception) instead of losing it.

On the emulated board each TELEMETRY frame's duties are cross-checked against the register
values seen in the last periods (``link.register_mismatches`` counts frames whose duties the
registers never held), and its voltages against its duties.

Fault injection (:class:`Faults`) serves the robustness tests: stop sending poses (link
loss), garbage bursts and bit flips on the line, a reset of the MCU. Timing injection
(:class:`Jitter`) serves the jitter tests: deterministic on a lockstep board (the offsets are
board time), on top of the host's own wall-clock jitter on a real-time one.
"""

from __future__ import annotations

import json
import math
import random
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from . import __version__
from .boards.base import Board, Readback
from .core.errors import BoardError, BoardMismatch
from .core.plant import Plant
from .core.protocol import PROTOCOL, FrameEncoder, LinkReceiver, decode_flags, encode_frame
from .core.scenario import Disturbances
from .core.sensor import PoseSensor
from .core.sim import RunResult, Status, format_time_s
from .core.spec import Spec
from .core.trajectory import Trajectory, load_trajectory

LOG_SCHEMA = "arssmc.hil-log/1"
KIND_IDS = {"arssmc": 1, "arsmc": 2, "pid": 3}
BOOT_TIMEOUT_S = 2.0  # board time allowed until HELLO
DIR_REVERSE_LEVEL = 1  # a direction pin HIGH means the wheel runs backwards (negative volts)


POSE_MESSAGES = {"pose": "POSE_ONLY", "pose_velocity": "POSE"}
"""The frame the rig sends each period, by ``controller.feedback``: under ``"pose"`` the board
estimates the velocity itself and is sent none (POSE_ONLY, 16 bytes fewer on the wire)."""


def pose_frame_fields(feedback: str, tick: int, pose: Any, vel: Any, f_ex_n: float) -> tuple[str, dict[str, Any]]:
    """``(message name, fields)`` of the period's measurement frame for ``feedback``."""
    name = POSE_MESSAGES[feedback]
    if name == "POSE_ONLY":
        return name, {"x_m": pose[0], "y_m": pose[1], "phi_rad": pose[2], "f_ex_n": f_ex_n}
    return name, {"tick": tick, "x_m": pose[0], "y_m": pose[1], "phi_rad": pose[2],
                  "vx_mps": vel[0], "vy_mps": vel[1], "wz_radps": vel[2], "f_ex_n": f_ex_n}


@dataclass(frozen=True)
class Faults:
    """Faults the rig injects (times are plant/board time in seconds)."""

    stop_sending_at_s: float | None = None  # link loss: no POSE frames from then on
    resume_at_s: float | None = None  # the link back: COMMAND START (with the host tick), then poses again
    pose_glitch: tuple[tuple[float, float], ...] = ()  # (time s, x m): that period's pose says x instead
    garbage_at_s: tuple[float, ...] = ()  # a burst of random bytes at each time
    garbage_bytes: int = 64
    bit_flip_every: int = 0  # flip one random bit in every n-th POSE frame (0 = never)
    reset_at_s: float | None = None  # reset the MCU (emulated board)
    seed: int = 1


class DiagFrame(NamedTuple):
    """One DIAG frame: the board tick and the controller internals it measured (protocol.toml)."""

    tick: int
    sigma: tuple
    lam: tuple
    mu: tuple
    integral: tuple  # ARSSMC sigma, ARSMC and PID z


@dataclass(frozen=True)
class Jitter:
    """Timing faults of the pose stream, seeded: pose ``k`` is measured and sent at ``t_k + o_k``
    with ``o_k`` uniform in ``[-offset_max_s, offset_max_s]`` (a host whose clock wanders
    against the board's; never before ``t = 0``, and never before the pose before it: the
    stream keeps its order); ``phase_s`` of board time passes between the board's HELLO and
    START (where the host's periods fall against the board's, which a real-time START leaves
    to chance); a fraction ``drop_fraction`` of the poses is not sent (measured,
    lost on the way); a fraction ``pair_fraction`` is held back and sent together with the next
    pose (two poses in one board period, none in the one before). START's pose (k = 0) is
    neither dropped nor held, and a drop or a pair follows the last one after at least two
    poses on time: no gap in the stream reaches the fail-safe's three periods (a drop next to
    a pair leaves two periods without a pose, and an offset a third)."""

    offset_max_s: float = 0.0
    drop_fraction: float = 0.0
    pair_fraction: float = 0.0
    seed: int = 1
    phase_s: float = 0.0

    def schedule(self, n_steps: int, h: float) -> list[tuple[float, float | None]]:
        """``(measure time s, send time s or None when dropped)`` of poses ``0 .. n_steps``."""
        rng = random.Random(self.seed)
        out: list[tuple[float, float | None]] = []
        last_send = 0.0
        quiet = 0  # poses on time since the last drop or pair
        for k in range(n_steps + 1):
            o = rng.uniform(-self.offset_max_s, self.offset_max_s) if self.offset_max_s > 0 else 0.0
            m = max(0.0, k * h + o, last_send)
            drop = rng.random() < self.drop_fraction
            pair = rng.random() < self.pair_fraction
            if k == 0 or quiet < 2:
                drop = pair = False
            quiet = 0 if drop or pair else quiet + 1
            out.append((m, None if drop else (-1.0 if pair else m)))
            if not drop:
                last_send = m
        # a held pose goes out with the next pose sent (or, the last one, at the end of its period)
        nxt = None
        for k in range(n_steps, -1, -1):
            m, send = out[k]
            if send == -1.0:
                out[k] = (m, nxt if nxt is not None else m + h)
            elif send is not None:
                nxt = send
        return out


JITTER_STANDARD = Jitter(offset_max_s=1.5e-3, drop_fraction=0.01, pair_fraction=0.01)
"""The jitter the tests and ``arssmc hil --jitter`` inject: offsets up to +-1.5 ms, 1 % of the
poses dropped, 1 % sent in pairs."""


@dataclass
class HilResult:
    run: RunResult
    hello: dict[str, Any]
    link: dict[str, Any]
    timing: dict[str, Any]
    log_path: Path | None
    readbacks: list[tuple[float, tuple[float, ...]]] = field(default_factory=list)  # (t, volts) per slice
    diag: list[DiagFrame] = field(default_factory=list)  # one per DIAG frame received
    error: BaseException | None = None  # what ended the run early (board_died, interrupted, rig_failed)


def volts_from_readback(rb: Readback, supply_v: float) -> tuple[float, float, float, float]:
    """Wheel voltages from the register view: ``V duty``, negative when reversed."""
    out = []
    for duty, level in zip(rb.duties, rb.dir_levels):
        d = 0.0 if duty != duty else duty  # NaN (non-PWM mode) counts as off
        out.append(-supply_v * d if level == DIR_REVERSE_LEVEL else supply_v * d)
    return tuple(out)  # type: ignore[return-value]


def run_hil(spec: Spec, trajectory: Trajectory | str | None, board: Board, kind: str | None = None,
            log_path: str | Path | None = None, faults: Faults | None = None,
            duration_s: float | None = None, slices: int = 4,
            progress: Callable[[int, int], None] | None = None,
            jitter: Jitter | None = None) -> HilResult:
    """Close the loop of ``spec`` on ``board``; see the module docstring."""
    traj = load_trajectory(trajectory if trajectory is not None else spec.experiment.trajectory)
    kind = kind or spec.controller.kind
    faults = faults or Faults()
    ctl = spec.controller
    h = ctl.period_s
    n_steps = int(round(float(duration_s or spec.experiment.duration_s or traj.duration_s) / h))
    if ctl.plant_substeps % slices:
        slices = math.gcd(ctl.plant_substeps, slices) or 1
    inner = ctl.plant_substeps // slices
    v_supply = spec.supply.voltage_v
    dist = Disturbances(spec.experiment.disturbance, traj.name)
    plant = Plant(spec.robot, spec.supply, dist, traj.initial_pose)
    sensor = PoseSensor(spec.sensor, "pose_velocity")
    rng = random.Random(faults.seed)
    enc = FrameEncoder()
    rx = LinkReceiver("board_to_host")
    e_max = spec.experiment.divergence_error_m

    log = _Log(log_path)
    rec: dict[str, list] = {k: [] for k in ("t", "pose", "vel", "ref", "u_cmd", "u")}
    link: dict[str, Any] = {"register_mismatches": 0, "telemetry_frames": 0, "diag_frames": 0,
                            "nonfinite_telemetry": 0, "failsafe_periods": 0, "stale_periods": 0,
                            "overruns": 0, "poses_sent": 0, "bit_flips_sent": 0,
                            "garbage_bytes_sent": 0}
    diags: list[DiagFrame] = []
    step_cycles: list[int] = []
    readbacks: list[tuple[float, tuple[float, ...]]] = []
    recent_duties: deque = deque(maxlen=4 * slices)
    status = Status("ok")
    hello: dict[str, Any] = {}
    tel: dict[str, Any] | None = None
    error: BaseException | None = None
    transport = None
    try:
        transport = board.open()
        hello = _wait_hello(board, transport, rx, spec, kind)
        log.write({"schema": LOG_SCHEMA, "arssmc": __version__, "spec": spec.name,
                   "sha256": spec.sha256, "board": board.kind, "controller": kind,
                   "trajectory": traj.name, "rate_hz": ctl.rate_hz, "hello": hello})
        if jitter is not None and jitter.phase_s > 0:
            board.advance(jitter.phase_s)  # the board's periods shifted against the host's
        transport.write(enc.encode("COMMAND", {"op": 1, "tick": 0}))  # START at host tick 0
        garbage = sorted(faults.garbage_at_s)
        stop_at = faults.stop_sending_at_s
        resume_at = faults.resume_at_s
        glitches = sorted(faults.pose_glitch)
        reset_at = faults.reset_at_s
        plan = jitter.schedule(n_steps, h) if jitter is not None else None
        last_meas: list[Any] = [None]  # the latest pose measured (the log's "meas")
        pending: dict[int, bytes] = {}  # pose k measured, waiting for its send time
        events: list[tuple[float, int, int]] = []  # (time s, 0 measure / 1 send, pose k)
        if plan is not None:
            for j, (m, send) in enumerate(plan):
                events.append((m, 0, j))
                if send is not None:
                    events.append((send, 1, j))
            events.sort()
            sends = [s for _, s in plan if s is not None]
            link.update(poses_dropped=len(plan) - len(sends), poses_paired=len(sends) - len(set(sends)))

        def measure_pose(k: int, t_m: float) -> bytes | None:
            """Pose ``k`` measured at ``t_m`` (the plant's state now): its frame, or None while
            the link is cut."""
            pose, vel = sensor.measure(t_m, plant.state)
            last_meas[0] = pose
            if not (stop_at is None or t_m < stop_at):
                return None
            if glitches and glitches[0][0] <= t_m:
                pose = (glitches.pop(0)[1], *pose[1:])
                link["pose_glitches_sent"] = link.get("pose_glitches_sent", 0) + 1
            name, fields = pose_frame_fields(ctl.feedback, k, pose, vel, dist.f_ex(t_m))
            frame = encode_frame(name, k & 0xFFFF, fields)
            if faults.bit_flip_every and k % faults.bit_flip_every == faults.bit_flip_every - 1:
                frame = _flip_bit(frame, rng)
                link["bit_flips_sent"] += 1
            return frame

        def fire(kind: int, j: int, t_e: float) -> None:
            if kind == 0:
                frame = measure_pose(j, t_e)
                if frame is not None:
                    pending[j] = frame
            elif j in pending:
                transport.write(pending.pop(j))
                link["poses_sent"] += 1

        seen: dict[str, Any] = {"tel": None, "hello": False}  # the newest TELEMETRY; HELLO seen

        def take_frames() -> None:
            """Read what the board sent so far: TELEMETRY (the newest drives the plant in real
            time), DIAG, HELLO."""
            for f in rx.feed(transport.read_available()):
                if f.name == "TELEMETRY":
                    if not all(math.isfinite(v) for v in f.fields["u_volts"]):
                        link["nonfinite_telemetry"] += 1  # refused: drives nothing, counts nothing
                        seen["tel"] = None
                        continue
                    tel_k = seen["tel"] = f.fields
                    link["telemetry_frames"] += 1
                    step_cycles.append(int(tel_k["step_cycles"]))
                    flags = decode_flags("status", int(tel_k["status"]))
                    link["failsafe_periods"] += "FAILSAFE" in flags
                    link["stale_periods"] += "STALE_INPUT" in flags
                    link["overruns"] += "OVERRUN" in flags
                    if board.lockstep and tuple(tel_k["duty"]) not in recent_duties:
                        link["register_mismatches"] += 1
                elif f.name == "DIAG":
                    d = f.fields
                    diags.append(DiagFrame(int(d["tick"]), tuple(d["sigma"]), tuple(d["lam"]), tuple(d["mu"]),
                                           tuple(d["integral"])))
                    link["diag_frames"] += 1
                elif f.name == "HELLO":
                    seen["hello"] = True

        def newest_volts() -> tuple[float, ...]:
            tel_k = seen["tel"]
            return tuple(tel_k["u_volts"]) if tel_k else (0.0, 0.0, 0.0, 0.0)

        for k in range(n_steps + 1):
            t = k * h
            st = plant.state
            if not all(math.isfinite(v) for v in st):
                status = Status("diverged", t, f"non-finite plant state at t = {format_time_s(t)} s")
                break
            ref = traj.reference(t)
            if resume_at is not None and t >= resume_at:
                transport.write(enc.encode("COMMAND", {"op": 1, "tick": k}))  # START at host tick k
                stop_at = resume_at = None
            if plan is None:
                frame = measure_pose(k, t)
                if frame is not None:
                    transport.write(frame)
                    link["poses_sent"] += 1
            else:
                while events and events[0][0] <= t + 1e-12:
                    _, kind, j = events.pop(0)
                    fire(kind, j, t)
            while garbage and garbage[0] <= t:
                garbage.pop(0)
                transport.write(bytes(rng.randrange(256) for _ in range(faults.garbage_bytes)))
                link["garbage_bytes_sent"] += faults.garbage_bytes
            if reset_at is not None and t >= reset_at:
                board.reset()
                reset_at = None
            inside = []  # this period's events after its start
            while events and events[0][0] < t + h - 1e-12:
                inside.append(events.pop(0))
            seen["hello"] = False
            u_applied = _advance_period(board, plant, t, h, slices, inner, v_supply, newest_volts,
                                        recent_duties, readbacks, inside, fire, take_frames)
            take_frames()
            tel = seen["tel"]
            reset_seen = seen["hello"]
            e = [ref[0][j] - st[j] for j in range(3)]
            u_cmd = tuple(tel["u_volts"]) if tel else (0.0, 0.0, 0.0, 0.0)
            _append(rec, t, st, ref[0], u_cmd, u_applied)
            log.write({"k": k, "t": round(t, 9), "pose": st[:3], "ref": ref[0], "meas": last_meas[0],
                       "u": u_applied, "tel": _tel_summary(tel)})
            if progress:
                progress(k, n_steps)
            if reset_seen:
                status = Status("reset", t, f"the board sent HELLO at t = {format_time_s(t)} s: the MCU reset")
                break
            worst = max(range(3), key=lambda j: abs(e[j]))
            if abs(e[worst]) > e_max:
                status = Status("diverged", t, f"|e_{('x', 'y', 'phi')[worst]}| = {abs(e[worst]):.3g} m "
                                f"beyond experiment.divergence_error_m = {e_max:g} at t = {format_time_s(t)} s")
                break
        transport.write(enc.encode("COMMAND", {"op": 2}))
        board.advance(h)
        for f in rx.feed(transport.read_available()):
            if f.name == "TELEMETRY" and all(math.isfinite(v) for v in f.fields["u_volts"]):
                tel = f.fields
    except BoardMismatch as exc:
        status = Status("wrong_board", None, f"{exc}")
        error = exc
    except BoardError as exc:
        status = Status("board_died", _last_t(rec), f"{exc}")
        error = exc
    except KeyboardInterrupt as exc:
        status = Status("interrupted", _last_t(rec), "interrupted by the user (Ctrl-C)")
        error = exc
    except Exception as exc:  # noqa: BLE001 - the log and the run document still say how it ended
        status = Status("rig_failed", _last_t(rec), f"{type(exc).__name__}: {exc}")
        error = exc
    finally:
        try:
            board.close()
        finally:
            log.close_with({"end": status.state, "time_s": status.time_s, "reason": status.reason})
    timing = _timing(board, step_cycles)
    link.update(_board_counters(tel))
    link["host_rx"] = dict(rx.counters.__dict__)
    link["host_rx_lost"] = rx.lost
    _diag_series(rec, diags, len(rec["t"]))
    run = _result(spec, board.kind, kind, traj, n_steps * h, rec, status)
    return HilResult(run=run, hello=hello, link=link, timing=timing,
                     log_path=Path(log_path) if log_path else None, readbacks=readbacks,
                     diag=diags, error=error)


END_STATES = ("ok", "diverged", "reset", "board_died", "wrong_board", "interrupted", "rig_failed")
"""How a rig run ends (the log's last line ``{"end": ...}`` and the run document's
``status.state``): ``ok`` (the whole duration ran), ``diverged`` (tracking error beyond
``experiment.divergence_error_m``, or a non-finite plant state), ``reset`` (the board sent
HELLO: the MCU restarted), ``board_died`` (the board's program or link failed: the reason says
how), ``wrong_board`` (its HELLO names another protocol version, spec, controller or rate:
regenerate and rebuild), ``interrupted`` (Ctrl-C), ``rig_failed`` (an error of the host side; the reason names it)."""


def _last_t(rec: dict[str, list]) -> float | None:
    return rec["t"][-1] if rec["t"] else None


def _diag_series(rec: dict[str, list], diags: list[DiagFrame], n: int) -> None:
    """sigma, lam, mu and the integral state per period from the DIAG frames, placed at their
    board tick; NaN (null in the run document) at every period the board sent none for."""
    keys = ("sigma", "lam", "mu", "integral")
    for key in keys:
        rec[key] = [(math.nan,) * 3] * n
    for d in diags:
        if 0 <= d.tick < n:
            for key in keys:
                rec[key][d.tick] = getattr(d, key)


# ---------------------------------------------------------------------------- pieces
def _wait_hello(board: Board, transport, rx: LinkReceiver, spec: Spec, kind: str) -> dict[str, Any]:
    waited = 0.0
    while waited < BOOT_TIMEOUT_S:
        board.advance(0.01)
        waited += 0.01
        for f in rx.feed(transport.read_available()):
            if f.name == "HELLO":
                hello = dict(f.fields)
                hello["spec_sha8"] = bytes(hello["spec_sha8"]).hex()
                _check_hello(hello, spec, kind)
                return hello
    raise BoardError(f"{board.kind} board: no HELLO frame within {BOOT_TIMEOUT_S:g} s of board "
                     f"time (host received {rx.counters.accepted} frames, "
                     f"{rx.counters.crc_errors} CRC errors, {rx.counters.framing_errors} framing errors)")


def _check_hello(hello: dict[str, Any], spec: Spec, kind: str) -> None:
    """The board's HELLO against what this host will send and expect: a clear error, not a
    board that refuses every frame."""
    if hello["protocol_version"] != PROTOCOL.version:
        raise BoardMismatch(f"the board speaks protocol version {hello['protocol_version']}, this host "
                         f"version {PROTOCOL.version} (firmware/protocol.toml): regenerate and rebuild "
                         f"the firmware")
    want = spec.sha256[:16]
    if hello["spec_sha8"] != want:
        raise BoardMismatch(f"the board runs spec sha256 {hello['spec_sha8']}..., expected {want}... "
                         f"({spec.name}): regenerate and rebuild the firmware")
    if hello["controller_kind"] != KIND_IDS[kind]:
        raise BoardMismatch(f"the board runs controller kind {hello['controller_kind']}, expected "
                         f"{KIND_IDS[kind]} ({kind})")
    if hello["rate_hz"] != round(spec.controller.rate_hz):
        raise BoardMismatch(f"the board runs at {hello['rate_hz']} Hz, the spec says "
                         f"{spec.controller.rate_hz:g} Hz")


def _advance_period(board, plant, t, h, slices, inner, v_supply, newest_volts, recent_duties, readbacks,
                    events=(), fire=None, take_frames=None):
    """One control period of board time in ``slices`` slices; returns the period-mean applied
    voltages.

    Lockstep: after each slice the registers give the voltages the plant integrates over it.
    Real time: each slice waits for the wall clock, then the plant integrates it with the
    registers' voltages where the board shows them (the emulated board), else with those of
    the newest TELEMETRY frame received before the slice began (``newest_volts()``), and
    ``take_frames()`` reads what arrived meanwhile: a new command drives the plant from the
    next slice on, at most a slice after it arrived.
    ``events``: ``(time s, kind, pose)`` inside ``(t, t + h)``, in order: the period is cut
    there (board and plant both), and ``fire(kind, pose, time)`` runs at that instant."""
    hs = h / slices
    if not events:
        acc = [0.0, 0.0, 0.0, 0.0]
        for s in range(slices):
            if board.lockstep:
                rb = board.advance(hs)
                recent_duties.append(tuple(int(round(d * 255)) if d == d else -1 for d in rb.duties))
                u = plant.advance(volts_from_readback(rb, v_supply), t + s * hs, hs, inner)
                readbacks.append((t + (s + 1) * hs, u))
            else:
                u = _realtime_slice(board, plant, t + s * hs, hs, inner, v_supply, newest_volts, take_frames)
            for i in range(4):
                acc[i] += u[i] / slices
        return tuple(acc)
    cuts = sorted({t + s * hs for s in range(1, slices)} | {e[0] for e in events} | {t + h})
    acc = [0.0, 0.0, 0.0, 0.0]
    a = t
    queue = list(events)
    for b in cuts:
        dt = b - a
        if dt > 1e-12:
            n = max(1, round(inner * dt / hs))
            if board.lockstep:
                rb = board.advance(dt)
                recent_duties.append(tuple(int(round(d * 255)) if d == d else -1 for d in rb.duties))
                u = plant.advance(volts_from_readback(rb, v_supply), a, dt, n)
                readbacks.append((b, u))
            else:
                u = _realtime_slice(board, plant, a, dt, n, v_supply, newest_volts, take_frames)
            for i in range(4):
                acc[i] += u[i] * dt / h
        a = b
        while queue and queue[0][0] <= b + 1e-12:
            when, kind, j = queue.pop(0)
            fire(kind, j, when)
    return tuple(acc)


def _realtime_slice(board, plant, a, dt, n, v_supply, newest_volts, take_frames):
    """One real-time slice ``(a, a + dt)``: wait for it on the wall clock, integrate the plant
    over it with the registers' voltages (emulated board) or the newest TELEMETRY's, then read
    what the board sent meanwhile; returns the voltages applied."""
    u = newest_volts()
    rb = board.advance(dt)
    if rb is not None:  # the registers are visible (emulated board): they drive the plant
        u = volts_from_readback(rb, v_supply)
    u = plant.advance(u, a, dt, n)
    if take_frames is not None:
        take_frames()
    return u


def _flip_bit(frame: bytes, rng: random.Random) -> bytes:
    data = bytearray(frame)
    i = rng.randrange(len(data) - 1)  # keep the delimiter
    data[i] ^= 1 << rng.randrange(8)
    return bytes(data)


def _append(rec, t, st, ref, u_cmd, u) -> None:
    rec["t"].append(t)
    rec["pose"].append(st[:3])
    rec["vel"].append(st[3:])
    rec["ref"].append(ref)
    rec["u_cmd"].append(u_cmd)
    rec["u"].append(u)


def _tel_summary(tel: dict[str, Any] | None) -> dict[str, Any] | None:
    if tel is None:
        return None
    return {"tick": tel["tick"], "seq": tel["pose_seq"], "u": tel["u_volts"], "duty": tel["duty"],
            "dir": tel["dir_bits"], "status": tel["status"], "cycles": tel["step_cycles"]}


def _board_counters(tel: dict[str, Any] | None) -> dict[str, Any]:
    if tel is None:
        return {"board": None}
    return {"board": {k: int(tel[k]) for k in ("crc_errors", "framing_errors", "rejected", "overruns",
                                                "slips")}}


def _timing(board: Board, step_cycles: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if step_cycles:
        arr = np.asarray(step_cycles)
        out["firmware_step_cycles"] = {"max": int(arr.max()), "mean": float(arr.mean()),
                                       "count": int(arr.size)}
    regions = getattr(board, "region_stats", None)
    if callable(regions):
        out["regions"] = regions()
    return out


def _result(spec, board_kind, kind, traj, duration, rec, status) -> RunResult:
    def arr(key, width):
        a = np.asarray(rec[key], dtype=np.float64)
        return a.reshape(-1, width) if a.size else np.zeros((0, width))

    return RunResult(spec_name=spec.name, spec_sha256=spec.sha256, board=board_kind, controller=kind,
                     trajectory=traj.name, rate_hz=float(spec.controller.rate_hz), duration_s=duration,
                     t=np.asarray(rec["t"], dtype=np.float64), pose=arr("pose", 3), vel=arr("vel", 3),
                     ref=arr("ref", 3), u_cmd=arr("u_cmd", 4), u=arr("u", 4), sigma=arr("sigma", 3),
                     lam=arr("lam", 3), mu=arr("mu", 3), sigmadot=np.zeros((len(rec["t"]), 3)),
                     status=status, dtype="float32", integral=arr("integral", 3))


class _Log:
    """JSON lines, flushed after every line (a crash keeps what was measured)."""

    def __init__(self, path: str | Path | None):
        self._f = open(path, "w", encoding="utf-8") if path else None

    def write(self, doc: dict[str, Any]) -> None:
        if self._f is not None:
            self._f.write(json.dumps(doc, separators=(",", ":"), default=_jsonable) + "\n")
            self._f.flush()

    def close_with(self, doc: dict[str, Any]) -> None:
        if self._f is not None:
            self.write(doc)
            self._f.close()
            self._f = None


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")
