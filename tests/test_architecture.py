"""The layers of ``app/`` (ARCHITECTURE.md): no import loop, no import from a layer to a higher one.

Every import counts, at the top of a module or inside a function (a lazy import is still a
dependency), under ``TYPE_CHECKING`` too. Imports are read with ``ast``, nothing is run.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

APP = Path(__file__).resolve().parents[1] / "app"

# Component -> layer. A module may import its own component and any lower layer; the core
# (layer 0) may also use itself. The command line stands on the HTTP interface (it serves and
# benchmarks it), never the other way round; the robot client is a leaf both use.
LAYERS: dict[str, int] = {
    "app": 0,
    "app.errors": 0,
    "app.settings": 0,
    "app.jobs": 0,
    "app.progress": 0,
    "app.rotations": 0,
    "app.geo": 0,
    "app.bags": 0,
    "app.features": 1,
    "app.scene": 1,
    "app.client": 1,
    "app.describe": 2,
    "app.maps": 3,
    "app.backends": 4,
    "app.localize": 5,
    "app.evaluation": 6,
    "app.api": 7,
    "app.bench": 8,
    "app.cli": 9,
    "app.__main__": 10,
}
TOP = max(LAYERS.values())


def module_files() -> dict[str, Path]:
    """Dotted module name -> file, for every module of app/."""
    out = {}
    for path in sorted(APP.rglob("*.py")):
        parts = list(path.relative_to(APP.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports_of(path: Path, name: str, modules: dict[str, Path]) -> set[str]:
    """Modules of app/ that the module ``name`` (file ``path``) imports."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # `from pkg import sub` imports the submodule when there is one
            targets = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names
            ]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # `import app.maps.store.x` -> the longest module
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def graph() -> dict[str, set[str]]:
    modules = module_files()
    return {name: imports_of(path, name, modules) for name, path in modules.items()}


def component(module: str) -> str:
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in LAYERS:
            return ".".join(parts[:n])
    raise KeyError(module)


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import loop as a list of modules (first == last), or None."""
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if colour.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in colour and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        colour[node] = 2
        return None

    for start in sorted(edges):
        if start not in colour and (cycle := visit(start)):
            return cycle
    return None


def test_every_module_has_a_layer() -> None:
    unplaced = [
        m for m in module_files() if not any(m == c or m.startswith(c + ".") for c in LAYERS)
    ]
    assert unplaced == [], f"give these a layer in LAYERS and ARCHITECTURE.md: {unplaced}"


def test_no_import_loop() -> None:
    cycle = find_cycle(graph())
    assert cycle is None, "import loop: " + " -> ".join(cycle or [])


def test_no_upward_import() -> None:
    bad = []
    for module, targets in graph().items():
        src = component(module)
        for t in targets:
            dst = component(t)
            if dst == src or dst == "app" and t == "app":
                continue
            lo, hi = LAYERS[dst], LAYERS[src]
            if lo < hi or (lo == hi and hi in (0, TOP)):
                continue
            bad.append(f"{module} (layer {hi}) imports {t} (layer {lo})")
    assert bad == [], "imports that run up or across the layers:\n" + "\n".join(sorted(bad))


@pytest.mark.parametrize(
    ("edges", "loop"),
    [
        ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, True),
        ({"a": {"b"}, "b": {"c"}, "c": set()}, False),
        ({"a": {"b", "c"}, "b": {"c"}, "c": set()}, False),
        ({"a": {"a"}}, True),
    ],
)
def test_cycle_finder(edges: dict[str, set[str]], loop: bool) -> None:
    cycle = find_cycle(edges)
    assert (cycle is not None) == loop
    if cycle:
        assert cycle[0] == cycle[-1]
        assert all(b in edges[a] for a, b in zip(cycle, cycle[1:], strict=False))


def test_imports_are_read(tmp_path: Path) -> None:
    """The reader sees lazy, relative and submodule imports (so the checks above can fail)."""
    modules = module_files()
    seen = imports_of(APP / "localize" / "prepare.py", "app.localize.prepare", modules)
    assert {"app.maps.build", "app.localize.calibration", "app.scene"} <= seen
    lazy = imports_of(APP / "cli" / "maps.py", "app.cli.maps", modules)
    assert "app.localize.prepare" in lazy  # imported inside a function
    sub = imports_of(APP / "scene" / "driver.py", "app.scene.driver", modules)
    assert "app.scene.write" in sub  # `from app.scene import write`
