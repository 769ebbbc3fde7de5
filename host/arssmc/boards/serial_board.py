"""A real board on a serial port (any pyserial URL: /dev/ttyACM0, loop://, socket://...).

Opening a Mega's USB serial port pulses DTR, which resets the ATmega2560; the firmware then
sends its HELLO frame, which the rig waits for. Runs in real time.
"""

from __future__ import annotations

import serial

from ..errors import BoardError
from .base import Board, SerialTransport, Transport, WallClockPacer


class SerialBoard(Board):
    kind = "serial"
    lockstep = False

    def __init__(self, port: str, baud: int):
        if not port:
            raise BoardError("serial board: --port is required (a device such as /dev/ttyACM0 "
                             "or a pyserial URL)")
        self.port_name = port
        self.baud = baud
        self._port = None
        self._pacer = WallClockPacer()

    def open(self) -> Transport:
        try:
            self._port = serial.serial_for_url(self.port_name, baudrate=self.baud, timeout=0)
        except (serial.SerialException, ValueError) as exc:
            raise BoardError(f"serial board: cannot open --port {self.port_name}: {exc}") from exc
        return SerialTransport(self._port)

    def advance(self, seconds: float) -> None:
        self._pacer.advance(seconds)
        return None

    def close(self) -> None:
        if self._port is not None:
            self._port.close()
            self._port = None
