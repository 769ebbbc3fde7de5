"""SIL tier: the C++ runtime (firmware/src) and the generated protocol header, built for
the host with -Wall -Wextra -Werror, checked byte for byte against arssmc.core.protocol.

The differential fuzzing helpers live in fuzz/fuzz_parser.py (also a stand-alone tool).
"""

from __future__ import annotations

import binascii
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

from arssmc.core import protocol as P
from arssmc_codegen.protocol_codegen import write_protocol_header

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"

_spec = importlib.util.spec_from_file_location("arssmc_fuzz_parser",
                                               REPO / "fuzz" / "fuzz_parser.py")
fz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fz  # dataclasses look their module up there
_spec.loader.exec_module(fz)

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

@pytest.mark.sil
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

@pytest.mark.sil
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


@pytest.mark.sil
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


@pytest.mark.sil
def test_cpp_crc_matches_binascii_and_the_bitwise_register(drivers):
    rng = random.Random(4)
    for data in [b"123456789", b"", bytes(range(256)) * 3,
                 bytes(rng.randrange(256) for _ in range(5000))]:
        res = subprocess.run([str(drivers["plain"]), "crc"], input=data, capture_output=True,
                             check=True, text=False)
        line = res.stdout.decode().strip()
        assert line == (f"crc={binascii.crc_hqx(data, 0xFFFF):04x} len={len(data)} "
                        f"exhaustive_mismatches=0")


def _failsafe_model(script: str, timeout: int) -> str:
    """Reference of rt_failsafe.h's contract on board time (periods of 1000 us): a period
    start at least ``timeout`` periods after the last pose (or START) trips, skipped
    periods ("s") counting with their time."""
    timeout_us = max(timeout * 1000, 1)
    state, last, now, fed, out = 0, 0, 0, False, []
    for op in script:
        if op in "ad":
            state, fed = (1 if op == "a" else 0), False
            last = now if op == "a" else last
        elif op == "f":
            fed = True
        elif op == "s":
            now += 1000
        elif op == "t":
            now += 1000
            if state == 1:
                if fed:
                    last, fed = now, False
                elif now - last >= timeout_us:
                    state = 2
            out.append(str(state))
    return "".join(out)


@pytest.mark.sil
@pytest.mark.parametrize("script, timeout, expected", [
    ("t f t", 3, "00"),                  # disarmed after init; feeding never arms
    ("a t t t f t", 3, "1122"),          # 3rd missed period trips; latched despite a pose
    ("a t t f t t t t", 3, "111112"),    # a pose resets the count
    ("a f t f t f t d t", 2, "1110"),    # fed every period; STOP disarms
    ("a t t a t", 2, "121"),             # START clears a trip
    ("a t", 0, "2"),                     # timeout 0 is treated as 1
    ("a f t s s t", 3, "12"),            # skipped periods count with their board time
    ("a f t s t f t", 3, "111"),         # less than the timeout since the last pose
])
def test_failsafe_contract(drivers, script, timeout, expected):
    res = subprocess.run([str(drivers["plain"]), "failsafe", str(timeout)], input=script,
                         capture_output=True, text=True, check=True)
    assert res.stdout.split()[0] == expected == _failsafe_model(script, timeout)


@pytest.mark.sil
def test_failsafe_random_scripts_match_the_model(drivers):
    rng = random.Random(8)
    for timeout in (1, 2, 5, 40):
        script = "".join(rng.choices("adfts", weights=[1, 1, 12, 20, 3], k=20_000))
        res = subprocess.run([str(drivers["plain"]), "failsafe", str(timeout)], input=script,
                             capture_output=True, text=True, check=True)
        assert res.stdout.split()[0] == _failsafe_model(script, timeout)


# ------------------------------------------------------------------ reject paths in C++

@pytest.mark.sil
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
        P.cobs_frame(P.build_payload(0x02, 15, b"\x07" + bytes(4))),     # RANGE (enum)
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


