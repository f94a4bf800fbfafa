"""Helpers of the bus tests, imported by their own module name (``conftest`` is ambiguous across directories).

The ``start_bus`` and ``bus_name`` fixtures live in the root tests/conftest.py.
"""

from __future__ import annotations

from collections.abc import Callable

BusFactory = Callable[..., str]  # start_bus(*options, name=None) -> bus name
