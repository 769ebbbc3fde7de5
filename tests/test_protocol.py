"""Unit tests of the serial protocol: protocol.toml loading, the Python codec, the
streaming receiver's reject paths and the generated C++ header's text."""

from __future__ import annotations

import binascii
import math
import random
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs

from arssmc.core import protocol as P
from arssmc_codegen import __version__ as CODEGEN_VERSION
from arssmc_codegen import protocol_codegen as PC

REPO = Path(__file__).resolve().parents[1]
PROTOCOL_TOML = REPO / "firmware" / "protocol.toml"
RT_INCLUDE = REPO / "firmware" / "include"

H2B = "host_to_board"
B2H = "board_to_host"


# ---------------------------------------------------------------- helpers

def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def random_fields(msg: P.MessageDef, rng: random.Random) -> dict:
    """Valid values for every field of msg (floats already float32-exact)."""
    out = {}
    for f in msg.fields:
        vals = []
        for _ in range(f.count):
            if f.base == "f32":
                lo, hi = f.range if f.range else (-1e6, 1e6)
                vals.append(f32(rng.uniform(lo, hi)))
            elif f.allowed is not None:
                vals.append(rng.choice(f.allowed))
            else:
                lo, hi = {"u8": (0, 255), "u16": (0, 65535), "u32": (0, 2**32 - 1),
                          "i16": (-32768, 32767)}[f.base]
                vals.append(rng.randint(lo, hi))
        out[f.name] = tuple(vals) if f.is_array else vals[0]
    return out


def pose(**over) -> dict:
    base = dict(tick=1, x_m=0.5, y_m=-0.25, phi_rad=0.125, vx_mps=0.0, vy_mps=0.0,
                wz_radps=0.0, f_ex_n=2.0)
    base.update(over)
    return base


def raw_frame(type_id: int, seq: int, body: bytes, *, crc_xor: int = 0) -> bytes:
    payload = bytearray(P.build_payload(type_id, seq, body))
    payload[-2] ^= crc_xor & 0xFF
    payload[-1] ^= crc_xor >> 8
    return P.cobs_frame(bytes(payload))


def board_rx() -> P.LinkReceiver:
    return P.LinkReceiver(H2B, keep_rejects=None)


POSE = P.PROTOCOL.message("POSE")
COMMAND = P.PROTOCOL.message("COMMAND")


# ---------------------------------------------------------------- CRC and COBS

@pytest.mark.parametrize("data, crc", [
    (b"123456789", 0x29B1),   # the CRC-16/CCITT-FALSE check value
    (b"", 0xFFFF),
    (b"A", 0xB915),
    (bytes(range(256)), binascii.crc_hqx(bytes(range(256)), 0xFFFF)),
])
def test_crc16_known_vectors(data, crc):
    assert P.crc16(data) == crc


def test_crc_is_little_endian_in_payload():
    payload = P.build_payload(0x01, 0x1234, b"\xAA")
    assert payload[:3] == b"\x01\x34\x12"
    assert struct.unpack("<H", payload[-2:])[0] == P.crc16(payload[:-2])


def test_cobs_frames_are_zero_free_and_terminated():
    rng = random.Random(1)
    for _ in range(500):
        msg = rng.choice(P.PROTOCOL.messages)
        frame = P.encode_frame(msg.name, rng.randrange(65536), random_fields(msg, rng))
        assert frame.endswith(b"\x00")
        assert b"\x00" not in frame[:-1]
        assert len(frame) == msg.wire_size
        assert cobs.decode(frame[:-1])[0] == msg.type_id


# ---------------------------------------------------------------- the protocol table

