"""How the per-sample kernels are compiled: ``@kernel`` for every step that allocates nothing.

numba keeps a reference count on every array a compiled function binds (an argument, a view, a
tuple member) and counts it up and down with atomic instructions; its pruning pass removes the
pairs only in short, straight code, so in a branchy step with loops most of them stay. Measured on
this project's closed loop (perf, 2 ms sample sets): about 30 % of the controller step's and of the
plant's time went into those atomic increments and decrements. A kernel that allocates nothing needs
no counting (its caller keeps every array alive for the whole call), so ``kernel`` compiles it
without numba's runtime (``_nrt``: an array view or a tuple of arrays is then plain data), with
numpy's error model (a float division by zero gives inf/nan as numpy does, instead of a check and
a raised exception; the results are otherwise the same to the bit) and cached (``cache``; the
cache folder is salted by the kernel sources, see ``affosmc``).

A kernel may call other kernels and plain ``@njit`` functions; it must not create an array
(``np.empty``, ``np.zeros``, ``.copy()``, fancy indexing): numba refuses to compile that without
its runtime, so the rule is checked at the first compile. Drivers that allocate their scratch
arrays (``emulator.closed_loop.closed_loop``) stay plain ``@njit`` and call a kernel for the loop.
"""

from numba import njit

# ``_nrt`` is numba's switch for its runtime; numba's type stubs do not list it.
#: ``@kernel``: numba.njit for a no-allocation step (see the module docstring).
kernel = njit(cache=True, error_model="numpy", _nrt=False)  # type: ignore[call-overload]
#: ``@inline_kernel``: the same, inlined into its callers by numba (``inline="always"``).
inline_kernel = njit(cache=True, error_model="numpy", _nrt=False, inline="always")  # type: ignore[call-overload]
