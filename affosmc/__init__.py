"""affosmc: semi-active suspension controller daemon, HIL emulator and ride tools.

Importing the package points numba's cache at a folder named after a hash of the
project's compiled sources. numba checks only a cached function's own file, so a
kernel that calls kernels of other files (the controller step calls the damper
map; the closed loop calls the step and the plant) would otherwise keep
running stale code after one of those files changed. ``NUMBA_CACHE_DIR``, when
set (as the systemd unit does), is the base folder; else ``$XDG_CACHE_HOME`` or
``~/.cache``/affosmc/numba. numba reads ``NUMBA_CACHE_DIR`` once, when it is imported, and each
cached kernel takes the folder when it is defined: when numba came first (a notebook, a script
that imports numba before affosmc), its configuration is pointed too, before any kernel of the
project is defined.
"""

import hashlib
import importlib.util
import os
import pathlib
import sys

# Subpackages and modules whose sources hold numba kernels.
_KERNEL_SOURCES = ("affosmc.firmware_model", "affosmc.emulator", "affosmc.tools.metrics")


def _sources_hash() -> str:
    digest = hashlib.sha1()
    for name in _KERNEL_SOURCES:
        spec = importlib.util.find_spec(name)
        if spec is None:
            continue
        if spec.submodule_search_locations:
            files = sorted(p for d in spec.submodule_search_locations for p in pathlib.Path(d).glob("*.py"))
        else:
            files = [pathlib.Path(spec.origin)] if spec.origin else []
        for path in files:
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _point_numba_cache() -> None:
    if os.environ.get("AFFOSMC_NUMBA_CACHE_SALT") == "0":
        return  # the user opted out
    salt = _sources_hash()
    base = os.environ.get("NUMBA_CACHE_DIR")
    if not base or os.path.basename(os.path.normpath(base)) != salt:  # else a parent pointed it (bench)
        if not base:
            xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
            base = os.path.join(xdg, "affosmc", "numba")
        os.environ["NUMBA_CACHE_DIR"] = os.path.join(base, salt)
    numba = sys.modules.get("numba")
    if numba is not None:  # imported first: it has read the environment already
        numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_point_numba_cache()