def test_message_table_and_wire_sizes():
    sizes = {m.name: (m.type_id, m.body_size, m.wire_size) for m in P.PROTOCOL.messages}
    assert sizes == {
        "POSE": (0x01, 32, 39),
        "POSE_ONLY": (0x03, 16, 23),
        "COMMAND": (0x02, 5, 12),
        "HELLO": (0x81, 18, 25),
        "TELEMETRY": (0x82, 42, 49),
        "DIAG": (0x83, 52, 59),
    }
    # 200 Hz at 115200 baud 8N1 leaves 57.6 bytes per period and direction: TELEMETRY (49 B
    # since it carries slips) takes 85 % of it, POSE 68 %, POSE_ONLY 40 %
    assert sizes["POSE"][2] <= 57 and sizes["TELEMETRY"][2] <= 57
    assert sizes["POSE"][2] - sizes["POSE_ONLY"][2] == 16  # no tick, no velocity
    assert all(m.payload_size <= P.PROTOCOL.max_payload for m in P.PROTOCOL.messages)


def test_every_float_sent_to_the_board_has_a_range():
    for m in P.PROTOCOL.messages:
        if m.direction == H2B:
            for f in m.fields:
                if f.base == "f32":
                    assert f.range is not None, f"{m.name}.{f.name}"
    assert POSE.fields[1].range == (-100.0, 100.0)
    assert COMMAND.fields[0].allowed == (1, 2, 3, 4)
    assert P.PROTOCOL.enums["command_op"]["HELLO_REQUEST"] == 4


def test_reject_reason_numbers_match_rt_link_h():
    text = (RT_INCLUDE / "rt_link.h").read_text()
    c_values = {m.group(1): int(m.group(2))
                for m in re.finditer(r"RT_REJECT_([A-Z_]+) = (\d+)", text)}
    assert c_values == {r.name: r.value for r in P.RejectReason}


# ---------------------------------------------------------------- round trips

@pytest.mark.parametrize("name", [m.name for m in P.PROTOCOL.messages])
def test_round_trip_per_message(name):
    rng = random.Random(name)
    msg = P.PROTOCOL.message(name)
    for _ in range(200):
        fields = random_fields(msg, rng)
        seq = rng.randrange(65536)
        frame = P.encode_frame(name, seq, fields)
        got = P.decode_frame(frame, direction=msg.direction)
        assert (got.name, got.type_id, got.seq) == (name, msg.type_id, seq)
        assert got.fields == fields
        assert P.encode_frame(name, seq, got.fields) == frame


def test_round_trip_of_edge_values():
    frame = P.encode_frame("POSE", 0, pose(x_m=-100.0, y_m=100.0, phi_rad=-1000.0,
                                             vx_mps=50.0, wz_radps=-0.0, f_ex_n=1000.0))
    got = P.decode_frame(frame, direction=H2B).fields
    assert got["x_m"] == -100.0 and got["f_ex_n"] == 1000.0
    assert math.copysign(1.0, got["wz_radps"]) == -1.0
    tel = P.PROTOCOL.message("TELEMETRY")
    fields = random_fields(tel, random.Random(3))
    fields["u_volts"] = (math.nan, math.inf, -math.inf, 1e-45)  # unchecked floats pass
    got = P.decode_frame(P.encode_frame("TELEMETRY", 9, fields), direction=B2H).fields
    assert math.isnan(got["u_volts"][0]) and got["u_volts"][1:3] == (math.inf, -math.inf)


def test_frame_encoder_numbers_and_wraps():
    enc = P.FrameEncoder(start_seq=65534)
    seqs = [P.decode_frame(enc.encode("COMMAND", {"op": 1})).seq for _ in range(4)]
    assert seqs == [65534, 65535, 0, 1]


def test_decode_flags():
    assert P.decode_flags("status", 0x05) == ("RUNNING", "SATURATED")
    assert P.decode_flags("status", 0) == ()


# ---------------------------------------------------------------- encoder refusals

