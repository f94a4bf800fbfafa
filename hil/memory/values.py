"""Raw and physical views of one field value, and the checks every write goes through."""

from __future__ import annotations

import logging
import math
from enum import IntEnum, IntFlag
from typing import Any

from hil.memory.addrmap import FieldInfo, is_address
from hil.memory.errors import ArgumentError, FieldValueError

log = logging.getLogger("hil.memory")
_WARNED: set[str] = set()


def note_unimplemented(path: str, f: FieldInfo, raw: Any) -> None:
    """Log a warning, once per field (or per value of it), when a write reaches something the map
    declares but hil does not implement (``not_implemented`` in the declaration). ``raw`` is the
    checked raw value written."""
    if f.not_implemented:
        hits = [(path, f.not_implemented)]
    else:
        todo = f.meta.not_implemented_values
        if not todo or type(raw) is not int:
            return
        if f.meta.kind == "flags":
            hits = [(f"{path} bit {bit:#06x}", why) for bit, why in todo.items() if raw & bit]
        else:
            hits = [(f"{path} = {raw}", todo[raw])] if raw in todo else []
    for key, why in hits:
        if key not in _WARNED:
            _WARNED.add(key)
            log.warning("write to %s, which is declared but not implemented: %s", key, why)


def forget_unimplemented_warnings() -> None:
    """Warn again about every not-implemented field (tests)."""
    _WARNED.clear()


