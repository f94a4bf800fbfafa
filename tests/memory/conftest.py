"""Fixtures of the memory tests: a fresh memory on the name tests/conftest.py's ``mem_name`` gives."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from hil.memory import GlobalMemory


@pytest.fixture
def host(mem_name: str) -> Iterator[GlobalMemory]:
    with GlobalMemory.create(mem_name, axes=4, card_layout="scara") as mem:
        yield mem


@pytest.fixture
def uniq(mem_name: str) -> Iterator[GlobalMemory]:
    with GlobalMemory.create(mem_name, axes=3, card_layout="uniq") as mem:
        yield mem
