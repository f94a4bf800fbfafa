"""Which compiled accelerators a process uses: the one place that reads ``HIL_PURE_PYTHON``.

Every C extension of the project (setup.py) is optional and restates a pure-Python path bit for bit.
``HIL_PURE_PYTHON=1`` makes every module take its Python path (tests run both); an extension that was
not built is the same as one switched off.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

PURE_PYTHON_ENV = "HIL_PURE_PYTHON"


def pure_python() -> bool:
    """The environment asks for the pure-Python paths."""
    return bool(os.environ.get(PURE_PYTHON_ENV))


def load(name: str) -> ModuleType | None:
    """The compiled module ``name`` (e.g. ``"hil.amplifier._rl"``), or None: pure Python asked for, or
    the extension not built."""
    if pure_python():
        return None
    try:
        return importlib.import_module(name)
    except ImportError:
        return None
