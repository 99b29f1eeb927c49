"""Dependencies point one way: protocol <- nothing; catalog <- numpy; emulator <- catalog;
firmware_bridge <- protocol + emulator. Checked on the source, import by import."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("catalog", "emulator", "protocol", "firmware_bridge")
ALLOWED = {
    "protocol": set(),
    "catalog": set(),
    "emulator": {"catalog"},
    "firmware_bridge": {"protocol", "emulator", "catalog"},
}
# The command-line entry point may start sessions (lazily); it is the application, not a layer.
EXEMPT = {"emulator/cli.py", "emulator/errors.py"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_point_one_way(package):
    offenders = []
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in EXEMPT:
            continue
        bad = (_imports(path) & set(PACKAGES)) - ALLOWED[package] - {package}
        if bad:
            offenders.append(f"{rel} imports {sorted(bad)}")
    assert not offenders, "layering violated:\n" + "\n".join(offenders)


def test_protocol_does_no_io():
    forbidden = {"serial", "socket", "threading", "time", "select", "os", "asyncio", "mujoco"}
    offenders = []
    for path in sorted((ROOT / "protocol").rglob("*.py")):
        bad = _imports(path) & forbidden
        if bad:
            offenders.append(f"{path.name} imports {sorted(bad)}")
    assert not offenders, "protocol/ must be sans-I/O:\n" + "\n".join(offenders)
