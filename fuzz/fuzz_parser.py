#!/usr/bin/env python3
"""Differential fuzzing of the board's frame parser: C++ rt_link against arssmc.core.protocol.

Builds firmware/tests/link_driver.cpp with the runtime and a freshly generated
protocol_messages.h, feeds it a stream of valid and damaged frames (bit flips,
truncation, insertion, deletion, duplicated and old seq numbers, NaN/Inf/out-of-range
values and bad lengths behind a good CRC, unknown types, oversize frames, garbage) and
checks that the C parser and the Python LinkReceiver agree on every frame: the same
frames accepted with the same fields, the same reject reason for every other frame, the
same counters; and that no accepted frame has a bad CRC (checked with binascii).

    python fuzz/fuzz_parser.py [N_FRAMES] [--seed S] [--sanitize] [--keep DIR]

Prints frames/s of both parsers and the counters; exit status 1 on any disagreement.
The helpers are also used by tests/test_runtime_host.py.
"""

from __future__ import annotations

import argparse
import binascii
import math
import random
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from arssmc.core import protocol as P
from arssmc_codegen.protocol_codegen import write_protocol_header

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
PROTOCOL_TOML = FIRMWARE / "protocol.toml"
CXXFLAGS = ["-std=gnu++11", "-Wall", "-Wextra", "-Werror"]
SANITIZE = ["-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer"]


class BuildError(RuntimeError):
    """The compiler failed; the message holds the command and its output."""


def runtime_sources() -> list[Path]:
    return sorted((FIRMWARE / "src").glob("*.cpp"))


def build_link_driver(out_dir: Path, *, sanitize: bool = False, cxx: str = "g++",
                      opt: str = "-O2") -> Path:
    """Generate the protocol header into out_dir/gen and compile the link driver."""
    out_dir = Path(out_dir)
    gen = out_dir / "gen"
    write_protocol_header(PROTOCOL_TOML, gen)
    exe = out_dir / ("link_driver_san" if sanitize else "link_driver")
    cmd = [cxx, *CXXFLAGS, opt, *(SANITIZE if sanitize else []),
           f"-I{FIRMWARE / 'include'}", f"-I{gen}",
           *map(str, runtime_sources()), str(FIRMWARE / "tests" / "link_driver.cpp"),
           "-o", str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}\n{res.stdout}{res.stderr}")
    return exe


# ------------------------------------------------------------------ stream generation

def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _valid_value(f: P.FieldDef, rng: random.Random):
    if f.base == "f32":
        lo, hi = f.range if f.range else (-1e3, 1e3)
        r = rng.random()
        if r < 0.05:
            return rng.choice([lo, hi, 0.0, -0.0, 1e-42])
        return _f32(rng.uniform(lo, hi))
    if f.allowed is not None:
        return rng.choice(f.allowed)
    lo, hi = {"u8": (0, 255), "u16": (0, 65535), "u32": (0, 2**32 - 1),
              "i16": (-32768, 32767)}[f.base]
    return rng.randint(lo, hi)


def valid_fields(msg: P.MessageDef, rng: random.Random) -> dict:
    out = {}
    for f in msg.fields:
        vals = [_valid_value(f, rng) for _ in range(f.count)]
        out[f.name] = tuple(vals) if f.is_array else vals[0]
    return out


@dataclass
class Stream:
    """A fuzz stream and what went into it."""

    data: bytes
    kinds: Counter = field(default_factory=Counter)
    good_crc_payloads: set = field(default_factory=set)  # payloads built with a valid CRC


