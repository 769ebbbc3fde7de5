"""Host side of the arssmc serial protocol (the Python codec).

The protocol is described once, in ``firmware/protocol.toml``; this module loads it at
import (:data:`PROTOCOL`) and derives every struct format, size and check from it. The
C++ side is generated from the same file by ``arssmc_codegen.protocol_codegen``.

Framing (docs/design.md)::

    payload = type u8 | seq u16 | body | crc u16        all little-endian
    crc     = CRC-16/CCITT-FALSE(type|seq|body)          = binascii.crc_hqx(data, 0xFFFF)
    frame   = COBS(payload) 0x00                          payload <= max_payload bytes

COBS comes from the ``cobs`` package and the CRC from :mod:`binascii`; nothing here
re-implements either.

The receive path (:class:`LinkReceiver`) applies the checks of the board's ``rt_link`` in
the same order and reports the same :class:`RejectReason` and detail, so the two can be
compared frame by frame:

1. framing: oversize (more than ``max_payload`` decoded bytes), truncated (a COBS block cut
   by the 0x00), short (payload below 5 bytes)                 -> ``framing_errors``
2. CRC mismatch                                               -> ``crc_errors``
3. unknown type (for the receiving direction), bad body length, a field value that is
   not finite or out of its declared range/enum (detail = byte offset in the body),
   stale or out-of-order seq of a ``seq_check`` message        -> ``rejected``

Typical use on the host::

    enc = FrameEncoder()
    port.write(enc.encode("POSE", {"tick": 7, "x_m": 0.1, ...}))
    rx = LinkReceiver("board_to_host")
    for frame in rx.feed(port.read(256)):
        print(frame.name, frame.seq, frame.fields)
"""

from __future__ import annotations

import binascii
import enum
import hashlib
import keyword
import math
import os
import re
import struct
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cobs import cobs

__all__ = [
    "CRC_LEN",
    "DIRECTIONS",
    "HEADER_LEN",
    "OVERHEAD_LEN",
    "PROTOCOL",
    "SEQ_WINDOW",
    "EncodeError",
    "FieldDef",
    "Frame",
    "FrameEncoder",
    "FrameError",
    "LinkCounters",
    "LinkReceiver",
    "MessageDef",
    "Protocol",
    "ProtocolError",
    "ProtocolSpecError",
    "Reject",
    "RejectReason",
    "build_payload",
    "check_body",
    "cobs_frame",
    "crc16",
    "decode_body",
    "decode_flags",
    "decode_frame",
    "decode_payload",
    "default_protocol_path",
    "encode_body",
    "encode_frame",
    "load_protocol",
    "seq_newer",
]

HEADER_LEN = 3  # type u8 + seq u16
CRC_LEN = 2
OVERHEAD_LEN = HEADER_LEN + CRC_LEN  # smallest valid payload (empty body)
SEQ_WINDOW = 32768  # a seq is newer than `last` when (seq - last) mod 2^16 is in [1, 32768)
DIRECTIONS = ("host_to_board", "board_to_host")

# base type -> (struct code, size in bytes, min, max)
_BASE_TYPES: dict[str, tuple[str, int, float, float]] = {
    "u8": ("B", 1, 0, 0xFF),
    "u16": ("H", 2, 0, 0xFFFF),
    "u32": ("I", 4, 0, 0xFFFFFFFF),
    "i16": ("h", 2, -0x8000, 0x7FFF),
    "f32": ("f", 4, -math.inf, math.inf),
}
_TYPE_RE = re.compile(r"^(u8|u16|u32|i16|f32)(?:\[([1-9][0-9]*)\])?$")
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_CXX_KEYWORDS = frozenset(
    """alignas alignof and and_eq asm auto bitand bitor bool break case catch char char16_t
    char32_t class compl const const_cast constexpr continue decltype default delete do
    double dynamic_cast else enum explicit export extern false float for friend goto if
    inline int long mutable namespace new noexcept not not_eq nullptr operator or or_eq
    private protected public register reinterpret_cast return short signed sizeof static
    static_assert static_cast struct switch template this thread_local throw true try
    typedef typeid typename union unsigned using virtual void volatile wchar_t while xor
    xor_eq""".split()
)


class ProtocolError(ValueError):
    """Base class of every error raised by this module."""


class ProtocolSpecError(ProtocolError):
    """``protocol.toml`` is inconsistent; the message names the dotted field."""