@pytest.mark.parametrize("fields, pattern", [
    (pose(x_m=100.5), r"POSE field x_m \(body byte 4\): 100\.5 outside \[-100\.0, 100\.0\] m"),
    (pose(f_ex_n=math.nan), r"POSE field f_ex_n \(body byte 28\): nan is not finite"),
    (pose(vy_mps=math.inf), r"vy_mps .*inf is not finite"),
    (pose(phi_rad=1e39), r"POSE\.phi_rad: .* does not fit a float32"),
    (pose(tick=-1), r"POSE\.tick: expected an integer in \[0, 4294967295\]"),
    (pose(tick=1.5), r"POSE\.tick: expected an integer"),
    ({k: v for k, v in pose().items() if k != "y_m"}, r"POSE\.y_m: missing"),
    (dict(pose(), z_m=1.0), r"POSE\.z_m: not a field of POSE"),
])
def test_encoder_refuses_invalid_values_naming_the_field(fields, pattern):
    with pytest.raises(P.EncodeError, match=pattern):
        P.encode_frame("POSE", 1, fields)


def test_encoder_refusals_for_enums_arrays_and_names():
    with pytest.raises(P.EncodeError, match=r"COMMAND field op \(body byte 0\): 9 is not a "
                                            r"member of enum command_op"):
        P.encode_frame("COMMAND", 1, {"op": 9})
    tel = random_fields(P.PROTOCOL.message("TELEMETRY"), random.Random(0))
    with pytest.raises(P.EncodeError, match=r"TELEMETRY\.u_volts: expected 4 values, got 3"):
        P.encode_frame("TELEMETRY", 1, dict(tel, u_volts=(1.0, 2.0, 3.0)))
    with pytest.raises(P.EncodeError, match=r"TELEMETRY\.duty\[2\]: expected an integer in "
                                            r"\[0, 255\]"):
        P.encode_frame("TELEMETRY", 1, dict(tel, duty=(0, 1, 256, 3)))
    with pytest.raises(P.EncodeError, match="unknown message 'NOPE'"):
        P.encode_frame("NOPE", 1, {})
    # validate=False builds what the board must reject
    frame = P.encode_frame("POSE", 1, pose(x_m=math.nan), validate=False)
    with pytest.raises(P.FrameError) as ei:
        P.decode_frame(frame, direction=H2B)
    assert ei.value.reason is P.RejectReason.NOT_FINITE and ei.value.field == "x_m"


# ---------------------------------------------------------------- receive: every reject path

