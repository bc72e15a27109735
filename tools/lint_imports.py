"""The sources laid out by import name in a temporary tree, and import-linter run on it.

``tests/test_layout.py`` plants wrong imports in such a copy to show that each contract can fail,
without touching the checkout. ``make test`` runs the bare ``lint-imports`` on the checkout itself:
the links ``affosmc/daemon`` -> ``../daemon`` (and the other three) give it the same layout. Exit
status: import-linter's (0 when every contract is kept).
"""

from __future__ import annotations

import os
import pathlib
import shutil
import sys
import tempfile

import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _folder(package: str, mapping: dict[str, str]) -> pathlib.Path:
    """The folder of ``package``: its mapped parent's folder plus the rest of its name."""
    parts = package.split(".")
    for n in range(len(parts), 0, -1):
        head = ".".join(parts[:n])
        if head in mapping:
            return ROOT / mapping[head] / "/".join(parts[n:])
    return ROOT / "/".join(parts)


def import_tree(into: pathlib.Path) -> None:
    """Copy each package's sources to ``into/<import path>`` (e.g. ``daemon/`` -> ``affosmc/daemon/``)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping: dict[str, str] = config["package-dir"]
    for package in config["packages"]:
        source = _folder(package, mapping)
        target = into.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for path in source.glob("*.py"):
            shutil.copy2(path, target / path.name)


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="affosmc-layers-") as tmp:
        import_tree(pathlib.Path(tmp))
        sys.path.insert(0, tmp)
        os.chdir(tmp)  # lint-imports puts the working folder first on sys.path: not the checkout's affosmc/
        from importlinter.cli import lint_imports  # after sys.path points at the tree

        return int(lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True))


if __name__ == "__main__":
    sys.exit(main())
