"""arssmc_codegen.pio: offline PlatformIO with the standard platformio.ini.

Unit tier: command shapes, port errors, the environment, seeding a fresh core.
Emulator tier (needs avr-gcc and the Arduino core): writes a small Arduino project with the
unchanged standard ``platformio.ini``, builds it offline for ``megaADK`` and ``host``, and
checks the ELF size reader against avr-size and PlatformIO's own size report.

Figures measured on the development machine (Debian 12, 2 CPUs shared with other jobs,
avr-gcc 5.4.0, Arduino AVR core 1.8.7, PlatformIO 6.2.0, SCons 4.11.1) for the project below
(Serial at 115200, analogWrite on pins 4..7, sinf, a small library in lib/):
  megaADK: flash 5,244 B (.text 5,206 + .data 38), RAM 208 B (.data 38 + .bss 170);
           clean `pio run -e megaADK` (Arduino core included) 1.8-2.0 s wall, up to 4.4 s
           while the machine was busy; no-op rebuild 0.7 s;
  host:    clean `pio run -e host` 0.9-1.0 s;
  seeding an empty core 0.3 s, a second seed 0.05 s (stamp hit).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from arssmc_codegen import pio

PLATFORMIO_INI = """\
; Standard PlatformIO project file: the same file builds online (registry platforms)
; and offline (arssmc's project-local core with the stand-in platforms).
[env:megaADK]
platform = atmelavr
board = megaADK
framework = arduino
build_flags = -fstack-usage -ffat-lto-objects
build_src_filter = +<*> -<host/>

[env:host]
platform = native
build_flags = -Wall -Wextra -Werror
build_src_filter = +<host/>
"""

SKETCH = """\
#include <Arduino.h>
#include <math.h>

#include "wave.h"

static const uint8_t kPwmPins[4] = {4, 5, 6, 7};
static float phase_rad = 0.0f;

void setup() {
  Serial.begin(115200);
  for (uint8_t i = 0; i < 4; ++i) pinMode(kPwmPins[i], OUTPUT);
}

void loop() {
  phase_rad = wave_advance(phase_rad, 0.05f);
  for (uint8_t i = 0; i < 4; ++i) {
    analogWrite(kPwmPins[i], wave_duty_to_pwm(0.5f + 0.5f * sinf(phase_rad + i)));
  }
  Serial.println(sinf(phase_rad), 4);
  delay(10);
}
"""

HOST_MAIN = """\
#include <cmath>
#include <cstdio>

#include "wave.h"

int main() {
  float phase_rad = 0.0f;
  for (int i = 0; i < 3; ++i) phase_rad = wave_advance(phase_rad, 0.5f);
  std::printf("pwm=%d sin=%.3f\\n", wave_duty_to_pwm(0.25f), std::sin(phase_rad));
  return 0;
}
"""

WAVE_H = """\
#pragma once
#include <stdint.h>
float wave_advance(float phase_rad, float step_rad);
uint8_t wave_duty_to_pwm(float duty);
"""

WAVE_CPP = """\
#include "wave.h"
float wave_advance(float phase_rad, float step_rad) {
  float next = phase_rad + step_rad;
  return next > 6.2831853f ? next - 6.2831853f : next;
}
uint8_t wave_duty_to_pwm(float duty) {
  if (duty < 0.0f) duty = 0.0f;
  if (duty > 1.0f) duty = 1.0f;
  return static_cast<uint8_t>(duty * 255.0f + 0.5f);
}
"""


def _write_project(root: Path) -> Path:
    files = {
        "platformio.ini": PLATFORMIO_INI,
        "src/main.cpp": SKETCH,
        "src/host/main.cpp": HOST_MAIN,
        "lib/wave/src/wave.h": WAVE_H,
        "lib/wave/src/wave.cpp": WAVE_CPP,
    }
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf8")
    return root


# --------------------------------------------------------------------------- unit tier


def test_flash_command_shape(tmp_path):
    cmd = pio.flash_command(tmp_path, "/dev/ttyACM0")
    assert Path(cmd[0]).name == "pio" or cmd[1:3] == ["-m", "platformio"]
    tail = cmd[cmd.index("run") :]
    assert tail == [
        "run",
        "-d",
        str(tmp_path),
        "-e",
        "megaADK",
        "-t",
        "upload",
        "--upload-port",
        "/dev/ttyACM0",
    ]
    assert pio.flash_command(tmp_path, "/dev/ttyUSB1", env_name="other")[-5:] == [
        "other",
        "-t",
        "upload",
        "--upload-port",
        "/dev/ttyUSB1",
    ]


def test_build_command_shape(tmp_path):
    tail = pio.build_command(tmp_path, "host")
    assert tail[tail.index("run") :] == ["run", "-d", str(tmp_path), "-e", "host"]


@pytest.mark.parametrize("port", [None, "", "   "])
def test_missing_port_names_port_option(tmp_path, port):
    with pytest.raises(pio.FlashError, match="--port"):
        pio.flash(tmp_path, port)
    with pytest.raises(pio.FlashError, match="--port"):
        pio.flash_command(tmp_path, port)


def test_nonexistent_port_names_port_option(tmp_path):
    missing = tmp_path / "ttyACM-not-there"
    with pytest.raises(pio.FlashError, match="--port") as info:
        pio.flash(tmp_path, str(missing))
    assert str(missing) in str(info.value)


def test_environment_points_at_core_and_stays_offline(tmp_path):
    env = pio.pio_environment(tmp_path / "core")
    assert env["PLATFORMIO_CORE_DIR"] == str((tmp_path / "core").resolve())
    assert env["PLATFORMIO_DISABLE_UPGRADE_CHECK"] == "true"
    assert env["PLATFORMIO_SETTING_ENABLE_TELEMETRY"] == "No"
    assert int(env["PLATFORMIO_SETTING_CHECK_PLATFORMIO_INTERVAL"]) >= 3650
    assert all(isinstance(v, str) for v in env.values())


def test_seed_core_is_complete_and_idempotent(tmp_path):
    core = tmp_path / "core"
    pio.seed_core(core)
    for name in pio.STANDIN_PLATFORMS:
        meta = json.loads((core / "platforms" / name / ".piopm").read_text())
        assert meta["type"] == "platform" and meta["name"] == name
        assert meta["spec"]["owner"] == "platformio"
        assert (core / "platforms" / name / "builder" / "main.py").is_file()
    assert (core / "platforms" / "atmelavr" / "boards" / "megaADK.json").is_file()
    tool = core / "packages" / "tool-scons"
    meta = json.loads((tool / ".piopm").read_text())
    assert meta["name"] == "tool-scons" and meta["spec"]["owner"] == "platformio"
    assert json.loads((tool / "package.json").read_text())["version"] == meta["version"]
    assert (tool / "scons.py").is_file() and (tool / "scons-local" / "SCons").is_dir()

    # PlatformIO itself accepts the package for its core requirement
    from platformio.dependencies import get_core_dependencies
    import semantic_version

    wanted = semantic_version.SimpleSpec(get_core_dependencies()["tool-scons"])
    assert semantic_version.Version(meta["version"]) in wanted

    before = {p: p.stat().st_mtime_ns for p in core.rglob(".piopm")}
    pio.seed_core(core)
    assert {p: p.stat().st_mtime_ns for p in core.rglob(".piopm")} == before


def test_tool_scons_version_scheme():
    assert pio._tool_scons_version("4.11.1") == "4.41101.0"
    assert pio._tool_scons_version("4.8.1") == "4.40801.0"
    assert pio._tool_scons_version("4.6.0.post1") == "4.40600.0"


def test_build_without_ini_raises(tmp_path):
    with pytest.raises(pio.BuildError, match="platformio.ini"):
        pio.build(tmp_path)


# --------------------------------------------------------------------------- emulator tier


def _avr_size_sections(elf: Path) -> dict[str, int]:
    out = subprocess.run(
        ["avr-size", "-A", "-d", str(elf)], check=True, capture_output=True, text=True
    ).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


@pytest.mark.emulator
def test_offline_build_megaadk_and_host(tmp_path):
    for tool in ("avr-gcc", "avr-size", "g++"):
        if shutil.which(tool) is None:
            pytest.skip("%s not installed (scripts/setup.sh installs it)" % tool)
    if not Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino").is_dir():
        pytest.skip("Debian package arduino-core-avr not installed")
    project = _write_project(tmp_path / "proj")

    avr = pio.build(project, "megaADK")
    assert avr.elf_path == project / ".pio" / "build" / "megaADK" / "firmware.elf"
    assert avr.elf_path.is_file()
    assert (avr.elf_path.parent / "firmware.hex").is_file()
    assert 1000 < avr.flash_bytes < 32 * 1024, avr.flash_bytes
    assert avr.ram_bytes < 2 * 1024, avr.ram_bytes
    assert (avr.flash_max, avr.ram_max) == (253952, 8192)
    sections = _avr_size_sections(avr.elf_path)
    assert avr.flash_bytes == sections[".text"] + sections.get(".data", 0)
    assert avr.ram_bytes == sections.get(".data", 0) + sections.get(".bss", 0) + sections.get(
        ".noinit", 0
    )
    # PlatformIO's own size check ran and agrees
    assert "used %d bytes from 253952 bytes" % avr.flash_bytes in avr.log
    assert "used %d bytes from 8192 bytes" % avr.ram_bytes in avr.log
    # nothing came from (or was looked up in) the PlatformIO registry
    for marker in ("HTTPClientError", "Installing", "Downloading", "registry.platformio.org"):
        assert marker not in avr.log
    # stack usage files next to the objects (for the timing report), from the ini's
    # build_flags: the stand-in adds no such flag of its own
    su = avr.elf_path.parent / "src" / "main.cpp.su"
    assert su.is_file() and "loop" in su.read_text()
    assert (avr.elf_path.parent / "FrameworkArduino" / "main.cpp.su").is_file()

    host = pio.build(project, "host")
    program = project / ".pio" / "build" / "host" / "program"
    assert host.elf_path == program
    assert host.flash_max is None and host.ram_max is None
    run = subprocess.run([str(program)], check=True, capture_output=True, text=True)
    assert run.stdout.strip() == "pwm=64 sin=0.997"

    # host build_flags apply: an unused variable fails under -Werror
    bad = project / "src" / "host" / "main.cpp"
    bad.write_text(HOST_MAIN.replace("int main() {", "int main() {\n  int unused;"))
    with pytest.raises(pio.BuildError, match="unused"):
        pio.build(project, "host")


def test_tool_flags_come_from_the_generated_ini_not_the_standin(tmp_path):
    """What ``arssmc timing`` relies on (-fstack-usage with fat LTO objects) is in the
    generated platformio.ini, which the registry's atmelavr applies too; the stand-in's
    builder adds none of it, so a stock build sees the same flags."""
    import configparser

    from arssmc_codegen.generate import generate

    generate(Path(__file__).resolve().parents[1] / "profiles" / "mega-adk.toml", tmp_path / "p")
    ini = configparser.ConfigParser(interpolation=None)
    ini.read(tmp_path / "p" / "platformio.ini")
    flags = ini["env:megaADK"]["build_flags"].split()
    assert {"-fstack-usage", "-ffat-lto-objects"} <= set(flags)
    builder = (pio.STANDIN_DIR / "atmelavr" / "builder" / "main.py").read_text()
    for flag in flags:
        assert '"%s"' % flag not in builder, flag
