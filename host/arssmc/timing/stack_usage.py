"""Stack usage of the firmware: the compiler's frames and a static bound from the final code.

- ``.su`` files (GCC ``-fstack-usage``, pre-LTO): one frame per function, listed as a
  cross-check (:func:`parse_su`, :func:`load_su`, :func:`su_summary`).
- The static bound (:func:`static_stack`, :func:`static_stack_of_elf`): the call graph of the
  final (post-LTO) code from ``avr-objdump -d -C``, frames from the prologues, the deepest ISR
  on top of ``main``'s deepest chain.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from ..core import elf


@dataclass(frozen=True)
class StackUsage:
    """One line of a GCC ``-fstack-usage`` file: ``file:line:col:function<TAB>bytes<TAB>kind``."""

    file: str
    line: int
    function: str
    bytes: int
    qualifier: str  # "static", "dynamic", "dynamic,bounded"

    @property
    def bounded(self) -> bool:
        return self.qualifier == "static" or "bounded" in self.qualifier


_SU_LINE = re.compile(r"^(?P<file>.*?):(?P<line>\d+):(?P<col>\d+):(?P<func>.*)\t(?P<bytes>\d+)\t(?P<q>[\w,]+)\s*$")


def parse_su(text: str) -> list[StackUsage]:
    """Parse one ``.su`` file; lines that do not match are skipped."""
    out = []
    for raw in text.splitlines():
        m = _SU_LINE.match(raw)
        if m:
            out.append(StackUsage(m["file"], int(m["line"]), m["func"], int(m["bytes"]), m["q"]))
    return out


def load_su(build_dir: str | Path) -> list[StackUsage]:
    """Every ``.su`` entry under a PlatformIO build folder, largest frame first."""
    entries: list[StackUsage] = []
    for p in sorted(Path(build_dir).rglob("*.su")):
        entries.extend(parse_su(p.read_text(encoding="utf-8", errors="replace")))
    return sorted(entries, key=lambda e: (-e.bytes, e.file, e.line, e.function))


def su_summary(entries: Sequence[StackUsage], top: int = 8) -> dict[str, Any]:
    """Largest frames and the unbounded (dynamic) ones, from ``.su`` entries."""
    return {"functions": len(entries),
            "largest": [{"function": e.function, "file": e.file, "line": e.line, "bytes": e.bytes,
                         "qualifier": e.qualifier} for e in list(entries)[:top]],
            "unbounded": [f"{e.file}:{e.line}:{e.function}" for e in entries if not e.bounded],
            "note": ("frames of the pre-LTO compile (-fstack-usage -ffat-lto-objects); avr-gcc 5.4 "
                     "writes no call graph, so the worst-case depth is the measured high-water mark")}


_FUNC = re.compile(r"^([0-9a-f]+) <(.+)>:$")
_INSN = re.compile(r"^\s*([0-9a-f]+):\s+(?:[0-9a-f]{2} )+\s*(\S+)\s*([^;]*)(?:;(.*))?$")
_TARGET = re.compile(r"0x([0-9a-f]+)\s*<([^>]*)>")


def parse_disassembly(text: str) -> dict[int, dict[str, Any]]:
    """Functions of ``avr-objdump -d -C`` output: ``{entry: {name, insns: [(addr, op, args, target)]}}``."""
    funcs: dict[int, dict[str, Any]] = {}
    cur = None
    for line in text.splitlines():
        m = _FUNC.match(line)
        if m:
            cur = {"name": m[2], "insns": []}
            funcs[int(m[1], 16)] = cur
            continue
        m = _INSN.match(line)
        if m and cur is not None:
            t = _TARGET.search(m[4] or "")
            cur["insns"].append((int(m[1], 16), m[2], m[3].strip(), int(t[1], 16) if t else None))
    return funcs


def frame_bytes(insns: Sequence[tuple]) -> int:
    """Bytes a function puts on the stack itself: pushes, ``rcall .+0`` (3-byte PC) and the frame
    allocated after ``in r28, 0x3d`` (``sbiw r28, N`` or ``subi r28, lo`` / ``sbc(i) r29, hi``)."""
    total = 0
    for i, (_a, op, args, _t) in enumerate(insns):
        if op == "push":
            total += 1
        elif op == "rcall" and args.replace(" ", "") == ".+0":
            total += 3
        elif op == "in" and args.replace(" ", "") == "r28,0x3d":
            for _a2, op2, args2, _t2 in insns[i + 1:i + 5]:
                a2 = args2.replace(" ", "")
                if op2 == "sbiw" and a2.startswith("r28,"):
                    total += int(a2.split(",")[1], 0)
                    break
                if op2 == "subi" and a2.startswith("r28,"):
                    lo = int(a2.split(",")[1], 0)
                    hi = 0
                    j = insns.index((_a2, op2, args2, _t2))
                    if j + 1 < len(insns) and insns[j + 1][1] == "sbci" and insns[j + 1][2].replace(" ", "").startswith("r29,"):
                        hi = int(insns[j + 1][2].replace(" ", "").split(",")[1], 0)
                    n = lo + 256 * hi
                    if n < 0x8000:
                        total += n
                    break
    return total


def static_stack(funcs: Mapping[int, Mapping[str, Any]], data_words: Iterable[int] = (),
                 pc_bytes: int = 3) -> dict[str, Any]:
    """Worst-case stack depth from the call graph of the final (post-LTO) code.

    depth(f) = frame(f) + max over its calls of (return address + depth(callee)), tail jumps
    to another function counted like calls without a return address; an indirect call
    (``icall``/``eicall``) may reach any function whose word address is stored in .data (the
    vtables; ``data_words``). ``ijmp``/``eijmp`` (``__tablejump2__``: switch tables and the
    constructor table) continue in the caller's code and add nothing. The bound is ``main``'s
    depth plus its return address plus the deepest ISR (``__vector_N``, plus the PC the
    interrupt pushes); Arduino's ISRs do not nest.
    """
    funcs = {a: f for a, f in funcs.items() if f["name"] != "__vectors"}
    by_name = {f["name"]: a for a, f in funcs.items()}
    indirect = sorted({2 * w for w in data_words if 2 * w in funcs and funcs[2 * w]["name"] != "__vectors"})
    edges: dict[int, list[tuple[int, int]]] = {}
    indirect_sites: list[str] = []
    for a, f in funcs.items():
        out = []
        for _ia, op, args, target in f["insns"]:
            if op in ("call", "rcall") and target in funcs and target != a:
                out.append((target, pc_bytes))
            elif op in ("jmp", "rjmp") and target in funcs and target != a:
                out.append((target, 0))
            elif op in ("icall", "eicall"):
                out.extend((t, pc_bytes) for t in indirect if t != a)
                indirect_sites.append(f["name"])
        edges[a] = out
    memo: dict[int, tuple[int, tuple[str, ...]]] = {}
    recursive: set[str] = set()
    active: set[int] = set()

    def depth(a: int) -> tuple[int, tuple[str, ...]]:
        if a in memo:
            return memo[a]
        if a in active:
            recursive.add(funcs[a]["name"])
            return 0, ()
        active.add(a)
        own = frame_bytes(funcs[a]["insns"])
        best, chain = 0, ()
        for t, ret in edges.get(a, ()):
            d, c = depth(t)
            if ret + d > best:
                best, chain = ret + d, c
        active.discard(a)
        memo[a] = (own + best, (funcs[a]["name"],) + chain)
        return memo[a]

    if "main" not in by_name:
        return {"available": False, "reason": "no main in the disassembly"}
    main_d, main_chain = depth(by_name["main"])
    isrs = {n: depth(a) for n, a in by_name.items() if re.fullmatch(r"__vector_\d+", n) and n != "__vector_0"}
    worst_isr = max(isrs.items(), key=lambda kv: kv[1][0], default=(None, (0, ())))
    return {"available": True, "bound_bytes": main_d + pc_bytes + worst_isr[1][0] + pc_bytes,
            "main_bytes": main_d + pc_bytes, "isr_bytes": worst_isr[1][0] + pc_bytes,
            "worst_isr": worst_isr[0], "main_chain": list(main_chain), "isr_chain": list(worst_isr[1][1]),
            "indirect_call_sites": sorted(set(indirect_sites)),
            "indirect_targets": [funcs[t]["name"] for t in indirect], "recursive": sorted(recursive),
            "note": "frames from the final code's prologues (pushes, frame allocation), call graph from "
                    "its disassembly; indirect calls may reach any function stored in .data (vtables)"}


def static_stack_of_elf(elf_path: str | Path) -> dict[str, Any]:
    """:func:`static_stack` of a firmware ELF, through avr-objdump (unavailable without it)."""
    import shutil
    import subprocess

    objdump = shutil.which("avr-objdump")
    if objdump is None:
        return {"available": False, "reason": "avr-objdump not found"}
    proc = subprocess.run([objdump, "-d", "-C", str(elf_path)], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"available": False, "reason": proc.stderr.strip()[-200:]}
    data = elf.section_bytes(elf_path, ".data")
    words = [int.from_bytes(data[i:i + 2], "little") for i in range(0, len(data) - 1, 2)]
    return static_stack(parse_disassembly(proc.stdout), words)
