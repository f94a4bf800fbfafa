"""The old name of :mod:`hil.host.transfer`, kept only for importers not yet moved (tests/card/*,
bench/card.py): import from ``hil.host.transfer`` (or ``from hil.host import download``) instead.

While this module exists, ``import hil.host.download`` binds the package attribute
``hil.host.download`` to it, so calling the module calls :func:`hil.host.transfer.download`.
Delete this file once nothing imports ``hil.host.download`` as a module.
"""

from __future__ import annotations

import sys
import types
from typing import Any

from hil.host.transfer import (
    DEFAULT_CHUNK,
    DownloadError,
    DownloadRefused,
    DownloadResult,
    DownloadTimeout,
    download,
    download_image,
    resolve_model_name,
)

__all__ = [
    "DEFAULT_CHUNK",
    "DownloadError",
    "DownloadRefused",
    "DownloadResult",
    "DownloadTimeout",
    "download",
    "download_image",
    "resolve_model_name",
]


class _CallableModule(types.ModuleType):
    def __call__(self, *args: Any, **kwargs: Any) -> DownloadResult:
        return download(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
