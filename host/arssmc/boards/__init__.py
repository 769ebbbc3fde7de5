"""Boards the host talks to: emulated (simavr), native (host build) and serial (real)."""
