"""What the emulated board needs from a firmware ELF: its symbols, its flash image, where its
free RAM begins.

Contract: thin wrappers of :mod:`arssmc.core.elf` that raise :class:`EmulatorError` for a
file that is not a usable AVR ELF.
"""

from __future__ import annotations

import os

from arssmc.core import elf

from .simavr_harness import EmulatorError


def elf_symbols(elf_path: str | os.PathLike) -> dict[str, int]:
    """``{name: value}`` of the ELF's symbol table (:func:`arssmc.core.elf.symbols`).

    Data-space symbols keep their 0x800000 offset (``__bss_end`` = 0x8005b3); subtract it for
    a data address.
    """
    try:
        return elf.symbols(elf_path)
    except elf.ElfError as exc:
        raise EmulatorError(str(exc)) from None


def elf_flash_image(elf_path: str | os.PathLike) -> bytes:
    """The bytes an ELF puts into flash from address 0 (:func:`arssmc.core.elf.flash_image`):
    what a programmer writes and reads back."""
    try:
        return elf.flash_image(elf_path)
    except elf.ElfError as exc:
        raise EmulatorError(str(exc)) from None


def stack_paint_address(elf_path: str | os.PathLike) -> int:
    """Data address where a firmware's free RAM begins (end of .data/.bss/.noinit, the heap start)."""
    syms = elf_symbols(elf_path)
    names = ("__heap_start", "__noinit_end", "_end", "__bss_end", "__data_end")
    found = [syms[n] & 0xFFFF for n in names if n in syms and syms[n] >= 0x800000]
    if not found:
        raise EmulatorError(f"{elf_path}: none of {', '.join(names)} in its symbol table")
    return max(found)