@pytest.mark.sil
def test_cpp_range_checks_agree_with_python_at_the_bounds(drivers):
    """The generated checks compare order keys (rt_check_f32_key), not floats: at every bound of
    every checked POSE field, its float32 neighbours and both zeros, C++ accepts and rejects
    (with the same detail) exactly what Python's float comparison does."""
    import numpy as np

    msg = P.PROTOCOL.message("POSE")
    base = P.encode_body("POSE", fz.valid_fields(msg, random.Random(4)))
    frames, seq = [], 100
    for f in msg.fields:
        if f.base != "f32":
            continue
        lo, hi = f.range
        for b in (lo, hi):
            for v in (b, np.nextafter(np.float32(b), np.float32(np.inf)),
                      np.nextafter(np.float32(b), np.float32(-np.inf)), 0.0, -0.0):
                body = bytearray(base)
                body[f.offset:f.offset + 4] = struct.pack("<f", float(v))
                frames.append(P.cobs_frame(P.build_payload(0x01, seq, bytes(body))))
                seq += 1
    stream = b"".join(frames)
    c = fz.run_c(drivers["plain"], stream)
    py, _ = fz.run_python(stream)
    assert fz.compare(c, py) == []
    kinds = [e[0] if e[0] == "A" else P.RejectReason(e[2]).name for e in c.events]
    assert kinds.count("RANGE") == 2 * 7 and kinds.count("A") == len(frames) - 14  # one step outside each bound


@pytest.mark.sil
def test_lost_input_drops_exactly_the_damaged_frame(drivers):
    """rt_link_input_lost (the board's serial driver lost bytes here): the frame in progress,
    or the next one when the loss falls between frames, is dropped once as LOST (framing);
    a second loss inside a frame already dropped is not counted again."""
    rng = random.Random(3)
    msg = P.PROTOCOL.message("POSE")
    frames = [P.cobs_frame(P.build_payload(0x01, 20 + i, P.encode_body("POSE", fz.valid_fields(msg, rng))))
              for i in range(5)]
    starts = [sum(len(f) for f in frames[:i]) for i in range(len(frames))]
    stream = b"".join(frames)
    # inside frame 1 (twice), at the first byte of frame 3 (between frames)
    c = fz.run_c(drivers["plain"], stream, lost_at=[starts[1] + 7, starts[1] + 20, starts[3]])
    R = P.RejectReason
    assert [(e[0], e[2]) if e[0] == "R" else (e[0], e[3]) for e in c.events] == [
        ("A", 20), ("R", R.LOST), ("A", 22), ("R", R.LOST), ("A", 24)]
    assert c.counters == {"crc": 0, "framing": 2, "rejected": 0, "accepted": 3}
    assert R.LOST.counter == "framing_errors"
    # no loss reported: all five accepted
    assert fz.run_c(drivers["plain"], stream).counters["accepted"] == 5


# ------------------------------------------------------------------ differential fuzzing

@pytest.mark.sil
def test_fuzz_100k_frames_cpp_agrees_with_python(drivers):
    summary = fz.fuzz_once(drivers["sanitized"], random.Random(12345), 100_000)
    assert summary["problems"] == []
    reasons = set(summary["reasons"])
    # every reason a byte stream can cause (LOST comes from the serial driver, tested above;
    # IMPLAUSIBLE from the application's pose gate, tested on the emulated board)
    assert reasons == {r.name for r in P.RejectReason
                       if r not in (P.RejectReason.NONE, P.RejectReason.LOST, P.RejectReason.IMPLAUSIBLE)}
    assert summary["events"] >= 90_000
    assert summary["counters"]["accepted"] >= 20_000
    # frames/s of the C++ parser (informative; never a timed assertion)
    print(f"\nC++ parser {summary['events'] / summary['c_seconds']:,.0f} frames/s, "
          f"Python {summary['events'] / summary['py_seconds']:,.0f} frames/s")


@pytest.mark.sil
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


@pytest.mark.sil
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


@pytest.mark.sil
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


# ------------------------------------------------------------------ AVR (emulator tier)

AVR_CXX = ["avr-g++", "-mmcu=atmega2560", "-DF_CPU=16000000L", "-Os", "-std=gnu++11", "-Wall",
           "-Wextra", "-Werror", "-ffunction-sections", "-fdata-sections"]
ARDUINO_AVR = Path("/usr/share/arduino/hardware/arduino/avr")
ARDUINO_FLAGS = [f"-I{ARDUINO_AVR / 'cores' / 'arduino'}", f"-I{ARDUINO_AVR / 'variants' / 'mega'}",
                 "-DARDUINO=10807", "-DARDUINO_AVR_ADK", "-DARDUINO_ARCH_AVR"]
CORE_SOURCES = ["rt_crc16.cpp", "rt_cobs.cpp", "rt_link.cpp", "rt_failsafe.cpp"]


def _need(*tools):
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed (emulator tier)")


