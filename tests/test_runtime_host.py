"""SIL tier: the C++ runtime (firmware/src) and the generated protocol header, built for
the host with -Wall -Wextra -Werror, checked byte for byte against arssmc.protocol.

The differential fuzzing helpers live in fuzz/fuzz_parser.py (also a stand-alone tool).
"""

from __future__ import annotations

import importlib.util
import math
import os
import random
import select
import shutil
import struct
import subprocess
import sys
import time
import tty
from pathlib import Path

import pytest

from arssmc import protocol as P
from arssmc_codegen.protocol_codegen import write_protocol_header

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"

_spec = importlib.util.spec_from_file_location("arssmc_fuzz_parser",
                                               REPO / "fuzz" / "fuzz_parser.py")
fz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fz  # dataclasses look their module up there
_spec.loader.exec_module(fz)

pytestmark = pytest.mark.sil

H2B = "host_to_board"
B2H = "board_to_host"


@pytest.fixture(scope="module")
def drivers(tmp_path_factory):
    if shutil.which("g++") is None:
        pytest.skip("g++ not installed (the sil tier needs a host C++ compiler)")
    out = tmp_path_factory.mktemp("link_driver")
    return {"plain": fz.build_link_driver(out), "sanitized": fz.build_link_driver(out, sanitize=True)}


def _f32_bits(v: float) -> str:
    return f"{struct.unpack('<I', struct.pack('<f', v))[0]:08x}"


def _tx_line(msg: P.MessageDef, seq: int, fields: dict) -> str:
    toks = [msg.name, str(seq)]
    for f in msg.fields:
        vals = fields[f.name] if f.is_array else (fields[f.name],)
        toks += [_f32_bits(v) if f.base == "f32" else str(v) for v in vals]
    return " ".join(toks)


# ------------------------------------------------------------------ build

@pytest.mark.parametrize("opt", ["-O0", "-O2", "-Os"])
def test_runtime_compiles_warning_free_on_the_host(tmp_path, opt):
    if shutil.which("g++") is None:
        pytest.skip("g++ not installed")
    gen = tmp_path / "gen"
    write_protocol_header(fz.PROTOCOL_TOML, gen)
    for src in [*fz.runtime_sources(), FIRMWARE / "tests" / "link_driver.cpp"]:
        cmd = ["g++", *fz.CXXFLAGS, opt, f"-I{FIRMWARE / 'include'}", f"-I{gen}", "-c", str(src),
               "-o", str(tmp_path / (src.stem + ".o"))]
        res = subprocess.run(cmd, capture_output=True, text=True)
        assert res.returncode == 0, f"{' '.join(cmd)}\n{res.stderr}"
        assert res.stderr == ""


# ------------------------------------------------------------------ encoding agreement

def test_cpp_encodes_frames_identically_to_python(drivers):
    rng = random.Random(20)
    lines, expected = [], []
    for msg in P.PROTOCOL.messages:
        for i in range(150):
            fields = fz.valid_fields(msg, rng)
            if msg.name in ("TELEMETRY", "DIAG") and i % 10 == 0:
                # unchecked floats travel as they are, NaN and Inf included
                key = "u_volts" if msg.name == "TELEMETRY" else "sigma"
                fields[key] = (math.inf, -math.inf, math.nan) + tuple(fields[key][3:])
            seq = rng.choice([0, 65535, rng.randrange(65536)])
            lines.append(_tx_line(msg, seq, fields))
            expected.append(P.encode_frame(msg.name, seq, fields).hex())
    res = subprocess.run([str(drivers["plain"]), "tx"], input="\n".join(lines) + "\n",
                         capture_output=True, text=True, check=True)
    got = res.stdout.split()
    assert len(got) == len(expected)
    for line, g, e in zip(lines, got, expected):
        assert g == e, f"C++ and Python disagree on {line}"


@pytest.mark.parametrize("direction", [H2B, B2H])
def test_cpp_decodes_python_frames_with_the_same_fields(drivers, direction):
    rng = random.Random(direction)
    msgs = list(P.PROTOCOL.rx_messages(direction).values())
    frames, sent = [], []
    for seq in range(1, 800):
        msg = rng.choice(msgs)
        fields = fz.valid_fields(msg, rng)
        frames.append(P.encode_frame(msg.name, seq, fields))
        sent.append((msg, seq, fields))
    c = fz.run_c(drivers["plain"], b"".join(frames), direction=direction)
    assert [e[0] for e in c.events] == ["A"] * len(sent)
    for ev, (msg, seq, fields) in zip(c.events, sent):
        assert ev[2:4] == (msg.type_id, seq)
        assert ev[5] == fz.python_tokens(msg, fields)
    assert c.counters == {"crc": 0, "framing": 0, "rejected": 0, "accepted": len(sent)}


# ------------------------------------------------------------------ reject paths in C++