def _reject_cases():
    good = P.encode_body("POSE", pose())
    big = bytes(range(1, 70))  # 69 non-zero bytes: decodes past max_payload
    return [
        # (name, frame bytes, reason, counter, type, detail, message regex)
        ("oversize", P.cobs_frame(big), P.RejectReason.OVERSIZE, "framing_errors", 0, 0,
         r"frame 0 at stream byte 0: COBS frame is 70 bytes, more than max_payload 64"),
        ("oversize-payload", P.cobs_frame(bytes(65)), P.RejectReason.OVERSIZE,
         "framing_errors", 0, 0, r"more than max_payload"),
        ("truncated", b"\x09\x01\x02\x03\x04\x00",  # code 9 announces 8 bytes, 4 come
         P.RejectReason.TRUNCATED, "framing_errors", 0, 0, r"COBS frame truncated"),
        ("short", P.cobs_frame(b"\x01\x02\x03\x04"), P.RejectReason.SHORT, "framing_errors",
         0, 4, r"payload is 4 bytes, shorter than type\+seq\+crc \(5\)"),
        ("empty-payload", b"\x01\x00", P.RejectReason.SHORT, "framing_errors", 0, 0,
         r"payload is 0 bytes"),
        ("crc", raw_frame(0x01, 1, good, crc_xor=0x0100), P.RejectReason.CRC, "crc_errors",
         0, 0, r"frame CRC mismatch: payload bytes 35\.\.36 say 0x"),
        ("unknown-type", raw_frame(0x55, 1, good), P.RejectReason.UNKNOWN_TYPE, "rejected",
         0x55, 0, r"frame type 0x55 \(byte 0\) is not a known message for direction "
                  r"host_to_board"),
        ("wrong-direction", P.encode_frame("COMMAND", 1, {"op": 1}).replace(b"\x02", b"\x82", 1),
         P.RejectReason.CRC, "crc_errors", 0, 0, r"CRC mismatch"),
        ("telemetry-to-board", P.encode_frame("TELEMETRY", 1, random_fields(
            P.PROTOCOL.message("TELEMETRY"), random.Random(5))), P.RejectReason.UNKNOWN_TYPE,
         "rejected", 0x82, 0, r"type 0x82"),
        ("bad-length", raw_frame(0x01, 1, good + b"\x01"), P.RejectReason.BAD_LENGTH,
         "rejected", 0x01, 33, r"POSE seq 1: body is 33 bytes, expected 32"),
        ("bad-length-short", raw_frame(0x02, 1, b""), P.RejectReason.BAD_LENGTH, "rejected",
         0x02, 0, r"COMMAND seq 1: body is 0 bytes, expected 5"),
        ("nan", P.encode_frame("POSE", 1, pose(y_m=math.nan), validate=False),
         P.RejectReason.NOT_FINITE, "rejected", 0x01, 8,
         r"POSE field y_m \(body byte 8\): nan is not finite"),
        ("inf", P.encode_frame("POSE", 1, pose(f_ex_n=-math.inf), validate=False),
         P.RejectReason.NOT_FINITE, "rejected", 0x01, 28, r"f_ex_n \(body byte 28\): -inf"),
        ("range", P.encode_frame("POSE", 1, pose(phi_rad=1000.5), validate=False),
         P.RejectReason.RANGE, "rejected", 0x01, 12,
         r"POSE field phi_rad \(body byte 12\): 1000\.5 outside \[-1000\.0, 1000\.0\] rad"),
        ("enum", P.encode_frame("COMMAND", 1, {"op": 0}, validate=False), P.RejectReason.RANGE,
         "rejected", 0x02, 0, r"COMMAND field op \(body byte 0\): 0 is not a member of enum"),
    ]


@pytest.mark.parametrize("case", _reject_cases(), ids=lambda c: c[0])
def test_every_reject_path_is_counted_with_a_reason(case):
    _, frame, reason, counter, type_id, detail, pattern = case
    rx = board_rx()
    assert rx.feed(frame) == []
    assert len(rx.rejects) == 1
    rej = rx.rejects[0]
    assert (rej.reason, rej.type_id, rej.detail) == (reason, type_id, detail)
    assert re.search(pattern, rej.message), rej.message
    counts = rx.counters.__dict__
    assert counts[counter] == 1
    assert sum(counts.values()) == 1
    assert reason.counter == counter
    # the link resynchronises: the next good frame is accepted
    nxt = P.encode_frame("POSE", 2, pose())
    assert [f.seq for f in rx.feed(nxt)] == [2]


def test_stale_and_duplicated_seq_rejected():
    rx = board_rx()
    frames = [P.encode_frame("POSE", s, pose(tick=s)) for s in (10, 11, 11, 9, 12)]
    accepted = [f.seq for f in rx.feed(b"".join(frames))]
    assert accepted == [10, 11, 12]
    assert [r.reason for r in rx.rejects] == [P.RejectReason.STALE_SEQ] * 2
    assert [r.frame_index for r in rx.rejects] == [2, 3]
    assert "POSE seq 11 is not newer than the last accepted seq 11" in rx.rejects[0].message
    assert rx.counters.rejected == 2 and rx.counters.accepted == 3


def test_commands_are_not_seq_checked_and_reset_seq_forgets():
    rx = board_rx()
    cmd = P.encode_frame("COMMAND", 5, {"op": 1})
    assert len(rx.feed(cmd + cmd)) == 2
    rx.feed(P.encode_frame("POSE", 100, pose()))
    assert rx.feed(P.encode_frame("POSE", 0, pose())) == []  # a restarted host is stale...
    rx.reset_seq()  # ...until START / RESET_STATE
    assert [f.seq for f in rx.feed(P.encode_frame("POSE", 0, pose()))] == [0]