class EncodeError(ProtocolError):
    """A message could not be encoded (unknown name, missing field, value out of range)."""


class RejectReason(enum.IntEnum):
    """Why a received frame was dropped. Numbers equal ``rt_reject_reason`` in rt_link.h."""

    NONE = 0
    OVERSIZE = 1  # more than max_payload decoded bytes before the 0x00
    TRUNCATED = 2  # the 0x00 arrived inside a COBS block
    SHORT = 3  # payload shorter than type+seq+crc (detail = payload length)
    CRC = 4  # CRC-16 mismatch
    UNKNOWN_TYPE = 5  # type not received in this direction
    BAD_LENGTH = 6  # body length differs from the message's (detail = body length)
    STALE_SEQ = 7  # seq equal to or older than the last accepted one
    NOT_FINITE = 8  # NaN or Inf in a range-checked float (detail = body byte offset)
    RANGE = 9  # value outside its range or enum (detail = body byte offset)
    LOST = 10  # the board's serial driver lost received bytes inside the frame (never from a byte stream)
    IMPLAUSIBLE = 11  # board only: a pose farther from the last accepted one than the robot can move

    @property
    def counter(self) -> str:
        """Name of the :class:`LinkCounters` field this reason increments."""
        if self in (RejectReason.OVERSIZE, RejectReason.TRUNCATED, RejectReason.SHORT,
                    RejectReason.LOST):
            return "framing_errors"
        if self is RejectReason.CRC:
            return "crc_errors"
        if self is RejectReason.NONE:
            raise ValueError("RejectReason.NONE has no counter")
        return "rejected"


