"""The serial link's budget: wire bytes per control period each way against the line rate.

Frame sizes come from firmware/protocol.toml (COBS + delimiter). A real 8N1 UART spends 10
bits a byte, simavr's USART 11; a direction is within budget when it carries its bytes within
one period (:data:`LINK_BUDGET`). COMMAND frames (START/STOP) are sent once per run and left
out. Also: how many TELEMETRY frames a run may end with still on the board's UART.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

UART_BITS_REAL = 10  # 8N1 on a real UART: start + 8 data + stop
UART_BITS_SIMAVR = 11  # simavr's USART counts 11 bit times per 8N1 frame
LINK_BUDGET = 1.0  # a direction must carry its bytes within one period


def wire_sizes() -> dict[str, int]:
    """Bytes on the wire of every message (COBS + delimiter), from firmware/protocol.toml."""
    from ..core.protocol import default_protocol_path, load_protocol

    proto = load_protocol(default_protocol_path())
    return {m.name: m.wire_size for m in proto.messages}


def link_direction(rate_hz: float, baud: int, bytes_per_period: float) -> dict[str, Any]:
    """Load of one direction of the serial line: bytes/period against the real and simavr rates."""
    out: dict[str, Any] = {"bytes_per_period": bytes_per_period,
                           "bytes_per_s": bytes_per_period * rate_hz}
    for label, bits in (("real", UART_BITS_REAL), ("simavr", UART_BITS_SIMAVR)):
        line_bps = baud / bits
        util = bytes_per_period * rate_hz / line_bps
        out[label] = {"bits_per_byte": bits, "line_bytes_per_s": line_bps, "utilisation": util,
                      "transfer_ms": 1e3 * bytes_per_period / line_bps,
                      "max_rate_hz": line_bps / bytes_per_period if bytes_per_period else math.inf,
                      "ok": util <= LINK_BUDGET}
    return out


def serial_budget(rate_hz: float, baud: int, diag_every: int = 0,
                  sizes: Mapping[str, int] | None = None, pose_message: str = "POSE") -> dict[str, Any]:
    """Bytes per period each way (``pose_message`` up, POSE or POSE_ONLY as the rig sends for
    the spec's feedback; TELEMETRY + DIAG/N down) against the line rate.

    COMMAND frames (START/STOP) are sent once per run and left out.
    """
    sizes = dict(sizes or wire_sizes())
    up = float(sizes[pose_message])
    down = float(sizes["TELEMETRY"]) + (sizes["DIAG"] / diag_every if diag_every else 0.0)
    doc = {"baud": baud, "rate_hz": rate_hz,
           "frames": {"host_to_board": {pose_message: sizes[pose_message]},
                      "board_to_host": {"TELEMETRY": sizes["TELEMETRY"],
                                        **({"DIAG": sizes["DIAG"], "diag_every": diag_every}
                                           if diag_every else {})}},
           "host_to_board": link_direction(rate_hz, baud, up),
           "board_to_host": link_direction(rate_hz, baud, down)}
    for label in ("real", "simavr"):
        doc[f"max_rate_hz_{label}"] = min(doc["host_to_board"][label]["max_rate_hz"],
                                          doc["board_to_host"][label]["max_rate_hz"])
    return doc


def frames_in_flight(frames: Mapping[str, int]) -> int:
    """TELEMETRY frames a run may end with still on the board's UART, its steps already
    counted: the last step's own, plus, with DIAG frames on, the ones queued behind a DIAG
    (a DIAG delays the TELEMETRY after it by its length; ``frames`` as in serial_budget)."""
    diag = frames.get("DIAG", 0) if frames.get("diag_every") else 0
    return 1 + math.ceil(diag / frames["TELEMETRY"])