@pytest.mark.parametrize("seq, last, newer", [
    (1, 0, True), (0, 0, False), (0, 1, False), (32767, 0, True), (32768, 0, False),
    (0, 65535, True), (5, 65530, True), (65535, 0, False), (0, 32768, False),
    (32768, 1, True), (1, 32768, False),
])
def test_seq_newer_wraps_with_window_32768(seq, last, newer):
    assert P.seq_newer(seq, last) is newer


def test_seq_wrap_around_through_the_receiver():
    rx = board_rx()
    seqs = [65533, 65534, 65535, 0, 1, 65535, 2]
    accepted = [f.seq for f in rx.feed(b"".join(P.encode_frame("POSE", s, pose())
                                                for s in seqs))]
    assert accepted == [65533, 65534, 65535, 0, 1, 2]
    assert rx.rejects[0].reason is P.RejectReason.STALE_SEQ and rx.rejects[0].seq == 65535


def test_decoder_resyncs_after_garbage():
    rng = random.Random(7)
    rx = board_rx()
    good = [P.encode_frame("POSE", s, pose(tick=s)) for s in range(1, 6)]
    garbage = bytes(rng.randrange(1, 256) for _ in range(300))
    stream = garbage + b"\x00" + good[0] + bytes(rng.randrange(1, 256) for _ in range(5)) \
        + b"\x00" + b"".join(good[1:]) + b"\x00\x00\x00"
    assert [f.seq for f in rx.feed(stream)] == [1, 2, 3, 4, 5]
    assert rx.counters.framing_errors + rx.counters.crc_errors == 2
    assert rx.counters.accepted == 5


def test_feeding_byte_by_byte_equals_feeding_at_once():
    rng = random.Random(11)
    parts = []
    for s in range(60):
        f = P.encode_frame("POSE", s, pose(tick=s))
        if s % 7 == 3:
            f = f[: rng.randrange(1, len(f))] + b"\x00"
        if s % 11 == 5:
            f = bytes(rng.randrange(256) for _ in range(80)) + b"\x00" + f
        parts.append(f)
    stream = b"".join(parts)
    a, b = board_rx(), board_rx()
    got_a = [f.seq for f in a.feed(stream)]
    got_b = [f.seq for byte in stream for f in b.feed(bytes([byte]))]
    assert got_a == got_b
    assert a.counters == b.counters
    assert [(r.reason, r.stream_offset) for r in a.rejects] == \
        [(r.reason, r.stream_offset) for r in b.rejects]


def test_host_receiver_accepts_board_frames_and_counts_gaps():
    rx = P.LinkReceiver(B2H)
    rng = random.Random(2)
    tel = P.PROTOCOL.message("TELEMETRY")
    frames = [P.encode_frame("TELEMETRY", s, random_fields(tel, rng)) for s in (0, 1, 4, 5)]
    frames.append(P.encode_frame("POSE", 6, pose()))  # not for the host
    got = rx.feed(b"".join(frames))
    assert [f.seq for f in got] == [0, 1, 4, 5]
    assert rx.lost == 2
    assert rx.rejects[0].reason is P.RejectReason.UNKNOWN_TYPE


# ---------------------------------------------------------------- protocol.toml validation