class FrameError(ProtocolError):
    """A frame failed one of the receive checks.

    Attributes mirror the board's ``rt_link_reject`` record: ``reason``, ``type_id`` and
    ``seq`` (0 when not yet known, i.e. for framing and CRC errors) and ``detail``.
    """

    def __init__(self, reason: RejectReason, message: str, *, type_id: int = 0, seq: int = 0,
                 detail: int = 0, field: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.type_id = type_id
        self.seq = seq
        self.detail = detail
        self.field = field


@dataclass(frozen=True)
class FieldDef:
    """One field of a message body. ``count`` > 1 for arrays; ``offset`` in the body."""

    name: str
    type: str  # as written, e.g. "f32[4]"
    base: str  # "u8" .. "f32"
    count: int
    unit: str
    doc: str
    offset: int
    index: int  # position in the message's field list
    range: tuple[float, float] | None  # inclusive, float32-rounded for f32
    enum: str | None
    allowed: tuple[int, ...] | None  # enum member values, sorted
    flags: str | None
    default: int | None = None  # integer fields only: the value an encoder uses when it is not given

    @property
    def elem_size(self) -> int:
        return _BASE_TYPES[self.base][1]

    @property
    def size(self) -> int:
        return self.elem_size * self.count

    @property
    def is_array(self) -> bool:
        return self.count > 1

    @property
    def checked(self) -> bool:
        """True when the receiver validates this field (range or enum)."""
        return self.range is not None or self.allowed is not None


@dataclass(frozen=True)
class MessageDef:
    """One message type: its id, direction and fields; ``struct`` packs the body."""

    name: str
    type_id: int
    direction: str
    seq_check: bool
    doc: str
    fields: tuple[FieldDef, ...]
    body_size: int
    struct: struct.Struct = field(repr=False, compare=False)

    @property
    def payload_size(self) -> int:
        return OVERHEAD_LEN + self.body_size

    @property
    def wire_size(self) -> int:
        """Bytes on the line: COBS adds one code byte (payload < 254) plus the 0x00."""
        return self.payload_size + self.payload_size // 254 + 2

    def field_at(self, offset: int) -> tuple[FieldDef, int]:
        """The field (and array element index) covering body byte ``offset``."""
        for f in self.fields:
            if f.offset <= offset < f.offset + f.size:
                return f, (offset - f.offset) // f.elem_size
        raise KeyError(f"{self.name} has no field at body byte {offset}")


@dataclass(frozen=True)
class Protocol:
    """The loaded ``protocol.toml``."""

    version: int
    max_payload: int
    enums: Mapping[str, Mapping[str, int]]
    flags: Mapping[str, Mapping[str, int]]
    messages: tuple[MessageDef, ...]
    sha256: str
    path: str

    def message(self, key: str | int) -> MessageDef:
        """Look a message up by name (``"POSE"``) or type id."""
        for m in self.messages:
            if m.name == key or (isinstance(key, int) and m.type_id == key):
                return m
        raise EncodeError(f"unknown message {key!r}; known: "
                          + ", ".join(m.name for m in self.messages))

    def rx_messages(self, direction: str) -> dict[int, MessageDef]:
        """Messages a receiver in ``direction`` accepts, by type id."""
        if direction not in DIRECTIONS:
            raise ValueError(f"direction: expected one of {DIRECTIONS}, got {direction!r}")
        return {m.type_id: m for m in self.messages if m.direction == direction}


# --------------------------------------------------------------------------- loading

def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _expect(cond: bool, where: str, what: str, got: Any) -> None:
    if not cond:
        raise ProtocolSpecError(f"{where}: expected {what}, got {got!r}")


def _check_keys(table: Mapping[str, Any], where: str, required: set[str], optional: set[str]) -> None:
    missing = required - table.keys()
    if missing:
        raise ProtocolSpecError(f"{where}.{sorted(missing)[0]}: required key missing")
    extra = table.keys() - required - optional
    if extra:
        raise ProtocolSpecError(f"{where}.{sorted(extra)[0]}: unknown key")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _load_members(raw: Any, where: str, kind: str) -> dict[str, dict[str, int]]:
    _expect(isinstance(raw, dict), where, "a table", raw)
    out: dict[str, dict[str, int]] = {}
    for name in sorted(raw):
        members = raw[name]
        w = f"{where}.{name}"
        _expect(_IDENT_RE.match(name) is not None and name == name.lower(), w,
                "a lower-case identifier as the name", name)
        _expect(isinstance(members, dict) and len(members) > 0, w, "a non-empty table", members)
        seen: dict[int, str] = {}
        for mname, value in members.items():
            mw = f"{w}.{mname}"
            _expect(_IDENT_RE.match(mname) is not None and mname == mname.upper(), mw,
                    "an upper-case identifier as the member name", mname)
            _expect(_is_int(value) and 0 <= value <= 0xFFFFFFFF, mw,
                    "an integer in [0, 2^32)", value)
            if kind == "flags":
                _expect(value != 0 and value & (value - 1) == 0, mw, "a single bit", value)
            _expect(value not in seen, mw, f"a value not already used by {seen.get(value)}",
                    value)
            seen[value] = mname
        out[name] = dict(members)
    return out


def _load_field(raw: Any, where: str, index: int, offset: int, direction: str,
                enums: Mapping[str, Mapping[str, int]],
                flags: Mapping[str, Mapping[str, int]]) -> FieldDef:
    _expect(isinstance(raw, dict), where, "a table", raw)
    _check_keys(raw, where, {"name", "type", "unit"}, {"doc", "range", "enum", "flags", "default"})
    name = raw["name"]
    _expect(isinstance(name, str) and _IDENT_RE.match(name) is not None
            and name == name.lower(), f"{where}.name", "a lower-case identifier", name)
    _expect(not keyword.iskeyword(name) and name not in _CXX_KEYWORDS, f"{where}.name",
            "a name that is no Python or C++ keyword", name)
    typ = raw["type"]
    m = _TYPE_RE.match(typ) if isinstance(typ, str) else None
    _expect(m is not None, f"{where}.type", "u8, u16, u32, i16, f32 or an array like f32[4]", typ)
    assert m is not None
    base = m.group(1)
    count = int(m.group(2)) if m.group(2) else 1
    _expect(count <= 64, f"{where}.type", "at most 64 array elements", typ)
    unit = raw["unit"]
    _expect(isinstance(unit, str), f"{where}.unit", "a string (may be empty)", unit)
    doc = raw.get("doc", "")
    _expect(isinstance(doc, str), f"{where}.doc", "a string", doc)
    _, _, tmin, tmax = _BASE_TYPES[base]

    rng: tuple[float, float] | None = None
    if "range" in raw:
        r = raw["range"]
        _expect(isinstance(r, list) and len(r) == 2, f"{where}.range", "[lo, hi]", r)
        if base == "f32":
            _expect(all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and math.isfinite(v) for v in r), f"{where}.range",
                    "two finite numbers", r)
            lo, hi = _f32(float(r[0])), _f32(float(r[1]))
            _expect(math.isfinite(lo) and math.isfinite(hi), f"{where}.range",
                    "bounds inside the float32 range", r)
        else:
            _expect(all(_is_int(v) for v in r), f"{where}.range", "two integers", r)
            lo, hi = r
            _expect(tmin <= lo and hi <= tmax, f"{where}.range",
                    f"bounds inside [{tmin}, {tmax}] of {base}", r)
        _expect(lo < hi, f"{where}.range", "lo < hi", r)
        rng = (lo, hi)
    elif base == "f32" and direction == "host_to_board":
        raise ProtocolSpecError(f"{where}.range: required for f32 fields sent to the board")

    enum_name = raw.get("enum")
    allowed: tuple[int, ...] | None = None
    if enum_name is not None:
        _expect(enum_name in enums, f"{where}.enum", f"one of {sorted(enums)}", enum_name)
        _expect(base != "f32", f"{where}.enum", "an integer field", typ)
        _expect(rng is None, f"{where}.enum", "either enum or range, not both", enum_name)
        allowed = tuple(sorted(enums[enum_name].values()))
        _expect(all(tmin <= v <= tmax for v in allowed), f"{where}.enum",
                f"members that fit {base}", enums[enum_name])
    flags_name = raw.get("flags")
    if flags_name is not None:
        _expect(flags_name in flags, f"{where}.flags", f"one of {sorted(flags)}", flags_name)
        _expect(base in ("u8", "u16", "u32"), f"{where}.flags", "an unsigned field", typ)
        _expect(all(v <= tmax for v in flags[flags_name].values()), f"{where}.flags",
                f"bits that fit {base}", flags[flags_name])
    default = raw.get("default")
    if default is not None:
        _expect(_is_int(default) and base != "f32" and count == 1 and tmin <= default <= tmax,
                f"{where}.default", f"an integer in [{tmin}, {tmax}] of a scalar integer field", default)
    return FieldDef(name=name, type=typ, base=base, count=count, unit=unit, doc=doc,
                    offset=offset, index=index, range=rng, enum=enum_name, allowed=allowed,
                    flags=flags_name, default=default)


