"""Fixtures of the memory tests: a fresh named memory that is always removed."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import pytest

from hil.memory import GlobalMemory, remove

_names = itertools.count()


@pytest.fixture
def mem_name() -> Iterator[str]:
    name = f"t{os.getpid()}-{next(_names)}"
    try:
        yield name
    finally:
        remove(name)


@pytest.fixture
def host(mem_name: str) -> Iterator[GlobalMemory]:
    with GlobalMemory.create(mem_name, axes=4, card_layout="scara") as mem:
        yield mem


@pytest.fixture
def uniq(mem_name: str) -> Iterator[GlobalMemory]:
    with GlobalMemory.create(mem_name, axes=3, card_layout="uniq") as mem:
        yield mem
