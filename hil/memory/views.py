"""Typed views of placed blocks: snapshots, the base view, the physical view and the plain header view.

A view is built once per block and memory (:meth:`GlobalMemory.view`); field names are attributes
holding raw values, ``view.phys`` converts, ``view.read()`` returns a :class:`Snapshot` (a named
tuple of the raw values with ``.phys``). Checksummed records are :class:`hil.memory.records.RecordView`;
:func:`hil.memory.windows.view_class` adds a property per field to either kind.
"""

from __future__ import annotations

import struct
from collections import namedtuple
from typing import Any, Protocol

from hil.memory.addrmap import BlockSpec, FieldInfo, Placement
from hil.memory.errors import AccessError, UnknownFieldError
from hil.memory.values import check_raw, from_phys, note_unimplemented, to_phys


class MemoryHost(Protocol):
    """What a view needs from the memory that holds it (:class:`hil.memory.GlobalMemory`)."""

    @property
    def mapping(self) -> Any:  #: the mmap of the whole memory
        ...

    def why_not_writable(self, place: Placement, f: FieldInfo | None = None) -> str | None: ...

    def doorbell_wake(self, byte_offset: int) -> None: ...

    def doorbell_wait(self, byte_offset: int, expected: int, timeout: float) -> None: ...

    def read_word(self, address: int) -> int: ...

    def view(self, block_path: str) -> Any: ...


# ------------------------------------------------------------------------------------------------
# Snapshots


class Snapshot(tuple[Any, ...]):
    """A consistent copy of a block: raw values by name; ``.phys`` gives the physical view."""

    __slots__ = ()
    _spec: BlockSpec
    _phys_cls: Any

    def __getattr__(self, name: str) -> Any:  # for mypy: generated subclasses define the fields
        raise AttributeError(name)

    @property
    def phys(self) -> Any:
        """The same values in physical units (enums as members, bits as dicts, strings as str)."""
        return self._phys_cls._make(to_phys(f, v) for f, v in zip(self._spec.value_fields, self, strict=True))


_SNAPSHOT_CLASSES: dict[int, type[Snapshot]] = {}


def snapshot_class(spec: BlockSpec) -> type[Snapshot]:
    key = id(spec)
    cls = _SNAPSHOT_CLASSES.get(key)
    if cls is None:
        names = [f.name for f in spec.value_fields]
        base = namedtuple(f"{spec.name}_raw", names)  # type: ignore[misc]
        phys = namedtuple(f"{spec.name}_phys", names)  # type: ignore[misc]
        cls = type(f"{spec.name.title().replace('_', '')}Snapshot", (base, Snapshot),
                   {"__slots__": (), "_spec": spec, "_phys_cls": phys})
        _SNAPSHOT_CLASSES[key] = cls
    return cls


# ------------------------------------------------------------------------------------------------
# Block views


