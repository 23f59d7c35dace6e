"""numba, as every compiled loop of telerecon uses it: ``from telerecon.jit import njit``.

numba's own ``njit``, after one change to how a kernel is loaded from numba's
disk cache.  Before loading a cached kernel numba refreshes its compiler: it
imports every module that implements a type or an operation and installs their
typing and lowering registries, about 0.1 s of a ``telerecon run`` that takes
about 1 s (``benchmarks/startup.py``), which only compiling needs.  Loading
needs the machine code, its environment and numba's runtime (NRT, which the
loops allocate with); so a cached kernel is loaded after initialising only the
runtime.  A kernel that is not in the cache (or does not load) is compiled as
numba always does, and numba's compiler then refreshes itself first
(``CompilerBase.__init__``), so nothing it compiles misses a registry.  The
loaded code is the same machine code either way: the numbers do not change
(tests/test_jit.py).

If this numba's cache does not have the methods relied on here, nothing is
changed and numba loads as it always does (:data:`LEAN_LOADING` is then False).
"""

from __future__ import annotations

from numba import njit
from numba.core import caching
from numba.core.runtime import nrt

__all__ = ["LEAN_LOADING", "njit"]

_cache = getattr(caching, "Cache", None)
#: numba's own way to load a cached kernel (refresh the compiler, then load)
NUMBA_LOAD = getattr(_cache, "load_overload", None)
NUMBA_LOAD = getattr(NUMBA_LOAD, "_telerecon_full", NUMBA_LOAD)  # on a re-import


def _install() -> bool:
    needs = ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")
    if not all(hasattr(_cache, a) for a in needs):
        return False
    full = NUMBA_LOAD

    def load_overload(self, sig, target_context):
        # the runtime is what a loaded kernel calls into (allocation, reference counts)
        nrt.rtsys.initialize(target_context)
        try:
            with self._guard_against_spurious_io_errors():
                return self._load_overload(sig, target_context)
        except Exception:  # noqa: BLE001 - a kernel that needs more than the runtime to load
            return full(self, sig, target_context)

    load_overload._telerecon_full = full
    load_overload.__doc__ = full.__doc__
    _cache.load_overload = load_overload
    return True


#: whether cached kernels load without refreshing numba's compiler (see the module's text)
LEAN_LOADING: bool = _install()
