"""What the tools read from a firmware ELF file, through pyelftools.

- :func:`memory_usage` ``(flash_bytes, ram_bytes)`` from the section headers;
- :func:`symbols` ``{name: value}`` of the symbol tables;
- :func:`section_bytes` the contents of one section;
- :func:`flash_image` the bytes the loadable segments put into flash.

A file that is not an ELF raises :class:`ElfError` naming it.
"""

from __future__ import annotations

import os

from elftools.common.exceptions import ELFError
from elftools.elf.elffile import ELFFile
from elftools.elf.sections import SymbolTableSection

__all__ = ["ElfError", "flash_image", "memory_usage", "section_bytes", "symbols"]

AVR_DATA_OFFSET = 0x800000
"""avr-gcc's data-space offset: addresses at or above it are SRAM, not flash."""

_SHF_WRITE = 0x1
_SHF_ALLOC = 0x2


class ElfError(ValueError):
    """The file is not a readable ELF file; the message names it."""


def _open(path: str | os.PathLike, f) -> ELFFile:
    try:
        return ELFFile(f)
    except ELFError as exc:
        raise ElfError(f"{path} is not an ELF file ({exc})") from None


def memory_usage(path: str | os.PathLike) -> tuple[int, int]:
    """(flash_bytes, ram_bytes) of the ELF at ``path``, from its section headers.

    AVR (like ``avr-size`` and PlatformIO): flash = .text + .data + .bootloader,
    RAM = .data + .bss + .noinit. Other machines (Berkeley ``size``):
    flash = allocated sections with contents, RAM = writable allocated sections.
    """
    with open(path, "rb") as f:
        elf = _open(path, f)
        avr = elf["e_machine"] == "EM_AVR"
        flash = ram = 0
        for sec in elf.iter_sections():
            size = sec["sh_size"]
            if avr:
                flash += size if sec.name in (".text", ".data", ".bootloader") else 0
                ram += size if sec.name in (".data", ".bss", ".noinit") else 0
                continue
            flags = sec["sh_flags"]
            if not flags & _SHF_ALLOC:
                continue
            flash += size if sec["sh_type"] != "SHT_NOBITS" else 0
            ram += size if flags & _SHF_WRITE else 0
    return flash, ram


def symbols(path: str | os.PathLike) -> dict[str, int]:
    """``{name: value}`` of every named symbol of the ELF's symbol tables (a name defined twice,
    as two static functions: the later one). AVR data-space symbols keep their
    :data:`AVR_DATA_OFFSET`."""
    out: dict[str, int] = {}
    with open(path, "rb") as f:
        elf = _open(path, f)
        for sec in elf.iter_sections("SHT_SYMTAB"):
            assert isinstance(sec, SymbolTableSection)
            for sym in sec.iter_symbols():
                if sym.name:
                    out[sym.name] = sym["st_value"]
    return out


def section_bytes(path: str | os.PathLike, name: str) -> bytes:
    """Contents of the section ``name`` (empty when the ELF has none, or it has no contents)."""
    with open(path, "rb") as f:
        sec = _open(path, f).get_section_by_name(name)
        if sec is None or sec["sh_type"] == "SHT_NOBITS":
            return b""
        return sec.data()


def flash_image(path: str | os.PathLike) -> bytes:
    """The bytes the ELF puts into flash from address 0: its loadable segments below
    :data:`AVR_DATA_OFFSET` at their load addresses (.text, then the .data initialisers),
    gaps 0xFF as erased flash: what a programmer writes and reads back."""
    image = bytearray()
    with open(path, "rb") as f:
        for seg in _open(path, f).iter_segments("PT_LOAD"):
            start, size = seg["p_paddr"], seg["p_filesz"]
            if not size or start >= AVR_DATA_OFFSET:
                continue
            end = start + size
            if len(image) < end:
                image.extend(b"\xff" * (end - len(image)))
            image[start:end] = seg.data()
    return bytes(image)