def _run(cmd):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))}\n{res.stdout}{res.stderr}"
    assert res.stderr == "", res.stderr
    return res.stdout


def _avr_size(paths) -> dict[str, tuple[int, int, int]]:
    out = _run(["avr-size", *paths])
    sizes = {}
    for line in out.splitlines()[1:]:
        text, data, bss, _, _, name = line.split()
        sizes[Path(name).name] = (int(text), int(data), int(bss))
    return sizes


@pytest.mark.emulator
def test_runtime_compiles_for_avr_warning_free(tmp_path):
    _need("avr-g++", "avr-size")
    gen = tmp_path / "gen"
    write_protocol_header(fz.PROTOCOL_TOML, gen)
    inc = [f"-I{FIRMWARE / 'include'}", f"-I{gen}"]
    objs = []
    for src in fz.runtime_sources():
        extra = ARDUINO_FLAGS if src.name == "rt_hal_arduino.cpp" else []
        obj = tmp_path / (src.stem + ".o")
        _run([*AVR_CXX, *inc, *extra, "-c", src, "-o", obj])
        objs.append(obj)
    if not ARDUINO_AVR.is_dir():
        pytest.skip("Arduino AVR core not installed: rt_hal_arduino.cpp compiled empty")
    # the generated header and the runtime headers in one AVR translation unit
    tu = tmp_path / "uses_header.cpp"
    tu.write_text('#include "protocol_messages.h"\n'
                  "uint8_t n;\nconst rt_msg_desc *t = arssmc_rx_table_host_to_board(&n);\n")
    _run([*AVR_CXX, *inc, "-c", tu, "-o", tmp_path / "uses_header.o"])
    sizes = _avr_size(objs)
    core = {k: v for k, v in sizes.items() if k.replace(".o", ".cpp") in CORE_SOURCES}
    assert len(core) == len(CORE_SOURCES)
    assert all(d == 0 and b == 0 for _, d, b in core.values()), "the core keeps no static RAM"
    core_text = sum(t for t, _, _ in core.values())
    assert core_text < 4096
    assert sizes["rt_hal_posix.o"] == (0, 0, 0)  # compiled out on AVR
    print(f"\nAVR object sizes (text, data, bss): {sizes}; runtime core text {core_text} B")


def _selftest_tx_frames(rng: random.Random, count: int = 40) -> list[tuple[int, int, bytes]]:
    """(type, seq, body) for the AVR framing check: bodies of 0..59 bytes, zero-heavy (every
    block length COBS can see here), seqs with zero bytes, an all-zero and an all-0xFF body."""
    out = [(0x82, 0, bytes(59)), (0x83, 0xFFFF, b"\xff" * 59), (0x81, 0x0100, b""), (0x01, 0x00FF, b"\x00")]
    for _ in range(count - len(out)):
        n = rng.randrange(60)
        body = bytes(0 if rng.random() < 0.4 else rng.randrange(1, 256) for _ in range(n))
        out.append((rng.choice([0x01, 0x02, 0x81, 0x82, 0x83]), rng.choice([0, 1, 256, rng.randrange(65536)]), body))
    return out


def _selftest_stream_header(path: Path, data: bytes, tel: dict,
                            tx_frames: list[tuple[int, int, bytes]]) -> None:
    def fl(v):
        return f"{v!r}f"
    rows = ",".join(str(b) for b in data)
    tx = ",".join(str(b) for t, seq, body in tx_frames
                  for b in (t, seq & 0xFF, seq >> 8, len(body), *body))
    path.write_text(
        "/* test data for avr_selftest.cpp, written by tests/test_runtime_host.py */\n"
        "#include <avr/pgmspace.h>\n"
        f"static const uint8_t kStream[] PROGMEM = {{{rows}}};\n"
        f"static const uint16_t kStreamLen = {len(data)}u;\n"
        f"static const uint16_t kTelSeq = {tel['seq']}u;\n"
        f"static const uint16_t kTelPoseSeq = {tel['pose_seq']}u;\n"
        f"static const uint32_t kTelTick = {tel['tick']}UL;\n"
        f"static const float kTelVolts[4] = {{{', '.join(fl(v) for v in tel['u_volts'])}}};\n"
        f"static const uint8_t kTelDuty[4] = {{{', '.join(map(str, tel['duty']))}}};\n"
        f"static const uint8_t kTelDirBits = {tel['dir_bits']}u;\n"
        f"static const uint8_t kTelStatus = {tel['status']}u;\n"
        f"static const uint32_t kTelStepCycles = {tel['step_cycles']}UL;\n"
        f"static const uint16_t kTelOverruns = {tel['overruns']}u;\n"
        f"static const uint16_t kTelSlips = {tel['slips']}u;\n"
        f"static const uint8_t kTxSpec[] PROGMEM = {{{tx}}}; /* type, seq LE, len, body */\n"
        f"static const uint8_t kTxCount = {len(tx_frames)}u;\n")


