"""The folder rules of DESIGN.md: who may import whom."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

# folder -> packages of this project it must never import
FORBIDDEN = {
    "daemon": ("affosmc.emulator", "affosmc.sim", "affosmc.bench"),
    "emulator": ("affosmc.daemon", "affosmc.bench"),
    "dbc": ("affosmc.daemon", "affosmc.emulator", "affosmc.firmware_model", "affosmc.sim"),
}


def _imports(path: pathlib.Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_folder_rules(folder: str) -> None:
    for path in (ROOT / folder).rglob("*.py"):
        for name in _imports(path):
            for bad in FORBIDDEN[folder]:
                assert not (name == bad or name.startswith(bad + ".")), f"{path.relative_to(ROOT)} imports {name}"
