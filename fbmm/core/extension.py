"""The loader of fbmm's native engine, the compiled module ``fbmm._engine`` (the only place that imports it).

The engine is C++17 on Pinocchio's C++ API, compiled against the headers of the ``pin`` wheel during
``pip install`` (scikit-build-core, CMake, nanobind). Loading it:

1. imports ``pinocchio`` first, so the pin wheel's ``libpinocchio_*`` and Boost libraries are already mapped;
2. imports the extension (a clear :class:`ImportError` that says how to build it if it is missing);
3. checks that the running ``pinocchio.__version__`` is the release whose headers built the extension:
   Pinocchio's C++ types have no stable ABI across releases, so any other pin is refused with an
   :class:`ImportError` naming both versions.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

from fbmm.errors import ConcurrentUseError, StateError

__all__ = ["available", "build_info", "engine"]

_MODULE = "fbmm._engine"
_BUILD_HINT = (
    "fbmm's native engine is compiled when fbmm is installed: `pip install .` or, in a checkout, `make venv` "
    "(it needs a C++17 compiler, CMake >= 3.18 and the Python headers)"
)
_engine: ModuleType | None = None


def _load() -> ModuleType:
    """Import pinocchio, then the extension, and check that both name the same Pinocchio release."""
    import pinocchio

    try:
        module = importlib.import_module(_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name != _MODULE:
            raise
        raise ImportError(f"{_MODULE} is not built. {_BUILD_HINT}.", name=_MODULE) from exc
    compiled = str(module.build_info()["pinocchio_version"])
    running = str(pinocchio.__version__)
    if compiled != running:
        raise ImportError(
            f"{_MODULE} was compiled against Pinocchio {compiled} but pinocchio {running} is installed; "
            f"install pin=={compiled} or rebuild fbmm against pin {running} ({_BUILD_HINT}).",
            name=_MODULE,
        )
    return module


def engine() -> ModuleType:
    """The native engine module, loaded and checked once per process.

    Returns:
        The ``fbmm._engine`` extension module.

    Raises:
        ImportError: the extension is not built, or the installed pin is not the release it was compiled
            against (the message names both versions).
    """
    global _engine
    if _engine is None:
        module = _load()
        module.set_error_types(StateError, ConcurrentUseError)  # the boundary's errors are fbmm's own types
        _engine = module
    return _engine


def available() -> bool:
    """Whether the native engine loads (built, and compiled against the installed pin)."""
    try:
        engine()
    except ImportError:
        return False
    return True


def build_info() -> dict[str, Any]:
    """What the native engine was compiled with.

    Returns:
        ``pinocchio_version``, ``eigen_version``, ``boost_version``, ``nanobind_version``, ``compiler_id``,
        ``compiler_version``, ``build_type``, ``cxx_flags`` and ``cxx_standard`` (the value of ``__cplusplus``).
    """
    return dict(engine().build_info())
