"""``framework = arduino`` for the offline ``atmelavr`` stand-in (arssmc).

Builds Debian's Arduino AVR core (package ``arduino-core-avr``, installed under
``/usr/share/arduino/hardware/arduino/avr``) instead of PlatformIO's
``framework-arduino-avr`` registry package. Another core tree with the same
layout can be chosen with the environment variable ``ARSSMC_ARDUINO_AVR_DIR``.

* core ``cores/<build.core>`` (default ``arduino``) -> ``libFrameworkArduino.a``
* variant ``variants/<build.variant>`` (``mega`` for the Mega ADK) on the include path
* the core's bundled libraries (Wire, SPI, EEPROM, ...) are offered to
  PlatformIO's Library Dependency Finder, as the registry framework does.

The core is compiled with warnings off (``-w``, as the Arduino IDE does) and
without the user's ``-W...`` flags, so ``build_flags = -Wall -Wextra -Werror``
applies to the project's own code but does not fail on the vendor core.
"""

import os
import re
import sys

from SCons.Script import DefaultEnvironment  # pylint: disable=import-error

env = DefaultEnvironment()
board = env.BoardConfig()

DEFAULT_ARDUINO_AVR_DIR = "/usr/share/arduino/hardware/arduino/avr"
FRAMEWORK_DIR = os.environ.get("ARSSMC_ARDUINO_AVR_DIR") or DEFAULT_ARDUINO_AVR_DIR

CORE_NAME = board.get("build.core", "arduino")
CORE_DIR = os.path.join(FRAMEWORK_DIR, "cores", CORE_NAME)
VARIANT_DIR = os.path.join(FRAMEWORK_DIR, "variants", board.get("build.variant", ""))

for _path in (CORE_DIR, VARIANT_DIR):
    if not os.path.isdir(_path):
        sys.stderr.write(
            "Error: Arduino AVR core folder '%s' not found. Install the Debian "
            "package arduino-core-avr (scripts/setup.sh does) or point "
            "ARSSMC_ARDUINO_AVR_DIR at an Arduino AVR core tree.\n" % _path
        )
        env.Exit(1)


def _arduino_version():
    """ARDUINO macro from the core's platform.txt ``version=1.8.7`` -> 10807."""
    try:
        with open(os.path.join(FRAMEWORK_DIR, "platform.txt"), encoding="utf8") as fp:
            for line in fp:
                match = re.match(r"^version=(\d+)\.(\d+)\.(\d+)", line.strip())
                if match:
                    major, minor, patch = (int(g) for g in match.groups())
                    return major * 10000 + minor * 100 + patch
    except OSError:
        pass
    return 10807


env.Append(
    CPPDEFINES=[
        ("ARDUINO", _arduino_version()),
        "ARDUINO_ARCH_AVR",
    ],
    CPPPATH=[CORE_DIR, VARIANT_DIR],
    LIBSOURCE_DIRS=[os.path.join(FRAMEWORK_DIR, "libraries")],
)

# The vendor core: same target flags and defines, warnings off. -Wa,/-Wl,/-Wp,
# pass options to the assembler/linker/preprocessor and are kept.
WARNING_FLAG_RE = re.compile(r"^-W(?![alp],)")
core_env = env.Clone()
for _scope in ("CCFLAGS", "CFLAGS", "CXXFLAGS"):
    core_env.Replace(
        **{
            _scope: [
                flag
                for flag in core_env.get(_scope, [])
                if not (isinstance(flag, str) and WARNING_FLAG_RE.match(flag))
            ]
        }
    )
core_env.Append(CCFLAGS=["-w"])

env.Prepend(
    LIBS=[
        core_env.BuildLibrary(
            os.path.join("$BUILD_DIR", "FrameworkArduino"), CORE_DIR
        )
    ]
)
