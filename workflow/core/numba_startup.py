"""numba's start-up for the compiled kernels (imported by :mod:`workflow.core.sgm_kernels`
before anything takes ``njit`` from numba): numba imported without the scipy it does not need
here, and, on the numba release they were checked on, two patches that make loading kernels
from numba's cache cheaper (docs/planefill.md, "Seventh round"). Nothing here changes what a
kernel computes; ``tests/test_sgm_kernels.py`` holds the release check.
"""

from __future__ import annotations

import sys
import threading


def _import_numba_without_scipy():
    """Import numba without the scipy.linalg it imports to probe for BLAS (a fixed start-up
    cost of every matching command: ~0.16 s idle, more than numba's own import). numba then
    uses its own inner product in np.correlate / np.convolve; np.dot and np.linalg in jitted
    code still import scipy when they are compiled. Only in a process with one thread (the
    block is process-wide) and where nothing has imported either yet.

    numba also imports scipy itself, only to check its version: blocked too (~0.05 s of a
    loaded machine's start-up). (yaml, which numba imports to read a ``.numba_config.yaml``,
    is left out by ``workflow stereo`` where no such file exists: a file test, not core's.)"""
    if ("numba" in sys.modules or "scipy.linalg" in sys.modules
            or threading.active_count() > 1):
        return
    blocked = ["scipy.linalg"]                  # "import scipy.linalg" raises ImportError
    if "scipy" not in sys.modules:
        blocked.append("scipy")
    for name in blocked:
        sys.modules[name] = None
    try:
        import numba
        import numba.np.arraymath  # noqa: F401  (the probe; else run at the first compile)
    finally:
        for name in blocked:
            if name in sys.modules and sys.modules[name] is None:
                del sys.modules[name]


def _load_cached_kernels_without_refresh():
    """Load a kernel from numba's cache without first filling numba's typing and lowering
    registries (``BaseContext.refresh``: importing and installing every implementation numba
    has, about 250 templates), which machine code read from the cache does not use: that
    refresh was two thirds of the first cached kernel's load (0.18-0.20 CPU s idle, then
    0.10-0.13 s). The cache is read as numba reads it, after the memory runtime's symbols
    are registered (the one thing of the refresh the loaded code needs). A miss or any error
    goes to numba's own load, which refreshes; a compilation refreshes by itself. (The
    environments of some cached kernels import ``numba.np.arraymath``, whose probe for BLAS
    would import scipy.linalg: it is imported above, with scipy blocked.)"""
    from numba.core import caching
    from numba.core.runtime import nrt

    own = caching.Cache.load_overload
    if getattr(own, "without_refresh", False):
        return

    def load_overload(self, sig, target_context):
        try:
            nrt.rtsys.initialize(target_context)
            with self._guard_against_spurious_io_errors():
                cres = self._load_overload(sig, target_context)
        except Exception:  # noqa: BLE001  (numba's own load below says what is wrong)
            cres = None
        return cres if cres is not None else own(self, sig, target_context)

    load_overload.without_refresh = True
    caching.Cache.load_overload = load_overload


def _defined_symbols_on_demand():
    """numba's JIT engine answers "is symbol X defined?" from a set of every function and
    global defined by the modules it was given, which it builds by walking each module
    through llvmlite, one foreign call per function and attribute: for the shared modules of
    the 17 kernels a plane-fill command loads from the cache that walk was 0.12-0.19 s (a
    loaded machine's start-up; 35 modules, 643 names), to answer a few dozen questions (the
    entry points and the unresolved references). Here the engine keeps the modules and looks
    a name up in them when asked (LLVM's own symbol table): the same answers, for the names
    that are asked about."""
    from numba.core import codegen

    engine = codegen.JitEngine
    if getattr(engine, "symbols_on_demand", False):
        return

    def _load_defined_symbols(self, mod):
        self.__dict__.setdefault("_modules_to_ask", []).append(mod)

    def is_symbol_defined(self, name):
        if name in self._defined_symbols:
            return True
        for mod in self.__dict__.get("_modules_to_ask", ()):
            for get in (mod.get_function, mod.get_global_variable):
                try:
                    gv = get(name)
                except NameError:
                    continue
                if not gv.is_declaration:
                    self._defined_symbols.add(name)     # defined once, defined for good
                    return True
        return False

    engine._load_defined_symbols = _load_defined_symbols
    engine.is_symbol_defined = is_symbol_defined
    engine.symbols_on_demand = True


#: the numba release the two start-up patches above were checked on (byte-identical outputs,
#: tests/test_fill_behind.py, docs/planefill.md "Seventh round"); they reach into numba's
#: internals (Cache.load_overload, JitEngine), so any other release runs numba unpatched,
#: a little slower to start and otherwise the same
PATCHED_NUMBA = "0.68.1"

_import_numba_without_scipy()
import numba  # already imported above, unless this process had threads running

if numba.__version__ == PATCHED_NUMBA:
    _load_cached_kernels_without_refresh()
    _defined_symbols_on_demand()