def load_protocol(path: str | os.PathLike[str]) -> Protocol:
    """Read and validate a ``protocol.toml``; raise :class:`ProtocolSpecError` naming the field."""
    p = Path(path)
    try:
        data_bytes = p.read_bytes()
    except OSError as exc:
        raise ProtocolSpecError(f"{p}: cannot read protocol description ({exc.strerror})") from exc
    try:
        raw = tomllib.loads(data_bytes.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProtocolSpecError(f"{p}: not valid TOML ({exc})") from exc
    _check_keys(raw, "protocol.toml", {"protocol", "messages"}, {"enums", "flags"})
    head = raw["protocol"]
    _expect(isinstance(head, dict), "protocol", "a table", head)
    _check_keys(head, "protocol", {"version", "max_payload"}, set())
    version, max_payload = head["version"], head["max_payload"]
    _expect(_is_int(version) and 1 <= version <= 255, "protocol.version",
            "an integer in [1, 255]", version)
    _expect(_is_int(max_payload) and OVERHEAD_LEN <= max_payload <= 253,
            "protocol.max_payload", f"an integer in [{OVERHEAD_LEN}, 253]", max_payload)
    enums = _load_members(raw.get("enums", {}), "enums", "enum")
    flags = _load_members(raw.get("flags", {}), "flags", "flags")

    msgs_raw = raw["messages"]
    _expect(isinstance(msgs_raw, list) and len(msgs_raw) > 0, "messages",
            "a non-empty array of tables", msgs_raw)
    messages: list[MessageDef] = []
    names: set[str] = set()
    ids: dict[int, str] = {}
    for i, m in enumerate(msgs_raw):
        w = f"messages[{i}]"
        _expect(isinstance(m, dict), w, "a table", m)
        _check_keys(m, w, {"name", "id", "direction", "seq_check", "fields"}, {"doc"})
        name = m["name"]
        _expect(isinstance(name, str) and _IDENT_RE.match(name) is not None
                and name == name.upper(), f"{w}.name", "an upper-case identifier", name)
        _expect(name not in names, f"{w}.name", "a name not used before", name)
        names.add(name)
        w = f"messages[{i}] ({name})"
        type_id = m["id"]
        _expect(_is_int(type_id) and 0 <= type_id <= 255, f"{w}.id", "an integer in [0, 255]",
                type_id)
        _expect(type_id not in ids, f"{w}.id", f"an id not used by {ids.get(type_id)}", type_id)
        ids[type_id] = name
        direction = m["direction"]
        _expect(direction in DIRECTIONS, f"{w}.direction", f"one of {DIRECTIONS}", direction)
        seq_check = m["seq_check"]
        _expect(isinstance(seq_check, bool), f"{w}.seq_check", "true or false", seq_check)
        doc = m.get("doc", "")
        _expect(isinstance(doc, str), f"{w}.doc", "a string", doc)
        fields_raw = m["fields"]
        _expect(isinstance(fields_raw, list) and len(fields_raw) > 0, f"{w}.fields",
                "a non-empty array of tables", fields_raw)
        fields: list[FieldDef] = []
        offset = 0
        for j, fr in enumerate(fields_raw):
            fd = _load_field(fr, f"{w}.fields[{j}]", j, offset, direction, enums, flags)
            _expect(all(fd.name != g.name for g in fields), f"{w}.fields[{j}].name",
                    "a name not used before in this message", fd.name)
            fields.append(fd)
            offset += fd.size
        _expect(offset + OVERHEAD_LEN <= max_payload, f"{w}.fields",
                f"a body of at most {max_payload - OVERHEAD_LEN} bytes (max_payload)", offset)
        fmt = "<" + "".join(f"{f.count if f.count > 1 else ''}{_BASE_TYPES[f.base][0]}"
                            for f in fields)
        st = struct.Struct(fmt)
        assert st.size == offset
        messages.append(MessageDef(name=name, type_id=type_id, direction=direction,
                                   seq_check=seq_check, doc=doc, fields=tuple(fields),
                                   body_size=offset, struct=st))
    return Protocol(version=version, max_payload=max_payload, enums=enums, flags=flags,
                    messages=tuple(messages), sha256=hashlib.sha256(data_bytes).hexdigest(),
                    path=str(p))


def default_protocol_path() -> Path:
    """``$ARSSMC_PROTOCOL_TOML``, else the package's ``protocol.toml`` (the runtime's,
    ``firmware/protocol.toml`` in a checkout: :func:`arssmc.core.resources.protocol_toml`)."""
    env = os.environ.get("ARSSMC_PROTOCOL_TOML")
    if env:
        return Path(env)
    from .resources import protocol_toml

    return protocol_toml()


PROTOCOL: Protocol = load_protocol(default_protocol_path())
"""The protocol this package speaks, loaded at import."""


# --------------------------------------------------------------------------- codec

def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xor-out)."""
    return binascii.crc_hqx(data, 0xFFFF)


def seq_newer(seq: int, last: int) -> bool:
    """True when u16 ``seq`` is newer than ``last``: (seq - last) mod 2^16 in [1, 32768)."""
    return 0 < ((seq - last) & 0xFFFF) < SEQ_WINDOW


def build_payload(type_id: int, seq: int, body: bytes) -> bytes:
    """type | seq | body | crc, the bytes that get COBS-encoded."""
    head = struct.pack("<BH", type_id & 0xFF, seq & 0xFFFF) + bytes(body)
    return head + struct.pack("<H", crc16(head))


def cobs_frame(payload: bytes) -> bytes:
    """COBS-encode ``payload`` and append the 0x00 delimiter."""
    return cobs.encode(payload) + b"\x00"


def _flatten(msg: MessageDef, fields: Mapping[str, Any]) -> list[Any]:
    unknown = set(fields) - {f.name for f in msg.fields}
    if unknown:
        raise EncodeError(f"{msg.name}.{sorted(unknown)[0]}: not a field of {msg.name}")
    values: list[Any] = []
    for f in msg.fields:
        if f.name not in fields and f.default is None:
            raise EncodeError(f"{msg.name}.{f.name}: missing")
        v = fields.get(f.name, f.default)
        if f.is_array:
            if isinstance(v, (str, bytes, bytearray)) and f.base != "u8":
                raise EncodeError(f"{msg.name}.{f.name}: expected {f.count} numbers, got {v!r}")
            try:
                items = list(v)
            except TypeError:
                raise EncodeError(f"{msg.name}.{f.name}: expected {f.count} values, "
                                  f"got {v!r}") from None
            if len(items) != f.count:
                raise EncodeError(f"{msg.name}.{f.name}: expected {f.count} values, "
                                  f"got {len(items)}")
        else:
            items = [v]
        for k, item in enumerate(items):
            where = f"{msg.name}.{f.name}" + (f"[{k}]" if f.is_array else "")
            if f.base == "f32":
                if not isinstance(item, (int, float)) or isinstance(item, bool):
                    raise EncodeError(f"{where}: expected a number, got {item!r}")
                item = float(item)
                if math.isfinite(item) and abs(item) > 3.4028234663852886e38:
                    raise EncodeError(f"{where}: {item!r} does not fit a float32")
            else:
                _, _, lo, hi = _BASE_TYPES[f.base]
                if not _is_int(item) or not lo <= item <= hi:
                    raise EncodeError(f"{where}: expected an integer in [{lo}, {hi}] ({f.base}), "
                                      f"got {item!r}")
            values.append(item)
    return values


def encode_body(name: str, fields: Mapping[str, Any], *, validate: bool = True,
                protocol: Protocol | None = None) -> bytes:
    """Pack a message body. Arrays are sequences of ``count`` values.

    With ``validate`` (the default) a value the receiver would reject (out of its range or
    enum, NaN/Inf in a ranged float) raises :class:`EncodeError` naming the field; pass
    ``validate=False`` to build such frames on purpose (tests, fuzzing).
    """
    msg = (protocol or PROTOCOL).message(name)
    body = msg.struct.pack(*_flatten(msg, fields))
    if validate:
        try:
            check_body(msg, body)
        except FrameError as exc:
            raise EncodeError(str(exc)) from None
    return body


def encode_frame(name: str, seq: int, fields: Mapping[str, Any], *, validate: bool = True,
                 protocol: Protocol | None = None) -> bytes:
    """A complete frame on the wire: COBS(type|seq|body|crc) 0x00."""
    msg = (protocol or PROTOCOL).message(name)
    body = encode_body(name, fields, validate=validate, protocol=protocol)
    return cobs_frame(build_payload(msg.type_id, seq, body))


def decode_body(msg: MessageDef, body: bytes) -> dict[str, Any]:
    """Unpack a body of exactly ``msg.body_size`` bytes; arrays come back as tuples."""
    if len(body) != msg.body_size:
        raise FrameError(RejectReason.BAD_LENGTH,
                         f"{msg.name}: body is {len(body)} bytes, expected {msg.body_size}",
                         type_id=msg.type_id, detail=len(body) & 0xFF)
    flat = msg.struct.unpack(body)
    out: dict[str, Any] = {}
    i = 0
    for f in msg.fields:
        if f.is_array:
            out[f.name] = tuple(flat[i:i + f.count])
        else:
            out[f.name] = flat[i]
        i += f.count
    return out


def check_body(msg: MessageDef, body: bytes, *, seq: int = 0) -> None:
    """Apply the declared field checks, in field and element order, as the board does.

    Raises :class:`FrameError` (``NOT_FINITE`` or ``RANGE``, ``detail`` = body byte offset).
    """
    for f in msg.fields:
        if not f.checked:
            continue
        code = _BASE_TYPES[f.base][0]
        for k in range(f.count):
            off = f.offset + k * f.elem_size
            (v,) = struct.unpack_from("<" + code, body, off)
            where = f"{msg.name} field {f.name}" + (f"[{k}]" if f.is_array else "")
            where += f" (body byte {off})"
            if f.base == "f32":
                lo, hi = f.range  # type: ignore[misc]
                if not math.isfinite(v):
                    raise FrameError(RejectReason.NOT_FINITE, f"{where}: {v!r} is not finite",
                                     type_id=msg.type_id, seq=seq, detail=off, field=f.name)
                if not lo <= v <= hi:
                    raise FrameError(RejectReason.RANGE,
                                     f"{where}: {v!r} outside [{lo!r}, {hi!r}] {f.unit}".rstrip(),
                                     type_id=msg.type_id, seq=seq, detail=off, field=f.name)
            elif f.allowed is not None:
                if v not in f.allowed:
                    raise FrameError(RejectReason.RANGE,
                                     f"{where}: {v} is not a member of enum {f.enum} "
                                     f"{list(f.allowed)}",
                                     type_id=msg.type_id, seq=seq, detail=off, field=f.name)
            else:
                lo, hi = f.range  # type: ignore[misc]
                if not lo <= v <= hi:
                    raise FrameError(RejectReason.RANGE, f"{where}: {v} outside [{lo}, {hi}]",
                                     type_id=msg.type_id, seq=seq, detail=off, field=f.name)


@dataclass(frozen=True)
class Frame:
    """A frame that passed every check."""

    name: str
    type_id: int
    seq: int
    fields: dict[str, Any]
    payload: bytes  # type|seq|body|crc as received


def decode_payload(payload: bytes, *, direction: str | None = None,
                   protocol: Protocol | None = None) -> Frame:
    """Check and decode one COBS-decoded payload (no seq freshness: see LinkReceiver).

    ``direction`` limits the accepted types to those sent that way (as a receiver would);
    ``None`` accepts every message of the protocol.
    """
    proto = protocol or PROTOCOL
    n = len(payload)
    if n > proto.max_payload:
        raise FrameError(RejectReason.OVERSIZE,
                         f"frame payload is {n} bytes, more than max_payload {proto.max_payload}")
    if n < OVERHEAD_LEN:
        raise FrameError(RejectReason.SHORT,
                         f"frame payload is {n} bytes, shorter than type+seq+crc "
                         f"({OVERHEAD_LEN})", detail=n)
    want = crc16(payload[:-CRC_LEN])
    (got,) = struct.unpack_from("<H", payload, n - CRC_LEN)
    if want != got:
        raise FrameError(RejectReason.CRC,
                         f"frame CRC mismatch: payload bytes {n - 2}..{n - 1} say 0x{got:04X}, "
                         f"computed 0x{want:04X}")
    type_id, seq = struct.unpack_from("<BH", payload, 0)
    table = ({m.type_id: m for m in proto.messages} if direction is None
             else proto.rx_messages(direction))
    msg = table.get(type_id)
    if msg is None:
        where = "" if direction is None else f" for direction {direction}"
        raise FrameError(RejectReason.UNKNOWN_TYPE,
                         f"frame type 0x{type_id:02X} (byte 0) is not a known message{where}",
                         type_id=type_id, seq=seq)
    body = payload[HEADER_LEN:-CRC_LEN]
    if len(body) != msg.body_size:
        raise FrameError(RejectReason.BAD_LENGTH,
                         f"{msg.name} seq {seq}: body is {len(body)} bytes, expected "
                         f"{msg.body_size}", type_id=type_id, seq=seq, detail=len(body))
    check_body(msg, body, seq=seq)
    return Frame(name=msg.name, type_id=type_id, seq=seq, fields=decode_body(msg, body),
                 payload=bytes(payload))


def decode_frame(frame: bytes, *, direction: str | None = None,
                 protocol: Protocol | None = None) -> Frame:
    """Decode one COBS frame (with or without its trailing 0x00); stateless."""
    proto = protocol or PROTOCOL
    data = bytes(frame)
    if data.endswith(b"\x00"):
        data = data[:-1]
    if len(data) > proto.max_payload + 1:
        raise FrameError(RejectReason.OVERSIZE,
                         f"COBS frame is {len(data)} bytes, more than max_payload "
                         f"{proto.max_payload} + 1")
    try:
        payload = cobs.decode(data)
    except cobs.DecodeError as exc:
        raise FrameError(RejectReason.TRUNCATED, f"COBS frame truncated or corrupt ({exc})") \
            from None
    return decode_payload(payload, direction=direction, protocol=proto)


def decode_flags(flags_name: str, value: int, *, protocol: Protocol | None = None) -> tuple[str, ...]:
    """Names of the bits set in ``value`` for the flag set ``flags_name`` (e.g. "status")."""
    members = (protocol or PROTOCOL).flags[flags_name]
    return tuple(name for name, bit in sorted(members.items(), key=lambda kv: kv[1])
                 if value & bit)


# --------------------------------------------------------------------------- streaming

@dataclass
class LinkCounters:
    """Receive counters; the board's are u16 and wrap, these do not."""

    crc_errors: int = 0
    framing_errors: int = 0
    rejected: int = 0
    accepted: int = 0

    def as_u16(self) -> dict[str, int]:
        """The counters as the board reports them (modulo 2^16)."""
        return {k: v & 0xFFFF for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Reject:
    """One dropped frame: the n-th frame of the stream (0-based) and why."""

    frame_index: int
    stream_offset: int  # byte offset of the frame's first byte in everything fed so far
    reason: RejectReason
    type_id: int
    seq: int
    detail: int
    message: str


class LinkReceiver:
    """Streaming receiver with the board's rules (the model of ``rt_link``).

    ``direction`` is the direction of the frames it receives: ``"host_to_board"`` makes it
    behave like the board, ``"board_to_host"`` is the host's receiver. Bytes may be fed in
    any chunks; frames end at 0x00; empty frames (repeated 0x00) are ignored.

    ``keep_rejects`` bounds the :attr:`rejects` list (``None``: keep all). ``lost`` counts
    gaps in the accepted seq numbers (informative only: frames the peer sent that never
    arrived intact).
    """

    def __init__(self, direction: str = "board_to_host", *, protocol: Protocol | None = None,
                 keep_rejects: int | None = 1000) -> None:
        self.protocol = protocol or PROTOCOL
        self.direction = direction
        self._table = self.protocol.rx_messages(direction)
        self.counters = LinkCounters()
        self.rejects: list[Reject] = []
        self.keep_rejects = keep_rejects
        self.last_seq: int | None = None  # of the last accepted seq_check message
        self.last_rx_seq: int | None = None  # of any accepted message
        self.lost = 0
        self.frames_seen = 0
        self._buf = bytearray()
        self._buf_start = 0
        self._offset = 0

    def reset_seq(self) -> None:
        """Forget the seq history (the board does this on START and RESET_STATE)."""
        self.last_seq = None

    def feed(self, data: bytes) -> list[Frame]:
        """Feed received bytes; return the frames accepted, in order."""
        out: list[Frame] = []
        start = 0
        for pos in _zero_positions(data):
            chunk = data[start:pos]
            if self._buf:
                self._buf += chunk
                chunk = bytes(self._buf)
                self._buf.clear()
                chunk_start = self._buf_start
            else:
                chunk_start = self._offset + start
            if chunk:
                frame = self._handle(chunk, chunk_start)
                if frame is not None:
                    out.append(frame)
            start = pos + 1
        if start < len(data):
            if not self._buf:
                self._buf_start = self._offset + start
            self._buf += data[start:]
            # keep the buffer bounded like the board's decoder: an oversize frame is
            # decided already; only its length matters.
            if len(self._buf) > self.protocol.max_payload + 2:
                del self._buf[self.protocol.max_payload + 2:]
        self._offset += len(data)
        return out

    def _reject(self, exc: FrameError, start: int) -> None:
        setattr(self.counters, exc.reason.counter, getattr(self.counters, exc.reason.counter) + 1)
        if self.keep_rejects is None or len(self.rejects) < self.keep_rejects:
            self.rejects.append(Reject(frame_index=self.frames_seen, stream_offset=start,
                                       reason=exc.reason, type_id=exc.type_id, seq=exc.seq,
                                       detail=exc.detail,
                                       message=f"frame {self.frames_seen} at stream byte "
                                               f"{start}: {exc}"))

    def _handle(self, chunk: bytes, start: int) -> Frame | None:
        try:
            frame = decode_frame(chunk, direction=self.direction, protocol=self.protocol)
            msg = self._table[frame.type_id]
            if msg.seq_check and self.last_seq is not None and not seq_newer(frame.seq,
                                                                             self.last_seq):
                raise FrameError(RejectReason.STALE_SEQ,
                                 f"{msg.name} seq {frame.seq} is not newer than the last "
                                 f"accepted seq {self.last_seq}", type_id=frame.type_id,
                                 seq=frame.seq)
        except FrameError as exc:
            self._reject(exc, start)
            self.frames_seen += 1
            return None
        self.frames_seen += 1
        if msg.seq_check:
            self.last_seq = frame.seq
        if self.last_rx_seq is not None:
            self.lost += (frame.seq - self.last_rx_seq - 1) & 0xFFFF
        self.last_rx_seq = frame.seq
        self.counters.accepted += 1
        return frame


def _zero_positions(data: bytes) -> Iterable[int]:
    pos = data.find(0)
    while pos != -1:
        yield pos
        pos = data.find(0, pos + 1)


class FrameEncoder:
    """Numbers outgoing frames: seq starts at ``start_seq`` and wraps at 2^16."""

    def __init__(self, start_seq: int = 0, *, protocol: Protocol | None = None) -> None:
        self.seq = start_seq & 0xFFFF
        self.protocol = protocol or PROTOCOL

    def encode(self, name: str, fields: Mapping[str, Any]) -> bytes:
        """Encode (validated) with the next seq number."""
        frame = encode_frame(name, self.seq, fields, protocol=self.protocol)
        self.seq = (self.seq + 1) & 0xFFFF
        return frame
