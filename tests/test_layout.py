"""The layers of docs/architecture.md: the import-linter contracts hold and can fail, and no
module imports a project module inside a function (a cycle dodged instead of removed)."""

from __future__ import annotations

import ast
import importlib.util
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDERS = ("affosmc", "firmware_model", "emulator", "daemon", "dbc")

spec = importlib.util.spec_from_file_location("lint_imports", ROOT / "tools" / "lint_imports.py")
assert spec is not None and spec.loader is not None
lint_imports = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lint_imports)


def _local_imports(path: pathlib.Path) -> list[str]:
    """Project imports (``affosmc...`` or relative) inside function bodies of ``path``."""
    found: list[str] = []
    for func in ast.walk(ast.parse(path.read_text())):
        if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(func):
            if isinstance(node, ast.Import):
                found += [a.name for a in node.names if a.name.split(".")[0] == "affosmc"]
            elif isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").split(".")[0] == "affosmc"):
                found.append("." * node.level + (node.module or ""))
    return found


@pytest.mark.parametrize("folder", FOLDERS)
def test_no_project_imports_inside_functions(folder: str) -> None:
    for path in sorted((ROOT / folder).rglob("*.py")):
        assert not _local_imports(path), f"{path.relative_to(ROOT)} imports {_local_imports(path)} in a function"


def _lint(tree: pathlib.Path) -> subprocess.CompletedProcess[str]:
    code = ("import os, sys; sys.path.insert(0, sys.argv[1]); os.chdir(sys.argv[1]); "
            "from importlinter.cli import lint_imports; "
            "sys.exit(lint_imports(config_filename=sys.argv[2], no_cache=True))")
    return subprocess.run([sys.executable, "-c", code, str(tree), str(ROOT / "pyproject.toml")],
                          capture_output=True, text=True, timeout=120)


def test_the_layers_contracts_are_kept(tmp_path: pathlib.Path) -> None:
    lint_imports.import_tree(tmp_path)
    proc = _lint(tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("affosmc/emulator/plant.py", "from affosmc.tools import metrics", "Layers"),
    ("affosmc/daemon/loop.py", "from affosmc.emulator import plant", "Layers"),
    ("affosmc/base/config.py", "from affosmc.daemon import loop", "Layers"),
    ("affosmc/firmware_model/layout.py", "import yaml", "numpy and numba only"),
    ("affosmc/daemon/notify.py", "import matplotlib", "heavy tool dependencies"),
])
def test_a_wrong_import_breaks_a_contract(tmp_path: pathlib.Path, module: str, line: str, contract: str) -> None:
    lint_imports.import_tree(tmp_path)
    path = tmp_path / module
    path.write_text(path.read_text() + f"\n{line}  # planted by the test\n")
    proc = _lint(tmp_path)
    assert proc.returncode != 0
    broken = [ln for ln in proc.stdout.splitlines() if "BROKEN" in ln]
    assert any(contract in ln for ln in broken), proc.stdout[-3000:]


def test_the_checkout_is_laid_out_by_import_name() -> None:
    """affosmc/daemon -> ../daemon and the other three: what lint-imports and mypy walk is the whole tree."""
    mapping = lint_imports.tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for folder in FOLDERS[1:]:
        link = ROOT / "affosmc" / folder
        assert mapping[f"affosmc.{folder}"] == folder
        assert link.is_symlink() and link.resolve() == (ROOT / folder).resolve(), link


def test_every_package_folder_is_listed_in_pyproject() -> None:
    """A folder with an ``__init__.py`` missing from ``packages`` would be left out of the wheel
    and of the import-linter tree."""
    config = lint_imports.tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = {lint_imports._folder(p, config["package-dir"]).resolve() for p in config["packages"]}
    for folder in FOLDERS:
        for init in (ROOT / folder).rglob("__init__.py"):
            assert init.parent.resolve() in listed, f"{init.parent.relative_to(ROOT)} is not in pyproject's packages"
