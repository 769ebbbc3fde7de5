#!/usr/bin/env python3
"""Hostile-host fuzzing of the generated firmware on the emulated board (lockstep).

Feeds the board, at the line rate, a stream of items (fuzz_parser.make_stream's kinds: valid
frames of every host-to-board type, COMMANDs included, duplicates and old seqs, bit flips,
truncations, insertions, deletions, swaps, NaN/Inf/out-of-range values, bad lengths, unknown
types, oversize frames, garbage, short and empty frames; plus delimiter storms, HELLO_REQUEST
and START/STOP spam, POSE floods and long silences), and checks against an oracle:

* the receiver model (arssmc.core.protocol.LinkReceiver, host_to_board, seq history cleared on
  every accepted START and RESET_STATE, as the board does): at every checkpoint (the line
  quiet for two periods) the board's TELEMETRY counters crc_errors and framing_errors equal
  the model's, and rejected too when the firmware's pose gate is off (on: the board's count may
  exceed the model's by at most the poses it accepted, the gate's refusals);
* safety, on every readback of the registers: a non-zero duty only while a START was accepted
  after the last accepted STOP and a pose after that START (in some state the board may still
  be acting on: the one a period before, or one after any command since), the last accepted
  pose in at most failsafe_periods + 1 periods (+ one readback slice) of board time before; no HELLO beyond one per accepted
  HELLO_REQUEST and the boot HELLO; no overrun, no slip; no reset (the counters would fall back).

    python fuzz/fuzz_board.py [N_ITEMS] [--spec PROFILE] [--gate-off] [--seed S] [--project DIR]

Prints items, rate, categories, checkpoints and the safety failures; exit status 1 on any.
``run_fuzz`` is also used by the test tier (a bounded smoke subset).
"""

from __future__ import annotations

import argparse
import dataclasses
import random
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from arssmc.core import protocol as P
from arssmc.boards.probe import LinkProbe
from arssmc.core.protocol import decode_flags

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzz_parser as fz  # noqa: E402

SIMAVR_BITS = 11
LINE_SHARE = 0.85  # fill at most this share of a period's line capacity
CHECKPOINT_EVERY = 25  # periods of traffic between two checkpoints
QUIET_PERIODS = 3  # a checkpoint's quiet line after its last byte: decoded, a TELEMETRY made
# after that (1 period) and sent (a TELEMETRY frame takes up to a period on the line)
START, STOP, RESET_STATE, HELLO_REQUEST = 1, 2, 3, 4
EXTRA_KINDS = (("delimiter_storm", 3), ("hello_spam", 3), ("start_stop_spam", 2),
               ("pose_flood", 4), ("silence", 1))


@dataclass
class FuzzResult:
    items: int = 0
    bytes_sent: int = 0
    board_s: float = 0.0
    wall_s: float = 0.0
    checkpoints: int = 0
    kinds: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    model: dict = field(default_factory=dict)
    board: dict = field(default_factory=dict)
    max_stop_latency_s: float = 0.0  # longest time a duty stayed non-zero after the last pose


@dataclass
class DriveState:
    armed: bool = False  # a START after the last STOP
    pose_since_start: bool = False
    last_pose_s: float = -1e9  # board time the last accepted pose was in

    def apply(self, t_s: float, what: str) -> None:
        if what == "start":
            self.armed, self.pose_since_start = True, False
        elif what == "stop":
            self.armed = False
        else:
            self.pose_since_start, self.last_pose_s = True, t_s

    def may_drive(self) -> bool:
        return self.armed and self.pose_since_start


class Oracle:
    """The receiver model and what the board may do, from the bytes sent and their arrival."""

    def __init__(self, react_s: float):
        self.rx = P.LinkReceiver("host_to_board")
        self.hello_requests = 0
        self.poses_accepted = 0
        self.react_s = react_s  # a command in at t has taken effect by t + react_s
        self.events: list[tuple[float, str]] = []  # (arrival board time, start/stop/pose), in order
        self.settled = DriveState()  # every event in at least react_s ago applied
        self.now = DriveState()  # every event in so far applied

    def feed(self, data: bytes, arrive_s) -> None:
        """Feed bytes one delimited piece at a time (commands take effect between frames);
        ``arrive_s(i)`` = board time the i-th byte of data is in."""
        start = 0
        while start < len(data):
            end = data.find(b"\x00", start)
            end = len(data) if end < 0 else end + 1
            for f in self.rx.feed(data[start:end]):
                t_in = arrive_s(end - 1)
                if f.name == "COMMAND":
                    op = f.fields["op"]
                    if op in (START, RESET_STATE):
                        self.rx.reset_seq()
                    if op == START:
                        self.events.append((t_in, "start"))
                    elif op == STOP:
                        self.events.append((t_in, "stop"))
                    elif op == HELLO_REQUEST:
                        self.hello_requests += 1
                elif f.name in ("POSE", "POSE_ONLY"):
                    self.poses_accepted += 1
                    self.events.append((t_in, "pose"))
            start = end

    def at(self, t_s: float) -> tuple[bool, DriveState]:
        """(may drive, now) at board time t_s: whether some state the board may still be acting
        on (the one settled react_s ago, or one after any event since) lets it drive; and the
        state with every event so far."""
        now = dataclasses.replace(self.settled)
        keep = []
        for t_in, what in self.events:
            if t_in <= t_s - self.react_s:
                self.settled.apply(t_in, what)
                now.apply(t_in, what)
        may = now.may_drive()
        for t_in, what in self.events:
            if t_s - self.react_s < t_in <= t_s:
                now.apply(t_in, what)
                may = may or now.may_drive()
            if t_in > t_s - self.react_s:
                keep.append((t_in, what))
        self.events = keep
        return may, now


