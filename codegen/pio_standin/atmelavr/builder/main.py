"""SCons build script of the offline ``atmelavr`` stand-in platform (arssmc).

PlatformIO's own SConstruct (``platformio/builder/main.py``) loads this file
with ``env`` already configured from ``platformio.ini``. It sets up the
*system* AVR toolchain (Debian ``gcc-avr``/``binutils-avr``/``avr-libc``),
lets PlatformIO build the program in its normal way (``env.BuildProgram()``:
board ``extra_flags``, ``build_flags``, the framework script, ``src/``,
``lib/``, ``lib_deps`` through the Library Dependency Finder), and adds:

* ``firmware.elf`` and ``firmware.hex`` in ``.pio/build/<env>/``;
* the flash/RAM figures after every build (PlatformIO's ``checkprogsize``
  with avr-size's section table, plus avr-size's Berkeley line);
* a ``size`` target (``avr-size -A``) and an ``upload`` target running
  ``avrdude -p m2560 -c wiring -b 115200 -P $UPLOAD_PORT -D -U flash:w:...:i``;
* the compiler and linker flags of PlatformIO's own ``atmelavr`` platform with
  ``framework-arduino-avr`` (``-Os``, sections, LTO, the C++ dialect), so a project
  builds the same here and online. Flags a tool relies on (``-fstack-usage
  -ffat-lto-objects`` for ``arssmc timing``) are not added here: they are in the
  generated ``platformio.ini`` (``build_flags``), which both platforms apply.
  Only ``-DDECIMAL_DIG`` is ours: Debian's avr-gcc 5.4 needs it for the core.
"""

import os
import sys

from SCons.Script import (  # pylint: disable=import-error
    AlwaysBuild,
    Builder,
    Default,
    DefaultEnvironment,
)

env = DefaultEnvironment()
board = env.BoardConfig()


def _require_tool(name):
    path = env.WhereIs(name)
    if not path:
        sys.stderr.write(
            "Error: '%s' is not on PATH. The arssmc atmelavr stand-in uses the "
            "system AVR toolchain: apt-get install gcc-avr binutils-avr avr-libc "
            "(or run scripts/setup.sh).\n" % name
        )
        env.Exit(1)
    return path


def _avrdude_part(mcu):
    """avrdude's part id for an avr-gcc -mmcu name: atmega2560 -> m2560."""
    mcu = mcu.lower()
    if mcu.startswith("atmega"):
        return "m" + mcu[len("atmega"):]
    if mcu.startswith("attiny"):
        return "t" + mcu[len("attiny"):]
    return mcu


env.Replace(
    AR="avr-gcc-ar",  # plugin-aware archiver: archives keep the LTO symbol index
    AS="avr-gcc",
    CC="avr-gcc",
    CXX="avr-g++",
    GDB="avr-gdb",
    OBJCOPY="avr-objcopy",
    RANLIB="avr-gcc-ranlib",
    SIZETOOL="avr-size",
    ARFLAGS=["rc"],
    # read by PlatformIO's checkprogsize: flash = .text + .data (+ .bootloader),
    # RAM = .data + .bss + .noinit, from `avr-size -A -d firmware.elf`
    SIZEPROGREGEXP=r"^(?:\.text|\.data|\.bootloader)\s+(\d+).*",
    SIZEDATAREGEXP=r"^(?:\.data|\.bss|\.noinit)\s+(\d+).*",
    SIZECHECKCMD="$SIZETOOL -A -d $SOURCES",
    SIZEPRINTCMD="$SIZETOOL -A -d $SOURCES",
    PROGNAME="firmware",
    PROGSUFFIX=".elf",
)

for _tool in ("avr-gcc", "avr-g++", "avr-gcc-ar", "avr-objcopy", "avr-size"):
    _require_tool(_tool)

env.Append(
    ASFLAGS=["-mmcu=$BOARD_MCU", "-x", "assembler-with-cpp"],
    CFLAGS=["-std=gnu11"],
    CCFLAGS=[
        "-Os",
        "-g",
        "-Wall",
        "-mmcu=$BOARD_MCU",
        "-ffunction-sections",
        "-fdata-sections",
        "-flto",
    ],
    CXXFLAGS=[
        "-std=gnu++11",
        "-fno-exceptions",
        "-fno-threadsafe-statics",
        "-fpermissive",
        # avr-gcc 5.4's <float.h> defines DECIMAL_DIG for C99 only; the Arduino
        # core's WString.cpp (1.8.7) needs it in C++ too.
        "-DDECIMAL_DIG=__DECIMAL_DIG__",
    ],
    CPPDEFINES=[("F_CPU", "$BOARD_F_CPU")],
    LINKFLAGS=[
        "-Os",
        "-mmcu=$BOARD_MCU",
        "-Wl,--gc-sections",
        "-flto",
        "-fuse-linker-plugin",
    ],
    LIBS=["m"],
)

env.Append(
    BUILDERS=dict(
        ElfToHex=Builder(
            action=env.VerboseAction(
                " ".join(["$OBJCOPY", "-O", "ihex", "-R", ".eeprom", "$SOURCES", "$TARGET"]),
                "Building $TARGET",
            ),
            suffix=".hex",
        ),
    )
)

#
# Program
#

target_elf = env.BuildProgram()
target_hex = env.ElfToHex(os.path.join("$BUILD_DIR", "${PROGNAME}"), target_elf)
env.AddPostAction(
    target_elf,
    env.VerboseAction("$SIZETOOL -B -d $TARGET", "Size of $TARGET (avr-size):"),
)

AlwaysBuild(env.Alias("nobuild", target_hex))
target_buildprog = env.Alias("buildprog", target_hex, target_hex)

#
# Target: print the section sizes
#

env.AddPlatformTarget(
    "size",
    target_elf,
    env.VerboseAction("$SIZEPRINTCMD", "Calculating size $SOURCE"),
    "Program Size",
    "Calculate program size",
)

#
# Target: upload with avrdude through the board's bootloader
#

env.Replace(
    UPLOADER="avrdude",
    UPLOADERFLAGS=[
        "-p",
        _avrdude_part(board.get("build.mcu", "atmega2560")),
        "-c",
        "$UPLOAD_PROTOCOL",
        "-b",
        "$UPLOAD_SPEED",
        "-P",
        '"$UPLOAD_PORT"',
        "-D",
    ],
    UPLOADCMD="$UPLOADER $UPLOADERFLAGS -U flash:w:$SOURCES:i",
)
if not env.get("UPLOAD_PROTOCOL"):
    env.Replace(UPLOAD_PROTOCOL=board.get("upload.protocol", "wiring"))
if not env.get("UPLOAD_SPEED"):
    env.Replace(UPLOAD_SPEED=board.get("upload.speed", 115200))


def _before_upload(source, target, env):  # pylint: disable=unused-argument
    _require_tool("avrdude")
    env.AutodetectUploadPort()
    port = env.subst("$UPLOAD_PORT")
    # avrdude 7.1 (Debian 12) spins forever on a device path that does not exist
    if port.startswith("/") and not os.path.exists(port):
        sys.stderr.write(
            "Error: upload port %s does not exist (give the board's serial device "
            "with --upload-port / upload_port)\n" % port
        )
        env.Exit(1)


env.AddPlatformTarget(
    "upload",
    target_hex,
    [
        env.VerboseAction(_before_upload, "Looking for upload port..."),
        env.VerboseAction("$UPLOADCMD", "Uploading $SOURCE"),
    ],
    "Upload",
)

#
# Default targets
#

Default([target_buildprog])
