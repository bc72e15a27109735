"""numba's cache folder is named after the hash of the project's kernel sources."""

import os
import subprocess
import sys

import affosmc

CODE = "import affosmc, os; print(os.environ['NUMBA_CACHE_DIR'])"


def _cache_dir(env: dict[str, str]) -> str:
    return subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_cache_dir_is_salted_once(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    salted = _cache_dir(env)
    assert salted == os.path.join(str(tmp_path), affosmc._sources_hash())
    # a child of a process that pointed it already (bench -> daemon) keeps the same folder
    assert _cache_dir({**env, "NUMBA_CACHE_DIR": salted}) == salted


def test_numba_imported_first_uses_the_salted_folder(tmp_path) -> None:
    """A script that imports numba before affosmc (numba has read the environment by then) still
    caches the project's kernels under the hash of their sources, not beside them or in the base."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    code = ("import numba, affosmc, os\n"
            "from affosmc.firmware_model import damper_map\n"
            "print(numba.config.CACHE_DIR)\n"
            "print(os.environ['NUMBA_CACHE_DIR'])\n"
            "print(damper_map.phi._cache.cache_path)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    salted = os.path.join(str(tmp_path), affosmc._sources_hash())
    assert out[0] == out[1] == salted
    assert out[2].startswith(salted + os.sep)


def test_hash_covers_the_kernel_sources(tmp_path, monkeypatch) -> None:
    before = affosmc._sources_hash()
    fake = tmp_path / "metrics.py"
    fake.write_text("# other metrics\n")

    class Spec:
        submodule_search_locations = None
        origin = str(fake)

    real_find_spec = affosmc.importlib.util.find_spec
    monkeypatch.setattr(affosmc.importlib.util, "find_spec",
                        lambda name: Spec() if name == "affosmc.tools.metrics" else real_find_spec(name))
    assert affosmc._sources_hash() != before