def test_cpp_reports_each_reject_reason_like_python(drivers):
    good = P.encode_body("POSE", fz.valid_fields(P.PROTOCOL.message("POSE"), random.Random(1)))
    bad_nan = bytearray(good)
    bad_nan[8:12] = struct.pack("<f", math.nan)
    bad_range = bytearray(good)
    bad_range[28:32] = struct.pack("<f", 1000.5)
    payload = P.build_payload(0x01, 4, good)
    stream = b"".join([
        P.cobs_frame(P.build_payload(0x01, 10, good)),                   # accepted
        P.cobs_frame(bytes(range(1, 70))),                               # OVERSIZE
        b"\x09\x01\x02\x03\x00",                                         # TRUNCATED
        P.cobs_frame(b"\x01\x02"),                                       # SHORT
        P.cobs_frame(payload[:-1] + bytes([payload[-1] ^ 0x40])),        # CRC
        P.cobs_frame(P.build_payload(0x82, 11, good)),                   # UNKNOWN_TYPE
        P.cobs_frame(P.build_payload(0x01, 12, good[:-1])),              # BAD_LENGTH
        P.cobs_frame(P.build_payload(0x01, 10, good)),                   # STALE_SEQ
        P.cobs_frame(P.build_payload(0x01, 13, bytes(bad_nan))),         # NOT_FINITE
        P.cobs_frame(P.build_payload(0x01, 14, bytes(bad_range))),       # RANGE
        P.cobs_frame(P.build_payload(0x02, 15, b"\x07")),                # RANGE (enum)
        P.cobs_frame(P.build_payload(0x01, 16, good)),                   # accepted
    ])
    c = fz.run_c(drivers["plain"], stream)
    py, _ = fz.run_python(stream)
    assert fz.compare(c, py) == []
    R = P.RejectReason
    assert [e[2] if e[0] == "R" else "A" for e in c.events] == [
        "A", R.OVERSIZE, R.TRUNCATED, R.SHORT, R.CRC, R.UNKNOWN_TYPE, R.BAD_LENGTH,
        R.STALE_SEQ, R.NOT_FINITE, R.RANGE, R.RANGE, "A"]
    details = [e[5] for e in c.events if e[0] == "R"]
    assert details == [0, 0, 2, 0, 0, 31, 0, 8, 28, 0]
    assert c.counters == {"crc": 1, "framing": 3, "rejected": 6, "accepted": 2}


# ------------------------------------------------------------------ differential fuzzing

def test_fuzz_100k_frames_cpp_agrees_with_python(drivers):
    summary = fz.fuzz_once(drivers["sanitized"], random.Random(12345), 100_000)
    assert summary["problems"] == []
    reasons = set(summary["reasons"])
    assert reasons == {r.name for r in P.RejectReason if r is not P.RejectReason.NONE}
    assert summary["events"] >= 90_000
    assert summary["counters"]["accepted"] >= 20_000
    # frames/s of the C++ parser (informative; never a timed assertion)
    print(f"\nC++ parser {summary['events'] / summary['c_seconds']:,.0f} frames/s, "
          f"Python {summary['events'] / summary['py_seconds']:,.0f} frames/s")


def test_fuzz_board_to_host_direction(drivers):
    summary = fz.fuzz_once(drivers["sanitized"], random.Random(99), 20_000, direction=B2H)
    assert summary["problems"] == []
    assert summary["counters"]["accepted"] > 5_000


# ------------------------------------------------------------------ POSIX HAL

def _telemetry_after(frames_in: bytes, out: bytes) -> list[P.Frame]:
    rx = P.LinkReceiver(B2H)
    got = rx.feed(out)
    assert rx.counters.crc_errors == rx.counters.framing_errors == rx.counters.rejected == 0
    return got


def _loop_input() -> tuple[bytes, list[dict]]:
    enc = P.FrameEncoder(start_seq=65530)
    poses = [dict(tick=i, x_m=0.5 * i, y_m=-0.25, phi_rad=0.125 * i, vx_mps=0.0, vy_mps=0.0,
                  wz_radps=0.0, f_ex_n=3.0) for i in range(12)]
    data = enc.encode("COMMAND", {"op": 1}) + b"".join(enc.encode("POSE", p) for p in poses)
    return data, poses


def test_posix_hal_loop_over_stdin_stdout(drivers):
    data, poses = _loop_input()
    res = subprocess.run([str(drivers["sanitized"]), "loop"], input=data, capture_output=True,
                         timeout=30)
    assert res.returncode == 0, res.stderr.decode()
    got = _telemetry_after(data, res.stdout)
    assert [f.seq for f in got] == list(range(12))
    assert [f.fields["pose_seq"] for f in got] == [(65531 + i) & 0xFFFF for i in range(12)]
    assert [f.fields["u_volts"][0] for f in got] == [p["x_m"] for p in poses]
    assert all(f.fields["status"] == 0x01 and f.fields["duty"] == (10, 20, 30, 40) for f in got)
    hal = res.stderr.decode()
    assert "pwm_writes=48 duty2=10 duty5=40" in hal and "marks=12/12 eof=1 errno=0" in hal


def test_posix_hal_loop_over_a_pty(drivers):
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    proc = subprocess.Popen([str(drivers["plain"]), "loop", "--port", path],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        data, poses = _loop_input()
        time.sleep(0.2)  # let the driver open and configure the port
        os.write(master, data)
        out = b""
        deadline = time.monotonic() + 10
        while out.count(b"\x00") < len(poses) and time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                out += os.read(master, 4096)
        got = _telemetry_after(data, out)
        assert [f.fields["u_volts"][2] for f in got] == [p["phi_rad"] for p in poses]
    finally:
        os.close(master)
        os.close(slave)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    assert proc.returncode == 0, err.decode()
    assert "pwm_writes=48" in err.decode()