BAD_SPECS = [
    ('name = "x_m", type = "f32"', 'name = "x_m", type = "f64"',
     r"messages\[0\] \(POSE\)\.fields\[1\]\.type: expected u8"),
    ('{ name = "x_m", type = "f32", unit = "m", range = [-100.0, 100.0] }',
     '{ name = "x_m", type = "f32", unit = "m" }',
     r"messages\[0\] \(POSE\)\.fields\[1\]\.range: required for f32 fields sent to the board"),
    ("id = 0x02", "id = 0x01", r"messages\[1\] \(COMMAND\)\.id: expected an id not used by POSE"),
    ('name = "y_m"', 'name = "x_m"', r"fields\[2\]\.name: expected a name not used before"),
    ('name = "tick", type = "u32"', 'name = "class", type = "u32"',
     r"fields\[0\]\.name: expected a name that is no Python or C\+\+ keyword"),
    ("max_payload = 64", "max_payload = 40", r"messages\[3\] \(TELEMETRY\)\.fields: expected "
                                              r"a body of at most 35 bytes \(max_payload\), got 42"),
    ('enum = "command_op"', 'enum = "colour"', r"COMMAND\)\.fields\[0\]\.enum: expected one of"),
    ("RUNNING = 0x01", "RUNNING = 0x03", r"flags\.status\.RUNNING: expected a single bit"),
    ("range = [-50.0, 50.0], doc", "range = [50.0, -50.0], doc", r"range: expected lo < hi"),
    ('direction = "host_to_board"', 'direction = "sideways"', r"direction: expected one of"),
]


@pytest.mark.parametrize("old, new, pattern", BAD_SPECS, ids=[b[2][:40] for b in BAD_SPECS])
def test_bad_protocol_toml_names_the_field(tmp_path, old, new, pattern):
    text = PROTOCOL_TOML.read_text()
    assert old in text
    bad = tmp_path / "protocol.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(P.ProtocolSpecError, match=pattern):
        P.load_protocol(bad)


def test_unknown_key_and_unreadable_file(tmp_path):
    text = PROTOCOL_TOML.read_text().replace('seq_check = true\ndoc', 'seq_check = true\ncolour = 1\ndoc', 1)
    bad = tmp_path / "p.toml"
    bad.write_text(text)
    with pytest.raises(P.ProtocolSpecError, match=r"messages\[0\]\.colour: unknown key"):
        P.load_protocol(bad)
    with pytest.raises(P.ProtocolSpecError, match="cannot read"):
        P.load_protocol(tmp_path / "missing.toml")


# ---------------------------------------------------------------- generated header (text)

def test_header_banner_version_lock_and_determinism():
    text = PC.render_protocol_header(PROTOCOL_TOML)
    assert text == PC.render_protocol_header(PROTOCOL_TOML)
    sha = P.load_protocol(PROTOCOL_TOML).sha256
    assert (f"generated by arssmc_codegen {CODEGEN_VERSION} from protocol.toml sha256 {sha}, "
            f"template protocol_messages.h.j2 — do not edit") in text
    assert f"#define ARSSMC_PROTOCOL_VERSION {P.PROTOCOL.version}\n" in text
    assert f"#if !defined(ARSSMC_RT_VERSION) || ARSSMC_RT_VERSION != {PC.RT_VERSION}" in text
    assert text.endswith("#endif /* ARSSMC_PROTOCOL_MESSAGES_H */\n")
    for m in P.PROTOCOL.messages:
        assert f"#define ARSSMC_MSG_{m.name} 0x{m.type_id:02X}u" in text
        assert f"#define ARSSMC_{m.name}_BODY_LEN {m.body_size}u" in text
        for f in m.fields:
            assert f"#define ARSSMC_{m.name}_OFF_{f.name.upper()} {f.offset}u" in text
    # f_ex_n in [-1000, 1000]: the order keys of -1000.0f (~0xC47A0000) and 1000.0f (0x447A0000 | 2^31)
    assert "rt_check_f32_key(body + 28u, 0x3B85FFFFUL, 0xC47A0000UL);" in text
    assert "if (!(v >= 1u && v <= 4u))" in text


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _key_of(v: float) -> int:
    bits = struct.unpack("<I", struct.pack("<f", v))[0]
    return (~bits & 0xFFFFFFFF) if bits & 0x80000000 else bits | 0x80000000


