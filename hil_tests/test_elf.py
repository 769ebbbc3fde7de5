"""arssmc.core.elf reads a built firmware ELF as the GNU binutils do: every symbol and value
``avr-readelf -s`` lists, the section sizes ``avr-size -A`` gives (avr-size's flash and RAM
sums), the ``.data`` contents and the flash image ``avr-objcopy -O binary`` writes; a file that
is not an ELF is refused by name."""

from __future__ import annotations

import re
import subprocess

import pytest

from arssmc.boards.emulated_elf import elf_flash_image, elf_symbols
from arssmc.boards.simavr_harness import EmulatorError
from arssmc.core import elf
from arssmc_codegen import pio

pytestmark = pytest.mark.emulator


def _readelf_symbols(path) -> dict[str, int]:
    out = subprocess.run(["avr-readelf", "-sW", str(path)], capture_output=True, text=True, check=True).stdout
    syms: dict[str, int] = {}
    for line in out.splitlines():  # "   Num:    Value  Size Type    Bind   Vis      Ndx Name"
        m = re.match(r"^\s*\d+:\s+([0-9a-f]+)\s+\d+\s+\S+\s+\S+\s+\S+\s+\S+\s+(\S+)$", line)
        if m:
            syms[m[2]] = int(m[1], 16)
    return syms


def _size_sections(path) -> dict[str, int]:
    out = subprocess.run(["avr-size", "-A", str(path)], capture_output=True, text=True, check=True).stdout
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\.\S+)\s+(\d+)\s+\d+$", out, re.M)}


def test_symbols_are_those_readelf_lists(fixture_elf):
    want = _readelf_symbols(fixture_elf)
    assert len(want) > 50 and "fixture_just_return" in want and "__bss_end" in want
    assert elf.symbols(fixture_elf) == want == elf_symbols(fixture_elf)


def test_memory_usage_is_avr_sizes_flash_and_ram(fixture_elf):
    secs = _size_sections(fixture_elf)
    flash = sum(secs.get(s, 0) for s in (".text", ".data", ".bootloader"))
    ram = sum(secs.get(s, 0) for s in (".data", ".bss", ".noinit"))
    assert flash > 0 and ram > 0
    assert elf.memory_usage(fixture_elf) == (flash, ram) == pio.elf_memory_usage(fixture_elf)


def test_data_section_and_flash_image_are_objcopys(fixture_elf, tmp_path):
    data, image = tmp_path / "data.bin", tmp_path / "image.bin"
    subprocess.run(["avr-objcopy", "-O", "binary", "-j", ".data", str(fixture_elf), str(data)], check=True)
    subprocess.run(["avr-objcopy", "-O", "binary", "--gap-fill", "0xff", "-j", ".text", "-j", ".data",
                    str(fixture_elf), str(image)], check=True)
    assert elf.section_bytes(fixture_elf, ".data") == data.read_bytes()
    assert elf.section_bytes(fixture_elf, ".no_such_section") == b""
    assert elf.section_bytes(fixture_elf, ".bss") == b""  # no contents in the file
    assert elf.flash_image(fixture_elf) == image.read_bytes() == elf_flash_image(fixture_elf)
    assert len(image.read_bytes()) == _size_sections(fixture_elf)[".text"] + _size_sections(fixture_elf).get(".data", 0)


def test_a_file_that_is_not_an_elf_is_refused_by_name(tmp_path):
    bad = tmp_path / "firmware.hex"
    bad.write_text(":00000001FF\n")
    with pytest.raises(elf.ElfError, match=r"firmware\.hex is not an ELF file"):
        elf.symbols(bad)
    with pytest.raises(EmulatorError, match=r"firmware\.hex is not an ELF file"):
        elf_flash_image(bad)
    with pytest.raises(pio.PioError, match=r"firmware\.hex is not an ELF file"):
        pio.elf_memory_usage(bad)
