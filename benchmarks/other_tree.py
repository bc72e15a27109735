"""Benchmark code run on another revision's sources, side by side with this checkout's.

``export(rev, folder)`` writes a revision's tree (``git archive``); ``run_child(tree, body, **values)``
runs ``body`` in a fresh Python process that imports ``affosmc`` from ``tree`` (by its
``pyproject.toml``'s package-dir mapping, without installing it), with ``values`` bound as globals,
and returns the JSON object the child prints last. Each tree's numba cache folder is salted by its
own sources, so ``NUMBA_CACHE_DIR`` is not passed on.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parent.parent

# The child's first lines: affosmc from the tree TREE.
IMPORT_TREE = r'''
import importlib.util, json, pathlib, sys, time, tomllib
tree = pathlib.Path(TREE)
mapping = tomllib.loads((tree / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]

class TreeFinder:
    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name not in mapping:
            return None
        folder = tree / mapping[name]
        return importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                      submodule_search_locations=[str(folder)])

sys.meta_path.insert(0, TreeFinder)
import affosmc
assert pathlib.Path(affosmc.__file__).resolve().is_relative_to(tree.resolve()), affosmc.__file__
'''


def git(*args: str) -> str:
    """``git -C ROOT args``' output, stripped."""
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout.strip()


def export(rev: str, folder: pathlib.Path) -> pathlib.Path:
    """The tree of ``rev`` in ``folder`` (git archive)."""
    folder.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    return folder


def run_child(tree: pathlib.Path, body: str, **values: Any) -> Any:
    """Run ``body`` on ``tree``'s sources in a fresh process; the JSON value it printed last."""
    head = "".join(f"{name} = {value!r}\n" for name, value in {"TREE": str(tree), **values}.items())
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}  # each tree salts its own folder
    out = subprocess.run([sys.executable, "-c", head + IMPORT_TREE + body], env=env, capture_output=True, text=True,
                         check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])
