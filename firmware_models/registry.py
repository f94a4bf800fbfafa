"""Firmware models found by name, through one list: the ``hil.firmware_models`` entry point group.

The built-in models are declared there in hil's own ``pyproject.toml``, exactly as a third party
declares its models; nothing registers itself on import. A package declares, in its
``pyproject.toml``::

    [project.entry-points."hil.firmware_models"]
    my_law = "my_package.my_module:MyLawModel"

where ``MyLawModel`` subclasses :class:`firmware_models.base.FirmwareModel` and its ``name`` is the
entry point's name. Entry points are loaded the first time a name is looked up or listed.
:meth:`Registry.register` adds a class by hand (tests, interactive use); a second, different class
under a name already taken is refused with :class:`DuplicateModelError`, the same class met twice
is not a duplicate. A plugin that fails to import is skipped with a warning so one broken package
does not stop every card.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from importlib.metadata import entry_points
from typing import TypeVar

from firmware_models.base import FirmwareModel
from firmware_models.errors import DuplicateModelError, UnknownModelError

ENTRY_POINT_GROUP = "hil.firmware_models"

M = TypeVar("M", bound=type[FirmwareModel])


class Registry:
    """Model classes keyed by ``name``."""

    def __init__(self, group: str | None = ENTRY_POINT_GROUP) -> None:
        self._models: dict[str, type[FirmwareModel]] = {}
        self._group = group
        self._loaded = group is None

    def register(self, cls: M) -> M:
        """Add a model class (usable as a decorator). Rejects a different class under a taken name."""
        if not (isinstance(cls, type) and issubclass(cls, FirmwareModel)):
            raise TypeError(f"{cls!r} is not a FirmwareModel subclass")
        name = cls.name
        existing = self._models.get(name)
        if existing is not None and existing is not cls:
            raise DuplicateModelError(
                f"firmware model {name!r} is already registered by {existing.__module__}.{existing.__qualname__}; "
                f"refusing {cls.__module__}.{cls.__qualname__}"
            )
        self._models[name] = cls
        return cls

    def _load_entry_points(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        assert self._group is not None
        for ep in entry_points(group=self._group):
            try:
                cls = ep.load()
            except Exception as exc:  # a broken plugin must not stop the card
                warnings.warn(f"firmware model entry point {ep.name!r} ({ep.value}) failed: {exc}", stacklevel=2)
                continue
            if not (isinstance(cls, type) and issubclass(cls, FirmwareModel)):
                warnings.warn(f"firmware model entry point {ep.name!r} is not a FirmwareModel subclass", stacklevel=2)
                continue
            if cls.name != ep.name:
                warnings.warn(
                    f"firmware model entry point {ep.name!r} names a model called {cls.name!r}; skipped", stacklevel=2
                )
                continue
            self.register(cls)

    def get(self, name: str) -> type[FirmwareModel]:
        self._load_entry_points()
        try:
            return self._models[name]
        except KeyError:
            known = ", ".join(sorted(self._models)) or "none"
            raise UnknownModelError(f"unknown firmware model {name!r} (installed: {known})") from None

    def names(self) -> list[str]:
        self._load_entry_points()
        return sorted(self._models)

    def __contains__(self, name: object) -> bool:
        self._load_entry_points()
        return name in self._models

    def __iter__(self) -> Iterator[type[FirmwareModel]]:
        self._load_entry_points()
        return iter([self._models[n] for n in sorted(self._models)])


#: the registry of the installed models: the entry point group's
REGISTRY = Registry()


def get_model(name: str) -> type[FirmwareModel]:
    """The installed model class called ``name`` (UnknownModelError otherwise)."""
    return REGISTRY.get(name)


def model_names() -> list[str]:
    """Every installed model's name, sorted: CLI choices come from here."""
    return REGISTRY.names()