def make_stream(rng: random.Random, n_frames: int, *, direction: str = "host_to_board",
                protocol: P.Protocol | None = None) -> Stream:
    """About n_frames frame-like chunks for a receiver in ``direction``."""
    proto = protocol or P.PROTOCOL
    rx_msgs = list(proto.rx_messages(direction).values())
    other = [m for m in proto.messages if m.direction != direction]
    seq_msgs = [m for m in rx_msgs if m.seq_check] or rx_msgs
    st = Stream(b"")
    out = bytearray()
    seq = rng.choice([0, 65000, rng.randrange(65536)])
    last_frame = b""

    def payload_of(msg, s, body):
        p = P.build_payload(msg.type_id, s, body)
        st.good_crc_payloads.add(p)
        return p

    def good_frame(msg=None):
        nonlocal seq, last_frame
        msg = msg or rng.choice(seq_msgs if rng.random() < 0.85 else rx_msgs)
        seq = (seq + (1 if rng.random() < 0.9 else rng.randint(2, 40))) & 0xFFFF
        frame = P.cobs_frame(payload_of(msg, seq, P.encode_body(msg.name,
                                                                valid_fields(msg, rng),
                                                                protocol=proto)))
        last_frame = frame
        return frame

    kinds = [
        ("valid", 40), ("duplicate", 5), ("old_seq", 5), ("bitflip", 14), ("truncate", 5),
        ("insert", 5), ("delete", 3), ("bad_value", 6), ("bad_length", 3),
        ("unknown_type", 3), ("oversize", 2), ("garbage", 3), ("short", 2), ("empty", 1),
        ("swap", 3),
    ]
    names = [k for k, _ in kinds]
    weights = [w for _, w in kinds]
    for _ in range(n_frames):
        kind = rng.choices(names, weights)[0]
        st.kinds[kind] += 1
        if kind == "valid":
            out += good_frame()
        elif kind == "duplicate":
            out += last_frame or good_frame()
        elif kind == "old_seq":
            msg = rng.choice(seq_msgs)
            # mostly stale; rarely 32768 or more back, which counts as newer (a jump the
            # receiver follows, after which the regular seq looks old for a while)
            back = (rng.randint(32768, 65535) if rng.random() < 0.03
                    else rng.choice([1, 2, rng.randint(1, 32767)]))
            s = (seq - back) & 0xFFFF
            out += P.cobs_frame(payload_of(msg, s, P.encode_body(msg.name,
                                                                  valid_fields(msg, rng),
                                                                  protocol=proto)))
        elif kind in ("bitflip", "truncate", "insert", "delete", "swap"):
            frame = bytearray(good_frame())
            body = frame[:-1]
            if kind == "bitflip":
                for _ in range(rng.choice([1, 1, 1, 2, 3, 8])):
                    i = rng.randrange(len(body))
                    body[i] ^= 1 << rng.randrange(8)
            elif kind == "truncate":
                del body[rng.randrange(len(body)):]
            elif kind == "insert":
                i = rng.randrange(len(body) + 1)
                body[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
            elif kind == "delete":
                i = rng.randrange(len(body))
                del body[i:i + rng.randint(1, 3)]
            else:
                i, j = rng.randrange(len(body)), rng.randrange(len(body))
                body[i], body[j] = body[j], body[i]
            out += bytes(body) + b"\x00"
        elif kind == "bad_value":
            msg = rng.choice(rx_msgs)
            checked = [f for f in msg.fields if f.checked]
            fields = valid_fields(msg, rng)
            body = bytearray(P.encode_body(msg.name, fields, protocol=proto))
            if checked:
                f = rng.choice(checked)
                off = f.offset + rng.randrange(f.count) * f.elem_size
                if f.base == "f32":
                    lo, hi = f.range
                    bad = rng.choice([math.nan, math.inf, -math.inf, -math.nan,
                                      _f32(hi * 1.0001 + 1e-3), _f32(lo * 1.0001 - 1e-3),
                                      3e38, -3e38])
                    if rng.random() < 0.2:  # NaN with a payload
                        body[off:off + 4] = struct.pack("<I", 0x7F800000 | rng.randrange(1, 1 << 23))
                    else:
                        body[off:off + 4] = struct.pack("<f", bad)
                else:
                    code = {"u8": "B", "u16": "H", "u32": "I", "i16": "h"}[f.base]
                    lim = {"u8": 255, "u16": 65535, "u32": 2**32 - 1, "i16": 32767}[f.base]
                    bad = rng.choice([v for v in (0, 5, 9, 200, lim) if v not in f.allowed])
                    struct.pack_into("<" + code, body, off, bad)
            seq = (seq + 1) & 0xFFFF
            out += P.cobs_frame(payload_of(msg, seq, bytes(body)))
        elif kind == "bad_length":
            msg = rng.choice(rx_msgs)
            body = P.encode_body(msg.name, valid_fields(msg, rng), protocol=proto)
            n = max(0, min(proto.max_payload - P.OVERHEAD_LEN,
                           len(body) + rng.choice([-len(body), -1, 1, 2, 7])))
            body = (body + bytes(rng.randrange(256) for _ in range(8)))[:n]
            if n == msg.body_size:
                body = body[:-1]
            seq = (seq + 1) & 0xFFFF
            out += P.cobs_frame(payload_of(msg, seq, body))
        elif kind == "unknown_type":
            known = {m.type_id for m in rx_msgs}
            if other and rng.random() < 0.5:
                msg = rng.choice(other)
                body = P.encode_body(msg.name, valid_fields(msg, rng), protocol=proto)
                t = msg.type_id
            else:
                t = rng.choice([t for t in range(256) if t not in known])
                body = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
            seq = (seq + 1) & 0xFFFF
            p = P.build_payload(t, seq, body)
            st.good_crc_payloads.add(p)
            out += P.cobs_frame(p)
        elif kind == "oversize":
            if rng.random() < 0.5:
                n = rng.randint(proto.max_payload - 4, 250)
                out += P.cobs_frame(P.build_payload(rx_msgs[0].type_id, seq,
                                                    bytes(rng.randrange(256) for _ in range(n))))
            else:
                out += bytes(rng.randrange(1, 256) for _ in range(rng.randint(66, 400))) + b"\x00"
        elif kind == "garbage":
            out += bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
            if rng.random() < 0.7:
                out += b"\x00"
        elif kind == "short":
            out += P.cobs_frame(bytes(rng.randrange(256) for _ in range(rng.randint(0, 4))))
        elif kind == "empty":
            out += b"\x00" * rng.randint(1, 3)
    out += b"\x00"  # close whatever a garbage tail left open
    st.data = bytes(out)
    return st


# ------------------------------------------------------------------ running both parsers

def _float_token(bits: int) -> str:
    if (bits & 0x7F800000) == 0x7F800000 and bits & 0x7FFFFF:
        return "nan"
    return f"{bits:08x}"


def python_tokens(msg: P.MessageDef, fields: dict) -> tuple[str, ...]:
    toks: list[str] = []
    for f in msg.fields:
        vals = fields[f.name] if f.is_array else (fields[f.name],)
        for v in vals:
            if f.base == "f32":
                toks.append("nan" if math.isnan(v)
                            else f"{struct.unpack('<I', struct.pack('<f', v))[0]:08x}")
            else:
                toks.append(str(v))
    return tuple(toks)


@dataclass
class Result:
    events: list  # ("A", idx, type, seq, payload_hex, tokens) | ("R", idx, reason, type, seq, detail)
    counters: dict  # crc, framing, rejected, accepted (mod 2^16)
    seconds: float


def run_c(driver: Path, data: bytes, *, direction: str = "host_to_board",
          quiet: bool = False, lost_at: Sequence[int] = ()) -> Result:
    """Run the C++ driver on ``data``; parse its event lines and counters.

    ``lost_at``: byte offsets before which the driver calls rt_link_input_lost() (the board's
    serial driver reporting lost bytes there), ascending.
    """
    args = [str(driver), "rx", direction] + (["--quiet"] if quiet else [])
    if lost_at:
        args.append("--lost-at=" + ",".join(str(int(i)) for i in lost_at))
    t0 = time.perf_counter()
    res = subprocess.run(args, input=data, capture_output=True)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"link_driver exited with {res.returncode}:\n"
                           f"{res.stderr.decode(errors='replace')[-4000:]}")
    events = []
    counters = {}
    for line in res.stdout.decode().splitlines():
        parts = line.split()
        if parts[0] == "A":
            idx, typ, seq = int(parts[1]), int(parts[2]), int(parts[3])
            kinds = [f.base for f in P.PROTOCOL.message(typ).fields for _ in range(f.count)]
            toks = tuple(_float_token(int(t, 16)) if k == "f32" else t
                         for k, t in zip(kinds, parts[5:], strict=True))
            events.append(("A", idx, typ, seq, parts[4], toks))
        elif parts[0] == "R":
            events.append(("R", *map(int, parts[1:6])))
        elif parts[0] == "C":
            counters = {k: int(v) for k, v in (p.split("=") for p in parts[1:])}
    return Result(events, counters, dt)