def _items(rng: random.Random, enc: P.FrameEncoder):
    """Endless (kind, bytes) items."""
    names = [k for k, _ in EXTRA_KINDS]
    weights = [w for _, w in EXTRA_KINDS]
    pose = {"x_m": 0.0, "y_m": 0.0, "phi_rad": 0.0, "f_ex_n": 0.0}
    while True:
        if rng.random() < 0.2:
            kind = rng.choices(names, weights)[0]
            if kind == "delimiter_storm":
                data = b"\x00" * rng.randint(4, 60)
            elif kind == "hello_spam":
                data = b"".join(enc.encode("COMMAND", {"op": HELLO_REQUEST}) for _ in range(rng.randint(1, 4)))
            elif kind == "start_stop_spam":
                data = b"".join(enc.encode("COMMAND", {"op": rng.choice((START, STOP)),
                                                       "tick": rng.randrange(2**32)})
                                for _ in range(rng.randint(1, 3)))
            elif kind == "pose_flood":
                data = b"".join(enc.encode("POSE_ONLY", pose) for _ in range(rng.randint(1, 3)))
            else:
                data = b""
            yield kind, data
        else:
            st = fz.make_stream(rng, 1)
            (kind,) = st.kinds
            yield kind, st.data


def run_fuzz(spec, project: Path, n_items: int, seed: int = 1,
             checkpoint_every: int = CHECKPOINT_EVERY, slice_s: float = 0.004,
             progress=None) -> FuzzResult:
    """``n_items`` items into the firmware of ``project`` (built from ``spec``); the traffic is
    written and the registers read once per slice of whole periods (about ``slice_s``)."""
    res = FuzzResult()
    rng = random.Random(seed)
    h = spec.controller.period_s
    n_slice = max(1, round(slice_s / h))
    byte_s = SIMAVR_BITS / spec.board.baud
    budget = max(1, int(LINE_SHARE * n_slice * h / byte_s))
    deadline = (spec.controller.failsafe_periods + 1) * h + n_slice * h  # + one readback slice
    gate = spec.controller.pose_gate
    oracle = Oracle(react_s=h)
    wall0 = time.perf_counter()
    with LinkProbe(spec, project) as p:
        items = _items(rng, p.enc)
        line_free = p.t_s
        periods = 0
        pending: tuple[str, bytes] | None = None
        while res.items < n_items:
            # one period of traffic: items while the line has room in this period
            backlog = max(0.0, line_free - p.t_s) / byte_s  # bytes still queued for the line
            room = budget - int(backlog)
            while res.items < n_items and room > 0:
                kind, data = pending or next(items)
                pending = None
                if len(data) > room and room < budget:
                    pending = (kind, data)  # next period
                    break
                start = max(p.t_s, line_free)
                p.write(data)
                oracle.feed(data, lambda i, s=start: s + (i + 1) * byte_s)
                line_free = start + len(data) * byte_s
                room -= len(data)
                res.items += 1
                res.kinds[kind] += 1
                res.bytes_sent += len(data)
                if kind == "silence":
                    break
            for s in p.period(n_slice):
                may, now = oracle.at(s.t_s)
                if any(d > 0 for d in s.duties):
                    late = s.t_s - now.last_pose_s
                    if may:
                        res.max_stop_latency_s = max(res.max_stop_latency_s, late)
                    if not may or late > deadline:
                        res.failures.append(f"t={s.t_s:.4f} s: duties {s.duties} with armed={now.armed} "
                                            f"pose_since_start={now.pose_since_start}, last pose "
                                            f"{late * 1e3:.1f} ms ago (allowed {deadline * 1e3:.1f} ms)")
            periods += 1
            # (a reply to a request still on the line may come later than a checkpoint)
            if len(p.of("HELLO")) > 1 + oracle.hello_requests:
                res.failures.append(f"t={p.t_s:.4f} s: {len(p.of('HELLO'))} HELLO frames for "
                                    f"{oracle.hello_requests} accepted HELLO_REQUEST (a reset?)")
            if periods % max(1, checkpoint_every // n_slice) == 0 or res.items >= n_items:
                # a delimiter ends a frame left open (the board decodes a frame once its
                # delimiter is in), then the line quiet: the next TELEMETRY counts every byte
                start = max(p.t_s, line_free)
                p.write(b"\x00")
                oracle.feed(b"\x00", lambda i, s=start: s + (i + 1) * byte_s)
                line_free = start + byte_s
                p.run(line_free - p.t_s + QUIET_PERIODS * h)
                _checkpoint(p, oracle, gate, res)
                if progress is not None:
                    progress(res)
            if len(res.failures) > 20:
                break
        res.board_s = p.t_s
    res.wall_s = time.perf_counter() - wall0
    res.model = dict(oracle.rx.counters.__dict__)
    return res


def _checkpoint(p: LinkProbe, oracle: Oracle, gate: bool, res: FuzzResult) -> None:
    res.checkpoints += 1
    tel = p.last_telemetry()
    m = oracle.rx.counters
    res.board = {k: int(tel[k]) for k in ("crc_errors", "framing_errors", "rejected", "overruns", "slips")}
    where = f"checkpoint {res.checkpoints} (t={p.t_s:.3f} s)"
    for k in ("crc_errors", "framing_errors"):
        if tel[k] != getattr(m, k) & 0xFFFF:
            res.failures.append(f"{where}: board {k} {tel[k]}, model {getattr(m, k) & 0xFFFF} (mod 2^16)")
    extra = (tel["rejected"] - m.rejected) & 0xFFFF
    if (extra != 0) if not gate else (extra > oracle.poses_accepted):
        res.failures.append(f"{where}: board rejected {tel['rejected']}, model {m.rejected & 0xFFFF} (mod 2^16)"
                            + (f" (+ at most {oracle.poses_accepted} gate refusals)" if gate else ""))
    if tel["overruns"] or tel["slips"]:
        res.failures.append(f"{where}: {tel['overruns']} overruns, {tel['slips']} slips")
    if "OVERRUN" in decode_flags("status", tel["status"]):
        res.failures.append(f"{where}: OVERRUN flagged")


def build(spec, out_dir: Path) -> Path:
    from arssmc.hil_cli import prepare_firmware

    return prepare_firmware(spec, spec.controller.kind, "I", "emulated", out_dir / "firmware")


def main(argv: list[str] | None = None) -> int:
    from arssmc.core.spec import load_spec

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("n_items", nargs="?", type=int, default=1_000_000)
    ap.add_argument("--spec", default=str(Path(__file__).resolve().parents[1] / "profiles" / "mega-adk-400hz.toml"))
    ap.add_argument("--gate-off", action="store_true", help="build with controller.pose_gate = false "
                    "(every counter then matches the model exactly)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--baud", type=int, help="build for this line rate instead of the spec's "
                    "(more items per second of board time; the parser and the checks are the same)")
    ap.add_argument("--project", type=Path, help="an already built project for this spec")
    args = ap.parse_args(argv)
    spec = load_spec(args.spec)
    if args.gate_off:
        spec = dataclasses.replace(spec, controller=dataclasses.replace(spec.controller, pose_gate=False))
    if args.baud:
        spec = dataclasses.replace(spec, board=dataclasses.replace(spec.board, baud=args.baud))
    with tempfile.TemporaryDirectory(prefix="arssmc-fuzz-") as tmp:
        project = args.project or build(spec, Path(tmp))
        step = max(1, args.n_items // 20)
        mark = [step]

        shown = [0]

        def progress(r: FuzzResult) -> None:
            for f in r.failures[shown[0]:]:
                print("  failure: " + f, file=sys.stderr, flush=True)
            shown[0] = len(r.failures)
            if r.items >= mark[0]:
                mark[0] += step
                print(f"  {r.items:,} items, {r.checkpoints:,} checkpoints, {len(r.failures)} failures, "
                      f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

        t0 = time.perf_counter()
        res = run_fuzz(spec, project, args.n_items, args.seed, progress=progress)
    print(f"items {res.items:,} ({res.bytes_sent:,} bytes) in {res.board_s:.1f} s of board time, "
          f"{res.wall_s:.1f} s wall: {res.items / res.wall_s:,.0f} items/s")
    print(f"spec {spec.name} ({spec.controller.rate_hz:g} Hz, {spec.board.baud} baud), pose gate "
          f"{'on' if spec.controller.pose_gate else 'off'}, seed {args.seed}")
    print("categories: " + ", ".join(f"{k} {v:,}" for k, v in sorted(res.kinds.items())))
    counters = [f for f in res.failures if f.startswith("checkpoint") and "overrun" not in f.lower()]
    print(f"checkpoints {res.checkpoints:,} ({len(counters)} with counters unequal); model counters {res.model}; board {res.board}")
    print(f"longest drive after the last pose {res.max_stop_latency_s * 1e3:.2f} ms")
    print(f"counter mismatches {len(counters)}, safety failures {len(res.failures) - len(counters)}")
    for f in res.failures[:20]:
        print("  " + f)
    return 1 if res.failures else 0


if __name__ == "__main__":
    sys.exit(main())
