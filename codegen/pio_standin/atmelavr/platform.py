"""Offline stand-in for PlatformIO's ``atmelavr`` dev-platform (arssmc).

The real platform pulls ``toolchain-atmelavr``, ``framework-arduino-avr`` and
``tool-avrdude`` from the PlatformIO registry. This stand-in declares no
packages at all: the builder (``builder/main.py``) drives the system
``avr-gcc``/``avrdude`` and Debian's Arduino core, so nothing is downloaded.
"""

from platformio.public import PlatformBase


class AtmelavrPlatform(PlatformBase):
    """Dev-platform class; PlatformIO looks it up by the name ``AtmelavrPlatform``."""

    def is_embedded(self):
        # The base class decides "embedded" from an uploader package, which the
        # stand-in does not have; the target is still a microcontroller.
        return True
