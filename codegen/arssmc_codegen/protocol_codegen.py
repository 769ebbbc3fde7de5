"""protocol.toml -> ``protocol_messages.h``, the generated C++ side of the serial protocol.

Pipeline: :func:`arssmc.core.protocol.load_protocol` (parse + validate, raises
``ProtocolSpecError`` naming the field) -> :func:`build_protocol_model` (every literal,
macro name, offset and check condition computed here) -> :func:`render_protocol_header`
(the jinja2 template only substitutes) -> :func:`write_protocol_header`.

The output is a pure function of the protocol file's bytes and the generator version:
no timestamps, sorted enum/flag iteration, messages in file order.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any

import jinja2

from arssmc.core.protocol import DIRECTIONS, FieldDef, MessageDef, Protocol, load_protocol

from . import __version__

__all__ = [
    "HEADER_NAME",
    "RT_VERSION",
    "TEMPLATE_NAME",
    "build_protocol_model",
    "render_protocol_header",
    "write_protocol_header",
]

TEMPLATE_NAME = "protocol_messages.h.j2"
HEADER_NAME = "protocol_messages.h"
RT_VERSION = 1
"""The ``ARSSMC_RT_VERSION`` the generated header is written against (the version lock)."""

_CTYPES = {"u8": "uint8_t", "u16": "uint16_t", "u32": "uint32_t", "i16": "int16_t",
           "f32": "float"}
_LIMITS = {"u8": (0, 0xFF), "u16": (0, 0xFFFF), "u32": (0, 0xFFFFFFFF),
           "i16": (-0x8000, 0x7FFF)}


def _c_float(value: float) -> str:
    """A C float literal that parses back to exactly ``value`` (already float32-rounded)."""
    text = repr(float(value))
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


def f32_order_key(value: float, *, lower: bool) -> int:
    """The unsigned 32-bit key of a binary32 value that orders finite floats like ``<``.

    Positive: bits | 0x80000000; negative: ~bits. A zero bound takes the key of -0.0 as a
    lower bound and of +0.0 as an upper one, so that both zeros pass as they do with the
    float comparison ``lo <= v <= hi``. The board's rt_check_f32_key compares these keys,
    with no float arithmetic (rt_link.h).
    """
    if value == 0.0:
        value = -0.0 if lower else 0.0
    bits = struct.unpack("<I", struct.pack("<f", value))[0]
    return (~bits & 0xFFFFFFFF) if bits & 0x80000000 else bits | 0x80000000


def _c_int(value: int, base: str) -> str:
    return str(value) if base.startswith("i") else f"{value}u"


def _comment(text: str) -> str:
    return " ".join(text.replace("*/", "* /").split())


def _segments(values: tuple[int, ...]) -> list[tuple[int, int]]:
    segs: list[tuple[int, int]] = []
    for v in values:
        if segs and v == segs[-1][1] + 1:
            segs[-1] = (segs[-1][0], v)
        else:
            segs.append((v, v))
    return segs


def _int_reject_cond(f: FieldDef) -> str | None:
    """C condition on ``v`` that is true for a value the receiver must reject.

    Bounds equal to the type's limits are left out (they would be always-true
    comparisons, which -Wextra flags); ``None`` when nothing can be rejected.
    """
    tmin, tmax = _LIMITS[f.base]
    if f.allowed is not None:
        segs = _segments(f.allowed)
    else:
        lo, hi = f.range  # type: ignore[misc]
        segs = [(int(lo), int(hi))]
    terms = []
    for lo, hi in segs:
        if lo == hi:
            terms.append(f"v == {_c_int(lo, f.base)}")
            continue
        parts = []
        if lo > tmin:
            parts.append(f"v >= {_c_int(lo, f.base)}")
        if hi < tmax:
            parts.append(f"v <= {_c_int(hi, f.base)}")
        if not parts:
            return None  # the whole type range is accepted
        terms.append(" && ".join(parts))
    if len(terms) == 1:
        return f"!({terms[0]})"
    return "!(" + " || ".join(f"({t})" for t in terms) + ")"


def _checks(msg: MessageDef) -> list[dict[str, Any]]:
    checks: list[dict[str, Any]] = []
    for f in msg.fields:
        if not f.checked:
            continue
        for k in range(f.count):
            name = f.name + (f"[{k}]" if f.is_array else "")
            offset = f.offset + k * f.elem_size
            if f.base == "f32":
                lo, hi = f.range  # type: ignore[misc]
                checks.append({"kind": "f32", "offset": offset, "lo": _c_float(lo),
                               "hi": _c_float(hi),
                               "lo_key": f"0x{f32_order_key(lo, lower=True):08X}UL",
                               "hi_key": f"0x{f32_order_key(hi, lower=False):08X}UL",
                               "label": _comment(f"{name} in [{lo!r}, {hi!r}] {f.unit}")})
                continue
            cond = _int_reject_cond(f)
            if cond is None:
                continue
            what = (f"member of enum {f.enum}" if f.allowed is not None
                    else f"in [{f.range[0]}, {f.range[1]}]")  # type: ignore[index]
            checks.append({"kind": "int", "offset": offset, "ctype": _CTYPES[f.base],
                           "reject_cond": cond, "label": _comment(f"{name} {what}")})
    return checks


def _field_model(msg: MessageDef, f: FieldDef) -> dict[str, Any]:
    up = f"ARSSMC_{msg.name}_"
    note = f"{f.type}" + (f", {f.unit}" if f.unit else "") + (f": {f.doc}" if f.doc else "")
    if f.enum:
        note += f" (enum {f.enum})"
    if f.flags:
        note += f" (flags {f.flags})"
    return {
        "name": f.name,
        "ctype": _CTYPES[f.base],
        "array_suffix": f"[{f.count}]" if f.is_array else "",
        "offset": f.offset,
        "offset_macro": f"{up}OFF_{f.name.upper()}",
        "index": f.index,
        "index_macro": f"{up}FIELD_{f.name.upper()}",
        "size": f.size,
        "src_expr": f"m->{f.name}" if f.is_array else f"&m->{f.name}",
        "comment": _comment(note),
    }


def build_protocol_model(protocol: Protocol) -> dict[str, Any]:
    """Everything the template substitutes, computed from a loaded protocol."""
    messages = []
    for msg in protocol.messages:
        checks = _checks(msg)
        fn_prefix = f"arssmc_{msg.name.lower()}"
        messages.append({
            "name": msg.name,
            "doc": _comment(msg.doc),
            "type_id": f"0x{msg.type_id:02X}",
            "direction": msg.direction.replace("_", " "),
            "seq_check": msg.seq_check,
            "macro": f"ARSSMC_MSG_{msg.name}",
            "macro_prefix": f"ARSSMC_{msg.name}",
            "fn_prefix": fn_prefix,
            "struct_name": f"arssmc_{msg.name.lower()}_t",
            "body_len": msg.body_size,
            "payload_len": msg.payload_size,
            "wire_len": msg.wire_size,
            "fields": [_field_model(msg, f) for f in msg.fields],
            "checks": checks,
            "has_f32_checks": any(c["kind"] == "f32" for c in checks),
            "rx_flags": "RT_MSG_SEQ_CHECK" if msg.seq_check else "0u",
            "rx_check": f"{fn_prefix}_check" if checks else "0",
        })
    by_name = {m["name"]: m for m in messages}
    rx_tables = []
    for direction in DIRECTIONS:
        entries = []
        for msg in protocol.messages:
            if msg.direction != direction:
                continue
            entries.append(f"{by_name[msg.name]['macro_prefix']}_RX_DESC")
        rx_tables.append({"direction": direction.replace("_", " "),
                          "fn_name": f"arssmc_rx_table_{direction}", "entries": entries})
    enums = [{"name": name,
              "members": [{"macro": f"ARSSMC_{name.upper()}_{member}", "value": value}
                          for member, value in sorted(members.items(), key=lambda kv: kv[1])]}
             for name, members in sorted(protocol.enums.items())]
    flags = [{"name": name,
              "members": [{"macro": f"ARSSMC_{name.upper()}_{member}",
                           "value": f"0x{value:02X}"}
                          for member, value in sorted(members.items(), key=lambda kv: kv[1])]}
             for name, members in sorted(protocol.flags.items())]
    return {
        "generator_version": __version__,
        "protocol_sha256": protocol.sha256,
        "template_name": TEMPLATE_NAME,
        "protocol_version": protocol.version,
        "max_payload": protocol.max_payload,
        "rt_version": RT_VERSION,
        "enums": enums,
        "flags": flags,
        "messages": messages,
        "rx_tables": rx_tables,
    }


def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).resolve().parent / "templates")),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )


def render_protocol_header(protocol_toml_path: str | os.PathLike[str]) -> str:
    """Render ``protocol_messages.h`` for the protocol file at ``protocol_toml_path``."""
    model = build_protocol_model(load_protocol(protocol_toml_path))
    return _environment().get_template(TEMPLATE_NAME).render(**model)


def write_protocol_header(protocol_toml_path: str | os.PathLike[str],
                          out_dir: str | os.PathLike[str]) -> Path:
    """Render and write ``out_dir/protocol_messages.h`` (bytes identical for equal input)."""
    out = Path(out_dir) / HEADER_NAME
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(render_protocol_header(protocol_toml_path).encode("utf-8"))
    return out