def run_python(data: bytes, *, direction: str = "host_to_board",
               protocol: P.Protocol | None = None) -> tuple[Result, P.LinkReceiver]:
    """The Python receiver on the same bytes, in the driver's event format."""
    proto = protocol or P.PROTOCOL
    rx = P.LinkReceiver(direction, protocol=proto, keep_rejects=None)
    t0 = time.perf_counter()
    frames = rx.feed(data)
    dt = time.perf_counter() - t0
    rejects = iter(rx.rejects)
    frames_it = iter(frames)
    nxt = next(rejects, None)
    events = []
    for idx in range(rx.frames_seen):
        if nxt is not None and nxt.frame_index == idx:
            events.append(("R", idx, int(nxt.reason), nxt.type_id, nxt.seq, nxt.detail))
            nxt = next(rejects, None)
        else:
            fr = next(frames_it)
            msg = proto.message(fr.type_id)
            events.append(("A", idx, fr.type_id, fr.seq, fr.payload.hex(),
                           python_tokens(msg, fr.fields)))
    c = rx.counters.as_u16()
    counters = {"crc": c["crc_errors"], "framing": c["framing_errors"],
                "rejected": c["rejected"], "accepted": c["accepted"]}
    return Result(events, counters, dt), rx


def compare(c: Result, py: Result, *, limit: int = 5) -> list[str]:
    """Human-readable disagreements (empty when the parsers agree exactly)."""
    problems = []
    if c.counters != py.counters:
        problems.append(f"counters differ: C {c.counters} vs Python {py.counters}")
    if len(c.events) != len(py.events):
        problems.append(f"event count differs: C {len(c.events)} vs Python {len(py.events)}")
    for a, b in zip(c.events, py.events):
        if a != b:
            problems.append(f"frame {a[1]}: C {a} vs Python {b}")
            if len(problems) >= limit:
                break
    return problems


