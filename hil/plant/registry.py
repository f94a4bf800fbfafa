"""Plant models by name: the CLI's ``--model`` choices come from here, never from a second list.

Third-party models register through the ``hil.plant_models`` entry-point group (an entry point
names a factory ``(payload: float | None) -> Model``) or with :func:`register`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from importlib.metadata import entry_points

from hil.errors import ConfigError
from hil.plant.model import Model
from hil.plant.scara import Scara
from hil.plant.uniq import Uniq

ENTRY_POINT_GROUP = "hil.plant_models"

ModelFactory = Callable[..., Model]

_MODELS: dict[str, ModelFactory] = {}
_loaded_entry_points = False


def register(name: str, factory: ModelFactory) -> ModelFactory:
    """Register ``factory`` under ``name``; a name can be registered once."""
    if name in _MODELS:
        raise ConfigError(f"plant model {name!r} is already registered")
    _MODELS[name] = factory
    return factory


def _load_entry_points() -> None:
    global _loaded_entry_points
    if _loaded_entry_points:
        return
    _loaded_entry_points = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in _MODELS:
            register(ep.name, ep.load())


def names() -> list[str]:
    _load_entry_points()
    return sorted(_MODELS)


def create(name: str, *, payload: float | None = None, rotor_inertia: Sequence[float] | None = None) -> Model:
    """A fresh model by registry name, with an optional payload (kg) and motor-side rotor inertia per
    joint (kg*m^2, reflected through the gears) instead of its defaults."""
    _load_entry_points()
    try:
        factory = _MODELS[name]
    except KeyError:
        raise ConfigError(f"unknown plant model {name!r}; known models: {', '.join(names())}") from None
    if payload is not None and not payload >= 0.0:
        raise ConfigError(f"payload must be >= 0 kg, got {payload}")
    if rotor_inertia is None:
        return factory(payload=payload)
    model = factory(payload=payload)
    if len(rotor_inertia) != model.n or any(not j >= 0.0 for j in rotor_inertia):
        raise ConfigError(f"rotor inertia: {model.n} values >= 0 kg*m^2 for {model.describe()}, "
                          f"got {list(rotor_inertia)}")
    return factory(payload=payload, rotor_inertia=rotor_inertia)


register("scara", Scara)
register("uniq", Uniq)
