"""Typed errors of the global memory, all under :class:`hil.errors.MemoryFault`.

    MemoryFault
     +-- BusError            address outside the 32K-word map, in an unmapped hole, or a misaligned
     |                       multi-word access (the VME BERR)
     +-- AccessError         a write to a field the other side owns, or to a read-only constant
     +-- FieldValueError     a value that does not fit the field (range, type, unknown enum name)
     +-- ArgumentError       an argument of the wrong type or value that is no address, field or
     |                       value (a count, a length, an offset, a timeout); also a TypeError
     +-- UnknownFieldError   a field or block name that the map does not declare
     +-- LayoutError         a memory file of the wrong size, magic or layout version
     +-- ConsistencyError    no consistent copy of a record could be read within the timeout
     +-- MemoryExistsError   create() of a name that already exists
     +-- MemoryNotFoundError open() of a name that does not exist
     +-- MapError            the address-map declaration itself is invalid (raised when a map is built)
"""

from __future__ import annotations

from hil.errors import MemoryFault

__all__ = [
    "AccessError",
    "ArgumentError",
    "BusError",
    "ConsistencyError",
    "FieldValueError",
    "LayoutError",
    "MapError",
    "MemoryExistsError",
    "MemoryFault",
    "MemoryNotFoundError",
    "UnknownFieldError",
]


class BusError(MemoryFault):
    """A bus cycle to an address that no register answers (outside the map, a hole, misaligned)."""

    def __init__(self, message: str, address: int | None = None) -> None:
        super().__init__(message)
        self.address = address


class AccessError(MemoryFault, PermissionError):
    """A write refused by the map: the field belongs to the other side, or is read-only."""


class FieldValueError(MemoryFault, ValueError):
    """A value that the field cannot hold."""


class ArgumentError(MemoryFault, TypeError):
    """An argument of the wrong type or out of its range (a count, a length, a timeout...); the
    memory is left as it was."""


class UnknownFieldError(MemoryFault, KeyError):
    """A name that the address map does not declare."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class LayoutError(MemoryFault):
    """A memory file that is not a global memory of this layout version."""


class ConsistencyError(MemoryFault, TimeoutError):
    """No copy of a record passed its checksum within the read timeout."""


class MemoryExistsError(MemoryFault, FileExistsError):
    """A memory of that name already exists."""


class MemoryNotFoundError(MemoryFault, FileNotFoundError):
    """No memory of that name exists."""


class MapError(MemoryFault):
    """The address-map declaration is inconsistent (overlap, misalignment, outside 32K words)."""
