"""Which compiled accelerators a process uses: the one place that reads ``HIL_PURE_PYTHON``.

Every C extension of the project (setup.py) is optional and restates a pure-Python path bit for bit.
``HIL_PURE_PYTHON=1`` makes every module take its Python path (tests run both); a comma-separated list
of extensions (``HIL_PURE_PYTHON=hil.uniq._fast``) switches off those alone. An extension that was not
built is the same as one switched off.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

PURE_PYTHON_ENV = "HIL_PURE_PYTHON"


def pure_python(name: str | None = None) -> bool:
    """The environment asks for the pure-Python paths: all of them, or extension ``name``'s."""
    value = os.environ.get(PURE_PYTHON_ENV, "")
    if not value or value == "0":
        return False
    names = {part.strip() for part in value.split(",")}
    if all("." in part for part in names):  # dotted module names: those alone
        return name in names
    return True


def load(name: str) -> ModuleType | None:
    """The compiled module ``name`` (e.g. ``"hil.amplifier._rl"``), or None: pure Python asked for, or
    the extension not built."""
    if pure_python(name):
        return None
    try:
        return importlib.import_module(name)
    except ImportError:
        return None
