"""The old name of :mod:`hil.host.transfer`, kept only for importers not yet moved (tests/card/*,
bench/card.py): import from ``hil.host.transfer`` (or ``from hil.host import download``) instead.

Every name is looked up in :mod:`hil.host.transfer`. While this module exists, ``import
hil.host.download`` binds the package attribute ``hil.host.download`` to it, so calling the module
calls :func:`hil.host.transfer.download`. Delete this file once nothing imports it.
"""

from __future__ import annotations

import sys
import types
from typing import Any

from hil.host import transfer


def __getattr__(name: str) -> Any:
    return getattr(transfer, name)


class _CallableModule(types.ModuleType):
    def __call__(self, *args: Any, **kwargs: Any) -> transfer.DownloadResult:
        return transfer.download(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