def seconds_arg(what: str, value: object) -> float:
    """A timeout or a spin time: a finite number of seconds >= 0, else :class:`ArgumentError`."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < math.inf:
        raise ArgumentError(f"{what} must be a finite number of seconds >= 0, got {value!r}")
    return float(value)


def count_arg(what: str, value: object, hi: int) -> int:
    """A count, an index, a length or an offset: an integer 0..hi, else :class:`ArgumentError`."""
    if not is_address(value) or not 0 <= value <= hi:
        raise ArgumentError(f"{what} must be an integer 0..{hi}, got {value!r}")
    return int(value)


def default_raw(f: FieldInfo) -> int | bytes:
    return b"\0" * f.size if f.meta.kind == "str" else 0


def check_raw(path: str, f: FieldInfo, value: Any) -> int | bytes:
    """A raw value ready for ``struct``: ints range-checked, enum names/members, ASCII strings."""
    kind = f.meta.kind
    if kind == "str":
        if isinstance(value, str):
            try:
                value = value.encode("ascii")
            except UnicodeEncodeError:
                raise FieldValueError(f"{path}: {value!r} is not ASCII") from None
        if not isinstance(value, bytes | bytearray):
            raise FieldValueError(f"{path}: expected a string of at most {f.size} characters, got {value!r}")
        if len(value) > f.size:
            raise FieldValueError(f"{path}: {value!r} is longer than {f.size} characters")
        return bytes(value).ljust(f.size, b"\0")
    if isinstance(value, str) and kind in ("enum", "flags"):
        return _from_names(path, f, value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise FieldValueError(f"{path}: expected an integer, got {value!r}")
    value = int(value)
    lo, hi = f.raw_range
    if kind == "flags" and f.meta.enum is not None:
        if value & ~f.meta.flag_mask & 0xFFFF or not 0 <= value <= 0xFFFF:
            raise FieldValueError(f"{path}: {value:#06x} sets bits that {f.meta.enum.__name__} does not define")
        return value
    if not lo <= value <= hi:
        raise FieldValueError(f"{path}: {value} is outside {lo}..{hi}")
    return value


def _from_names(path: str, f: FieldInfo, text: str) -> int:
    e = f.meta.enum
    assert e is not None
    if f.meta.kind == "flags":
        total = 0
        for part in filter(None, (p.strip() for p in text.split("|"))):
            try:
                total |= int(e[part.upper()])
            except KeyError:
                raise FieldValueError(f"{path}: unknown flag {part!r}; known: {_names(e)}") from None
        return total
    try:
        return int(e[text.upper()])
    except KeyError:
        raise FieldValueError(f"{path}: unknown value {text!r}; known: {_names(e)}") from None


def _names(e: type[IntEnum] | type[IntFlag]) -> str:
    return ", ".join(str(m.name) for m in e)


def to_phys(f: FieldInfo, raw: Any) -> Any:
    """The physical (or named) view of a raw value."""
    kind = f.meta.kind
    if kind == "str":
        return bytes(raw).rstrip(b"\0").decode("ascii", errors="replace")
    if kind == "enum":
        assert f.meta.enum is not None
        try:
            return f.meta.enum(raw)
        except ValueError:
            return raw
    if kind == "flags":
        assert f.meta.enum is not None
        return f.meta.enum(raw)
    if kind == "bits":
        n = len(f.meta.bits)
        return {name: bool(raw >> (n - 1 - i) & 1) for i, name in enumerate(f.meta.bits)}
    if f.meta.scale != 1.0:
        return raw * f.meta.scale
    return raw


def from_phys(path: str, f: FieldInfo, value: Any) -> int | bytes:
    """The raw value for a physical one (rounded to the nearest step, then range-checked)."""
    if f.meta.kind in ("int", "uint") and f.meta.scale != 1.0:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldValueError(f"{path}: expected a number in {f.meta.unit or 'units'}, got {value!r}")
        if not math.isfinite(value):
            raise FieldValueError(f"{path}: {value!r} is not a finite number")
        raw = math.floor(value / f.meta.scale + 0.5)
        lo, hi = f.raw_range
        if not lo <= raw <= hi:
            raise FieldValueError(
                f"{path}: {value} {f.meta.unit} is outside {lo * f.meta.scale:g}..{hi * f.meta.scale:g} {f.meta.unit}"
            )
        return raw
    if f.meta.kind == "bits" and isinstance(value, dict):
        n = len(f.meta.bits)
        unknown = set(value) - set(f.meta.bits)
        if unknown:
            raise FieldValueError(f"{path}: unknown bits {sorted(unknown)}")
        return sum(1 << (n - 1 - i) for i, name in enumerate(f.meta.bits) if value.get(name))
    return check_raw(path, f, value)


def parse_text(path: str, f: FieldInfo, text: str, phys: bool) -> int | bytes:
    """A value typed on the command line: integers (0x.., -5), numbers with --phys, names, strings."""
    kind = f.meta.kind
    if kind == "str":
        return check_raw(path, f, text)
    try:
        number: int | float = int(text, 0)
    except ValueError:
        if kind in ("enum", "flags"):
            return check_raw(path, f, text)
        if not phys:
            unit = f.meta.unit or "units"
            raise FieldValueError(f"{path}: {text!r} is not an integer (give --phys for {unit})") from None
        try:
            number = float(text)
        except ValueError:
            raise FieldValueError(f"{path}: {text!r} is not a number") from None
    return from_phys(path, f, number) if phys else check_raw(path, f, number)


def show(f: FieldInfo, raw: Any) -> tuple[str, str]:
    """(raw text, physical text) for tables."""
    if f.meta.kind == "str":
        return bytes(raw).hex(), repr(to_phys(f, raw))
    width = 2 * f.size
    raw_text = f"{raw & ((1 << (8 * f.size)) - 1):#0{width + 2}x}" if f.meta.kind != "int" else str(raw)
    phys = to_phys(f, raw)
    if f.meta.kind == "bits":
        on = [k for k, v in phys.items() if v]
        return raw_text, "|".join(on) or "-"
    if f.meta.kind == "flags":
        return raw_text, "|".join(str(m.name) for m in type(phys) if m in phys and m) or "-"
    if f.meta.kind == "enum":
        return raw_text, getattr(phys, "name", str(phys))
    if f.meta.scale != 1.0:
        return raw_text, f"{phys:.6g} {f.meta.unit}"
    return (str(raw) if f.meta.kind == "uint" else raw_text), f"{phys} {f.meta.unit}".rstrip()
