"""C literals for generated code: exact float32 constants, integers, byte lists.

Every number the firmware uses is computed in Python (float64) and rounded *once* to
float32 here, the way the float32 reference controllers round their constants. The text is
the shortest decimal that reads back as the same float32 (numpy's ``unique`` formatting),
with an ``f`` suffix so the C++ compiler never sees a double: ``0.3f``, ``2000.0f``,
``1.25e-07f``. Infinite caps become ``CTL_INF`` (defined in the generated config.h).
"""

from __future__ import annotations

import math

import numpy as np

INF_LITERAL = "CTL_INF"


def f32(x: float) -> float:
    """``x`` rounded to float32, as a Python float (exact)."""
    return float(np.float32(x))


def c_float(x: float) -> str:
    """The C float literal of ``x`` rounded to float32 (``inf`` -> ``CTL_INF``)."""
    v = np.float32(x)
    if np.isinf(v):
        return INF_LITERAL if v > 0 else f"(-{INF_LITERAL})"
    if not np.isfinite(v):
        raise ValueError(f"cannot emit a non-finite constant: {x!r}")
    a = abs(float(v))
    if a == 0.0 or 1e-4 <= a < 1e7:
        text = np.format_float_positional(v, unique=True, trim="0")
    else:
        text = np.format_float_scientific(v, unique=True, trim="0")
    if np.float32(float(text)) != v:  # pragma: no cover - numpy guarantees the round trip
        raise AssertionError(f"float literal {text} does not round-trip to {v!r}")
    return f"({text}f)" if text.startswith("-") else text + "f"


def f32_bits(x: float) -> int:
    """The IEEE binary32 bit pattern of ``x`` rounded to float32."""
    return int(np.array(np.float32(x), dtype=np.float32).view(np.uint32))


def c_hex32(n: int) -> str:
    """A 32-bit unsigned C literal in hex: ``0x3f490fdbul``."""
    if not 0 <= n < 2 ** 32:
        raise ValueError(f"expected a 32-bit unsigned value, got {n}")
    return f"0x{n:08x}ul"


def parse_c_float(text: str) -> float:
    """Inverse of :func:`c_float` (for tests and readers of config.h)."""
    t = text.strip()
    if t == INF_LITERAL:
        return math.inf
    if t == f"(-{INF_LITERAL})":
        return -math.inf
    if t.startswith("(") and t.endswith(")"):
        t = t[1:-1]
    if not t.endswith("f"):
        raise ValueError(f"not a float literal: {text!r}")
    return float(np.float32(float(t[:-1])))


def c_uint(n: int) -> str:
    if n < 0:
        raise ValueError(f"expected an unsigned value, got {n}")
    return f"{n}u"


def c_ulong(n: int) -> str:
    if n < 0:
        raise ValueError(f"expected an unsigned value, got {n}")
    return f"{n}ul"


def c_float_list(values) -> str:
    return "{ " + ", ".join(c_float(v) for v in values) + " }"


def c_byte_list(data: bytes) -> str:
    return "{ " + ", ".join(f"0x{b:02x}u" for b in data) + " }"


def c_string_body(text: str) -> str:
    """``text`` for use between double quotes in C: ASCII only, quotes and backslashes escaped."""
    out = []
    for ch in text:
        if ch in ('"', "\\", "?"):  # "?" escaped too: no trigraphs
            out.append("\\" + ch)
        elif " " <= ch <= "~":
            out.append(ch)
        else:
            out.append("\\?")
    return "".join(out)


def comment_safe(text: str) -> str:
    """One line of text that cannot end a C comment or break an ini/markdown comment."""
    text = text.replace("*/", "* /").replace("-->", "- ->")
    while "??" in text:  # no trigraphs (-Wtrigraphs warns inside comments too)
        text = text.replace("??", "? ?")
    return " ".join(text.split())
