"""Fixtures of the card tests: real memories, real drives and cards (in-process or as processes), always stopped."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from card_helpers import BusFactory, Rig, unique

from hil.memory import GlobalMemory, remove


@pytest.fixture
def make_rig(start_bus: BusFactory) -> Iterator[Callable[..., Rig]]:
    """``make_rig(axes=1)``: a fresh memory (always removed) and an empty rig (always stopped) on a
    lock-step ``hil bus serve`` of its own (``clock="virtual"``: a python-can virtual bus, paced)."""
    rigs: list[Rig] = []

    def make(axes: int = 1, period: float = 1e-3, clock: str = "lockstep") -> Rig:
        name = unique("card")
        if clock == "lockstep":
            interface, channel = "hil", start_bus("--mode", "lockstep")
        else:
            interface, channel = "virtual", name
        rig = Rig(name, GlobalMemory.create(name, axes=axes, sample_period=period), interface, channel)
        rigs.append(rig)
        return rig

    try:
        yield make
    finally:
        for rig in rigs:
            try:
                rig.close()
            finally:
                rig.host.close()
                remove(rig.name)


@pytest.fixture
def memory_name() -> Iterator[str]:
    """A memory name that is removed after the test whatever happens."""
    name = unique("cm")
    try:
        yield name
    finally:
        remove(name)
