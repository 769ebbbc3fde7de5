"""Offline stand-in for PlatformIO's ``native`` dev-platform (arssmc).

Like the registry platform it needs no packages: ``builder/main.py`` uses the
host's gcc/g++ found on PATH.
"""

from platformio.public import PlatformBase


class NativePlatform(PlatformBase):
    """Dev-platform class; PlatformIO looks it up by the name ``NativePlatform``."""

    def is_embedded(self):
        return False