def test_f32_order_keys_accept_exactly_what_the_float_comparison_accepts():
    """The board checks ranges by comparing order keys (no soft-float): the same verdict as
    lo <= v <= hi on every finite value, zeros of both signs and the bounds' neighbours."""
    rng = random.Random(11)
    bounds = [(-100.0, 100.0), (-1000.0, 1000.0), (0.0, 5.0), (-0.0, 5.0), (-5.0, 0.0), (-5.0, -0.0),
              (0.0, 0.0), (1.5, 2.5), (-2.5, -1.5), (-3.4e38, 3.4e38)]
    for lo, hi in bounds:
        lo, hi = _f32(lo), _f32(hi)
        klo, khi = PC.f32_order_key(lo, lower=True), PC.f32_order_key(hi, lower=False)
        probes = [0.0, -0.0, lo, hi, 1e-45, -1e-45, 3.4e38, -3.4e38]
        for b in (lo, hi):
            probes += [float(np.nextafter(np.float32(b), np.float32(np.inf))),
                       float(np.nextafter(np.float32(b), np.float32(-np.inf)))]
        span = min(2 * max(abs(lo), abs(hi)) + 1, 3.4e38)
        probes += [_f32(rng.uniform(-span, span)) for _ in range(2000)]
        probes += [struct.unpack("<f", struct.pack("<I", rng.getrandbits(32)))[0] for _ in range(2000)]
        for v in map(_f32, probes):  # what the wire carries
            if not math.isfinite(v):
                continue
            assert (klo <= _key_of(v) <= khi) == (lo <= v <= hi), (lo, hi, v)


def test_header_is_identical_across_processes():
    code = ("import sys; from arssmc_codegen.protocol_codegen import render_protocol_header as r;"
            f" sys.stdout.write(r({str(PROTOCOL_TOML)!r}))")
    outs = [subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                           env={"PYTHONHASHSEED": seed, "PATH": ""}).stdout
            for seed in ("1", "2")]
    assert outs[0] == outs[1] == PC.render_protocol_header(PROTOCOL_TOML).encode()


def test_codegen_runtime_version_matches_the_runtime_header():
    text = (RT_INCLUDE / "arssmc_rt.h").read_text()
    assert re.search(r"#define ARSSMC_RT_VERSION (\d+)", text).group(1) == str(PC.RT_VERSION)


def test_template_environment_is_strict():
    env = PC._environment()
    assert env.undefined.__name__ == "StrictUndefined"
    assert env.trim_blocks and env.lstrip_blocks and env.keep_trailing_newline


@pytest.mark.parametrize("allowed, base, cond", [
    ((1, 2, 3, 4), "u8", "!(v >= 1u && v <= 4u)"),
    ((0, 1, 2), "u8", "!(v <= 2u)"),
    ((1, 2, 7), "u8", "!((v >= 1u && v <= 2u) || (v == 7u))"),
    ((250, 255), "u8", "!((v == 250u) || (v == 255u))"),
])
def test_int_reject_conditions_avoid_always_true_comparisons(allowed, base, cond):
    f = P.FieldDef(name="v", type=base, base=base, count=1, unit="", doc="", offset=0, index=0,
                   range=None, enum="e", allowed=allowed, flags=None)
    assert PC._int_reject_cond(f) == cond


# ---------------------------------------------------------------- the rig's check of HELLO

def test_a_board_on_another_protocol_version_is_refused_by_name():
    from arssmc.core.errors import BoardError
    from arssmc.rig import _check_hello
    from arssmc.core.spec import load_spec

    spec = load_spec(Path(__file__).resolve().parents[1] / "profiles" / "mega-adk.toml")
    hello = {"protocol_version": P.PROTOCOL.version, "spec_sha8": spec.sha256[:16],
             "controller_kind": 1, "rate_hz": 200}
    _check_hello(hello, spec, "arssmc")  # the board this host expects
    with pytest.raises(BoardError, match=r"protocol version 2, this host version 5 .*rebuild"):
        _check_hello(dict(hello, protocol_version=2), spec, "arssmc")
    with pytest.raises(BoardError, match=r"spec sha256 00"):
        _check_hello(dict(hello, spec_sha8="00" * 8), spec, "arssmc")
