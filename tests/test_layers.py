"""The packages' layers run one way, and no module imports another back.

Layers, bottom up: ``arssmc.core`` (spec, trajectory, protocol, kinematics, plant, controllers,
the closed-loop model: imports nothing of the project above it), ``arssmc_codegen`` (the
generator: imports only ``arssmc.core``), and the rest of ``arssmc`` on top (boards, rig,
timing, tune, reports, the CLI). Every import counts, at module level or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"arssmc": ROOT / "host" / "arssmc", "arssmc_codegen": ROOT / "codegen" / "arssmc_codegen"}


def _module_name(package: str, root: Path, path: Path) -> str:
    parts = [package, *path.relative_to(root).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(name: str, path: Path) -> set[str]:
    """Project modules ``path`` imports (``from x import y`` counts x.y when y is a module)."""
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {t for t in out if t.split(".")[0] in PACKAGES}


def import_graph() -> dict[str, set[str]]:
    files = {_module_name(p, r, f): f for p, r in PACKAGES.items() for f in r.rglob("*.py")}
    graph = {m: _imports(m, f) & set(files) for m, f in files.items()}
    return {m: {d for d in deps if d != m} for m, deps in graph.items()}


def _layer(module: str) -> int:
    if module == "arssmc" or module.startswith("arssmc.core"):
        return 0
    if module.startswith("arssmc_codegen"):
        return 1
    return 2


def test_no_module_imports_a_layer_above_its_own():
    bad = sorted(f"{m} imports {d}" for m, deps in import_graph().items() for d in deps
                 if _layer(d) > _layer(m))
    assert bad == []


def test_the_base_package_holds_the_model():
    graph = import_graph()
    for name in ("spec", "trajectory", "protocol", "kinematics", "plant", "controllers"):
        assert f"arssmc.core.{name}" in graph


def test_there_is_no_import_cycle():
    graph = import_graph()
    # package __init__ modules are entered by any import of their children: leave them out
    graph = {m: {d for d in deps if d not in PACKAGES} for m, deps in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert cycles == []
