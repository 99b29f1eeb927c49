"""The import graph, checked on the source, import by import (lazy imports inside functions too).

Layers, bottom up; each may import only the layers listed for it (and itself):

    protocol           byte layouts, device state machines (nothing of the project)
    catalog            the star catalogue and pattern databases (nothing of the project)
    emulator.frames    the conventions (nothing of the project)
    emulator.native    C functions for compiled kernels, by address (nothing of the project)
    emulator.world     frames, native
    emulator.sensor    frames, native, catalog
    emulator.firmware  frames, native, catalog, emulator.sensor.camera and emulator.sensor.sky (its optics
                       model and sky geometry; never the renderer, never the world)
    emulator.sim       frames, native, catalog, world, sensor, firmware
    firmware_bridge    protocol, frames, sim (the scenario's definitions), world (wheel configuration)
    emulator.app       everything

The graph must also be free of circles between modules (a package's ``__init__`` re-exporting its
own modules is not a circle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

LAYERS = (
    "protocol",
    "catalog",
    "emulator.frames",
    "emulator.native",
    "emulator.world",
    "emulator.sensor",
    "emulator.firmware",
    "emulator.sim",
    "firmware_bridge",
    "emulator.app",
)
ALLOWED: dict[str, set[str]] = {
    "protocol": set(),
    "catalog": set(),
    "emulator.frames": set(),
    "emulator.native": set(),
    "emulator.world": {"emulator.frames", "emulator.native"},
    "emulator.sensor": {"emulator.frames", "emulator.native", "catalog"},
    "emulator.firmware": {"emulator.frames", "emulator.native", "catalog", "emulator.sensor.camera",
                          "emulator.sensor.sky"},
    "emulator.sim": {"emulator.frames", "emulator.native", "catalog", "emulator.world", "emulator.sensor",
                     "emulator.firmware"},
    "firmware_bridge": {"protocol", "emulator.frames", "emulator.sim", "emulator.world"},
    "emulator.app": set(LAYERS),
}
# `import emulator` (the package itself) re-exports the simulation layer's public names.
PACKAGE_ROOTS = {"emulator": "emulator.sim"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute module names this file imports (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


def _layer(module: str) -> str | None:
    module = PACKAGE_ROOTS.get(module, module)
    best = None
    for layer in LAYERS:
        if (module == layer or module.startswith(layer + ".")) and (best is None or len(layer) > len(best)):
            best = layer
    return best


def _allowed(target: str, layer: str) -> bool:
    target = PACKAGE_ROOTS.get(target, target)
    own = _layer(target)
    if own is None or own == layer:
        return True
    return any(target == a or target.startswith(a + ".") for a in ALLOWED[layer])


def _project_files() -> list[Path]:
    files = []
    for top in ("protocol", "catalog", "emulator", "firmware_bridge"):
        files += sorted((ROOT / top).rglob("*.py"))
    return files


@pytest.mark.parametrize("layer", LAYERS)
def test_imports_point_down(layer):
    offenders = []
    for path in _project_files():
        module = _module_name(path)
        if _layer(module) != layer:
            continue
        for target in sorted(_imports(path)):
            if not _allowed(target, layer):
                offenders.append(f"{path.relative_to(ROOT)} imports {target}")
    assert not offenders, f"layer {layer} imports upward or sideways:\n" + "\n".join(offenders)


def test_every_module_has_a_layer():
    assert [p for p in _project_files() if _layer(_module_name(p)) is None] == []


def test_no_import_circles_between_modules():
    modules = {_module_name(p): p for p in _project_files()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for target in _imports(path):
            while target and target not in modules:
                target = target.rpartition(".")[0]
            # A package's __init__ re-exports its own modules: that is not a dependency of theirs.
            if target and target != name and not (modules[name].name == "__init__.py" and target.startswith(name)):
                if not (modules[target].name == "__init__.py" and name.startswith(target + ".")):
                    deps.add(target)
        graph[name] = deps
    state: dict[str, int] = {}
    cycles: list[str] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                cycles.append(" -> ".join(stack[stack.index(dep) :] + [dep]) if dep in stack else f"{node} -> {dep}")
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert cycles == [], "import circles:\n" + "\n".join(cycles)


def test_protocol_does_no_io():
    forbidden = {"serial", "socket", "threading", "time", "select", "os", "asyncio", "mujoco"}
    offenders = []
    for path in sorted((ROOT / "protocol").rglob("*.py")):
        bad = {name.split(".")[0] for name in _imports(path)} & forbidden
        if bad:
            offenders.append(f"{path.name} imports {sorted(bad)}")
    assert not offenders, "protocol/ must be sans-I/O:\n" + "\n".join(offenders)


def test_reference_flight_computer_reads_the_wire_by_itself():
    """The reference OBC decodes from the written definitions with its own code (reference_obc/wire.py),
    so an encoder's sign error cannot cancel out: nothing in it imports ``protocol`` or ``emulator``."""
    offenders = []
    for path in sorted((ROOT / "firmware_bridge" / "reference_obc").rglob("*.py")):
        bad = {name for name in _imports(path) if name.split(".")[0] in {"protocol", "emulator"}}
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)
