"""Which of proxsuite's compiled builds ProxQP comes from: the reproducible one by default.

proxsuite ships three builds of its Python module (generic, AVX2, AVX-512) and imports
the widest one the CPU runs. The vectorised builds return solutions that differ in the
last bits from one solver object to the next on the same problems, by where the heap put
the solver's workspace (``python -m benchmarks.qp_floor --builds`` counts the distinct
solution sequences over fresh solvers). A closed-loop rollout of a clip near its balance
limit amplifies such bits into a different fall frame, so the same command printed
different per-seed ELRs from one process to the next. The generic build gives the same
bits every time, for a slower solve (same benchmark).

``$KUNGFUBOT_PROXSUITE_BUILD`` picks the build: ``generic`` (default), ``avx2``,
``avx512``, or ``auto`` (proxsuite's own choice). Only one build can live in a process:
whatever imports proxsuite first decides, so the project imports it only through
``load_proxqp`` (qpsolvers imports proxsuite too: ``wbc.qp`` calls ``load_proxqp`` before
importing qpsolvers). ``loaded_build`` says which build a process has.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import types

ENV = "KUNGFUBOT_PROXSUITE_BUILD"
BUILDS = {
    "generic": "proxsuite_pywrap",
    "avx2": "proxsuite_pywrap_avx2",
    "avx512": "proxsuite_pywrap_avx512",
}
DEFAULT_BUILD = "generic"


def load_proxqp() -> types.ModuleType:
    """proxsuite's ``proxqp`` module from the build ``$KUNGFUBOT_PROXSUITE_BUILD`` names,
    or from the build already loaded when proxsuite was imported before."""
    package = sys.modules.get("proxsuite")
    if package is None:
        choice = os.environ.get(ENV, DEFAULT_BUILD)
        if choice == "auto":
            package = importlib.import_module("proxsuite")
        elif choice in BUILDS:
            package = _import_build(BUILDS[choice])
        else:
            raise ValueError(f"${ENV}={choice!r}: expected one of {['auto', *BUILDS]}")
    return package.proxqp


def _import_build(module_name: str) -> types.ModuleType:
    """The proxsuite package with ``module_name`` as its implementation, without running
    the package's ``__init__`` (which would import the widest build first)."""
    spec = importlib.util.find_spec("proxsuite")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("proxsuite is not installed")
    os.environ.setdefault("KMP_DUPLICATE_LIB_OK", "True")  # as proxsuite's __init__ sets
    import numpy  # noqa: F401  (proxsuite imports it first, for its OpenMP linkage)

    package = types.ModuleType("proxsuite")
    package.__path__ = list(spec.submodule_search_locations)
    package.__file__ = spec.origin
    package.__spec__, package.__loader__ = spec, spec.loader  # (reloading it is not supported)
    sys.modules["proxsuite"] = package
    try:
        implementation = importlib.import_module(f"proxsuite.{module_name}")
    except BaseException:
        del sys.modules["proxsuite"]
        raise
    package._submodule = implementation
    package.__getattr__ = lambda name: getattr(implementation, name)  # as proxsuite's own
    package.__dir__ = lambda: dir(implementation)
    return package


def loaded_build() -> str | None:
    """The build this process imported ("generic", "avx2", "avx512"), None before any."""
    package = sys.modules.get("proxsuite")
    implementation = getattr(package, "_submodule", None) if package is not None else None
    if implementation is None:
        return None
    name = implementation.__name__.rpartition(".")[2]
    return next((build for build, module in BUILDS.items() if module == name), name)