class BlockView:
    """Typed access to one placed block. Field names are attributes (raw values)."""

    __slots__ = ("_a", "_b", "_fields", "_index", "_mem", "_mm", "_place", "_snap", "_spec", "_unpack",
                 "_why_not", "retries")

    def __init__(self, mem: MemoryHost, place: Placement) -> None:
        object.__setattr__(self, "_mem", mem)
        object.__setattr__(self, "_place", place)
        object.__setattr__(self, "_spec", place.block)
        object.__setattr__(self, "_mm", mem.mapping)
        object.__setattr__(self, "_a", 2 * place.base)
        object.__setattr__(self, "_b", 2 * place.base + place.block.size)
        object.__setattr__(self, "_index", place.block.index)
        object.__setattr__(self, "_fields", {f.name: f for f in place.block.value_fields})
        object.__setattr__(self, "_why_not", mem.why_not_writable(place))
        object.__setattr__(self, "retries", 0)
        object.__setattr__(self, "_snap", snapshot_class(place.block))
        object.__setattr__(self, "_unpack", place.block.codec.unpack)

    # typing aids: generated subclasses define a property per field
    def __getattr__(self, name: str) -> Any:
        raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self._fields or name == "retries":
            object.__setattr__(self, name, value)
        else:
            raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}")

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self._place.path} at {self._place.base:#06x}>"

    @property
    def path(self) -> str:
        return self._place.path

    @property
    def address(self) -> int:
        """Word address of the block."""
        return self._place.base

    @property
    def spec(self) -> BlockSpec:
        return self._spec

    @property
    def writable(self) -> bool:
        return self._why_not is None

    @property
    def phys(self) -> PhysView:
        """Physical view: ``view.phys.dac_code`` in volts; assigning converts and checks."""
        return PhysView(self)

    def info(self, name: str) -> FieldInfo:
        try:
            return self._fields[name]
        except (KeyError, TypeError):  # TypeError: an unhashable "name"
            raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}") from None

    def values(self) -> tuple[Any, ...]:
        """Raw values of a consistent copy, as a plain tuple (fastest)."""
        raise NotImplementedError

    def read(self) -> Snapshot:
        """A consistent snapshot of the whole block."""
        return self._snap._make(self.values())

    def get(self, name: str) -> Any:
        return self.values()[self._index_of(name)]

    def get_phys(self, name: str) -> Any:
        return to_phys(self.info(name), self.get(name))

    def write(self, **fields: Any) -> None:
        """Write raw values of several fields at once (one consistent update)."""
        raise NotImplementedError

    def write_phys(self, **fields: Any) -> None:
        """Write physical values (converted, rounded and range-checked first)."""
        raw = {k: from_phys(f"{self._place.path}.{k}", self.info(k), v) for k, v in fields.items()}
        self.write(**raw)

    def _index_of(self, name: str) -> int:
        try:
            return self._index[name]
        except (KeyError, TypeError):  # TypeError: an unhashable "name"
            raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}") from None

    def _checked(self, fields: dict[str, Any]) -> dict[str, Any]:
        """Every value checked (side, name, range, enum names, ASCII): {field name: raw value}.

        Nothing is written here: the caller stores all of them or, on the first error, none."""
        if self._why_not is not None:
            raise AccessError(self._why_not)
        out: dict[str, Any] = {}
        for k, v in fields.items():
            self._index_of(k)  # UnknownFieldError for a name the block does not declare
            if k == "seq":
                raise AccessError(f"{self._place.path}.seq is kept by the consistency protocol")
            out[k] = check_raw(f"{self._place.path}.{k}", self._fields[k], v)
        for k, raw in out.items():
            note_unimplemented(f"{self._place.path}.{k}", self._fields[k], raw)
        return out


class PhysView:
    """``view.phys.NAME`` reads a physical value, ``view.phys.NAME = x`` writes one."""

    __slots__ = ("_view",)

    def __init__(self, view: BlockView) -> None:
        object.__setattr__(self, "_view", view)

    def __getattr__(self, name: str) -> Any:
        return self._view.get_phys(name)

    def __setattr__(self, name: str, value: Any) -> None:
        self._view.write_phys(**{name: value})

    def read(self) -> Any:
        return self._view.read().phys


class PlainView(BlockView):
    """A block of independent words (the header): constants and single-word registers."""

    __slots__ = ()

    def values(self) -> tuple[Any, ...]:
        return self._spec.codec.unpack_from(self._mm, self._a)

    def write(self, **fields: Any) -> None:
        place = self._place
        checked: list[tuple[FieldInfo, Any]] = []
        for k, v in fields.items():
            f = self.info(k)
            why = self._mem.why_not_writable(place, f)
            if why is not None:
                raise AccessError(why)
            checked.append((f, check_raw(f"{place.path}.{k}", f, v)))
        for f, v in checked:
            note_unimplemented(f"{place.path}.{f.name}", f, v)
            struct.pack_into("<" + f.fmt, self._mm, self._a + f.offset, v)