def bad_crc_accepted(c: Result) -> list[str]:
    """Accepted payloads whose CRC does not check out (independently, with binascii)."""
    bad = []
    for ev in c.events:
        if ev[0] == "A":
            p = bytes.fromhex(ev[4])
            if binascii.crc_hqx(p[:-2], 0xFFFF) != int.from_bytes(p[-2:], "little"):
                bad.append(ev[4])
    return bad


def fuzz_once(driver: Path, rng: random.Random, n_frames: int,
              direction: str = "host_to_board") -> dict:
    """One differential run; returns a summary (problems empty on success)."""
    st = make_stream(rng, n_frames, direction=direction)
    c = run_c(driver, st.data, direction=direction)
    py, rx = run_python(st.data, direction=direction)
    quiet = run_c(driver, st.data, direction=direction, quiet=True)
    accepted = [e for e in c.events if e[0] == "A"]
    collisions = sum(1 for e in accepted if bytes.fromhex(e[4]) not in st.good_crc_payloads)
    return {
        "problems": compare(c, py) + [f"bad CRC accepted: {p}" for p in bad_crc_accepted(c)],
        "frames": n_frames,
        "events": len(c.events),
        "bytes": len(st.data),
        "c_seconds": quiet.seconds,
        "py_seconds": py.seconds,
        "counters": c.counters,  # as the C++ link reports them: u16, wrapping
        "totals": {"crc": rx.counters.crc_errors, "framing": rx.counters.framing_errors,
                   "rejected": rx.counters.rejected, "accepted": rx.counters.accepted},
        "reasons": Counter(P.RejectReason(r.reason).name for r in rx.rejects),
        "kinds": st.kinds,
        "crc_collisions": collisions,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("n", nargs="?", type=int, default=1_000_000, help="frames to generate")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=200_000, help="frames per driver run")
    ap.add_argument("--sanitize", action="store_true", help="build with ASan+UBSan")
    ap.add_argument("--keep", type=Path, help="build directory to keep (default: temporary)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="arssmc-fuzz-")) if args.keep is None else args.keep
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        driver = build_link_driver(tmp, sanitize=args.sanitize)
        rng = random.Random(args.seed)
        total = Counter()
        reasons = Counter()
        c_s = py_s = 0.0
        nbytes = events = collisions = 0
        failed = False
        left = args.n
        while left > 0:
            n = min(args.batch, left)
            left -= n
            s = fuzz_once(driver, rng, n)
            for p in s["problems"]:
                print("MISMATCH", p)
                failed = True
            total.update(s["totals"])
            reasons.update(s["reasons"])
            c_s += s["c_seconds"]
            py_s += s["py_seconds"]
            nbytes += s["bytes"]
            events += s["events"]
            collisions += s["crc_collisions"]
        print(f"frames generated {args.n}, frame events {events}, stream {nbytes / 1e6:.1f} MB"
              f"{' (ASan+UBSan build)' if args.sanitize else ''}")
        print(f"C++ rt_link   {events / c_s:12,.0f} frames/s  {nbytes / c_s / 1e6:7.1f} MB/s "
              "(process incl. stdin)")
        print(f"Python        {events / py_s:12,.0f} frames/s  {nbytes / py_s / 1e6:7.1f} MB/s")
        print("counters (equal in C++ modulo 2^16 per batch):", dict(total))
        print("reject reasons:", dict(sorted(reasons.items())))
        print(f"accepted frames that were not built with a valid CRC (CRC-16 collisions of "
              f"damaged frames): {collisions}")
        print("RESULT", "FAIL" if failed else "OK: C++ and Python agree on every frame")
        return 1 if failed else 0
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