@pytest.mark.emulator
def test_link_on_simavr_agrees_with_python(tmp_path):
    """The runtime compiled by avr-gcc (32-bit double, 8-bit CPU) parses a fuzz stream
    exactly like the Python model and frames TELEMETRY identically."""
    _need("avr-g++", "avr-gcc", "simavr")
    simavr_inc = Path("/usr/include/simavr")
    if not (simavr_inc / "avr" / "avr_mcu_section.h").is_file():
        pytest.skip("libsimavr-dev headers (avr/avr_mcu_section.h) not installed")
    gen = tmp_path / "gen"
    write_protocol_header(fz.PROTOCOL_TOML, gen)
    st = fz.make_stream(random.Random(2024), 400)
    tel = dict(seq=7, pose_seq=3, tick=123456, u_volts=[1.0, -0.0, -11.5, 0.1],
               duty=[0, 17, 128, 255], dir_bits=0b1010, status=0x05, step_cycles=80000,
               overruns=2, slips=1)
    tel["u_volts"] = [fz._f32(v) for v in tel["u_volts"]]
    tx_frames = _selftest_tx_frames(random.Random(77))
    _selftest_stream_header(gen / "avr_selftest_stream.h", st.data, tel, tx_frames)
    mcu = tmp_path / "mcu.o"
    _run(["avr-gcc", "-mmcu=atmega2560", "-DF_CPU=16000000L", "-Os", "-Wall", "-Wextra", "-Werror",
          f"-I{simavr_inc}", "-c", FIRMWARE / "tests" / "avr_selftest_mcu.c", "-o", mcu])
    elf = tmp_path / "selftest.elf"
    _run([*AVR_CXX, f"-I{FIRMWARE / 'include'}", f"-I{gen}", "-Wl,--gc-sections",
          "-Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000",
          *[FIRMWARE / "src" / s for s in CORE_SOURCES], FIRMWARE / "tests" / "avr_selftest.cpp",
          mcu, "-o", elf])
    res = subprocess.run(["simavr", str(elf)], capture_output=True, text=True, timeout=120)
    lines = [ln[2:] for ln in (res.stdout + res.stderr).splitlines() if ln.startswith("O:")]
    assert lines and lines[-1].startswith("T "), res.stdout + res.stderr

    def event(line):
        parts = line.split()
        if parts[0] == "A":  # A frame# type seq payload-hex
            return ("A", int(parts[1]), int(parts[2]), int(parts[3]), parts[4])
        return ("R", *map(int, parts[1:6]))  # R frame# reason type seq detail

    avr_events = [event(ln) for ln in lines if ln[0] in "AR"]
    py, _ = fz.run_python(st.data)
    assert avr_events == [e[:5] if e[0] == "A" else e for e in py.events]
    assert sum(e[0] == "A" for e in avr_events) > 100
    c_line = next(ln for ln in lines if ln.startswith("C "))
    counters = dict(kv.split("=") for kv in c_line.split()[1:])
    assert {k: int(v) for k, v in counters.items()} == py.counters

    s_line = next(ln for ln in lines if ln.startswith("S "))
    fields = {k: tel[k] for k in ("pose_seq", "tick", "u_volts", "duty", "dir_bits", "status",
                                  "step_cycles", "overruns", "slips")}
    fields.update(crc_errors=py.counters["crc"], framing_errors=py.counters["framing"],
                  rejected=py.counters["rejected"])
    assert s_line.split()[1] == P.encode_frame("TELEMETRY", tel["seq"], fields).hex()
    # rt_link_send's AVR path (CRC and COBS in one assembler loop) frames every body like Python
    f_lines = [ln.split()[1] for ln in lines if ln.startswith("F ")]
    assert f_lines == [P.cobs_frame(P.build_payload(t, seq, body)).hex() for t, seq, body in tx_frames]
    print("\nAVR link timing (Timer1 cycles at 16 MHz):", lines[-1])
