"""The checksummed record protocol: ``seq (u32) | fields | crc (u32)``, and its fast codecs.

A writer composes the whole record privately (seq + 1, fields, CRC-32 of what precedes it) and
copies it into the mapping with one slice assignment; a reader copies it out with one slice and
accepts the copy only when ``crc32(copy) == RESIDUE`` (docs/memory.md, "Consistency").

The per-sample writes go through methods generated once per block layout by :func:`record_methods`
(as :func:`collections.namedtuple` and :mod:`dataclasses` generate theirs): each field is a keyword
parameter, checked with one inline range test against the limits the declaration gives, then the
values are packed with the block's precompiled ``struct``. Anything the inline tests do not accept
(an enum name, an enum member, a ``str``, a bool, an unknown field, a value out of range) goes the
general path, :meth:`RecordView._write_checked`, which gives exactly the old answers and errors.
"""

from __future__ import annotations

import itertools
import struct
import time
import zlib
from collections.abc import Callable, Sequence
from typing import Any

from hil import compiled
from hil.memory.addrmap import BlockSpec, FieldInfo, Placement
from hil.memory.errors import AccessError, ConsistencyError, FieldValueError, MapError
from hil.memory.values import check_raw, count_arg, default_raw, note_unimplemented, seconds_arg
from hil.memory.views import BlockView, MemoryHost, Snapshot

_crc32 = zlib.crc32
_U32 = struct.Struct("<I")
_tuple_new = tuple.__new__
MASK32 = 0xFFFFFFFF
#: CRC-32 of any record followed by its own little-endian CRC: one crc32() call checks a copy
RESIDUE = _crc32(b"\0\0\0\0" + _U32.pack(_crc32(b"\0\0\0\0")))
READ_TIMEOUT = 0.05  #: give up on a record that never checks after this long (s)
#: between rounds of failed copies the reader sleeps, not yields: sched_yield() gives the core only to
#: a process of the same real-time priority, so a real-time card spinning on a record its normal-priority
#: host was preempted in the middle of writing would keep the host from ever finishing it
RETRY_SLEEP = 50e-6
#: hil/memory/_frame.c: RecordWriter.store's Python path in one call (None: not built, or HIL_PURE_PYTHON)
_frame = compiled.load("hil.memory._frame")


class RecordView(BlockView):
    """A checksummed record: consistent reads and writes (seq | fields | crc32)."""

    __slots__ = ("_cache",)

    def __init__(self, mem: MemoryHost, place: Placement) -> None:
        super().__init__(mem, place)
        # [the last copy that passed its check, its snapshot]: a list, so the hot path updates it
        # with item stores rather than object.__setattr__
        object.__setattr__(self, "_cache", [b"", None])

    # ---- reading -------------------------------------------------------------------------------

    def read(self) -> Snapshot:
        """A consistent snapshot: a fresh copy, accepted when its CRC checks (or when it is byte
        for byte the copy accepted last time, which needs no second check)."""
        buf = self._mm[self._a : self._b]
        cache = self._cache
        if buf == cache[0]:
            return cache[1]
        if _crc32(buf) == RESIDUE:
            cache[1] = snap = _tuple_new(self._snap, self._unpack(buf))
            cache[0] = buf
            return snap
        return _tuple_new(self._snap, self._values_slow())

    values = read  # the snapshot is a tuple of the raw values

    def written(self) -> bool:
        """Whether the words hold a whole record now (its CRC checks), without waiting: False for one torn
        mid-write (its writer killed, or a raw write), which :meth:`read` would retry until its timeout."""
        return _crc32(self._mm[self._a : self._b]) == RESIDUE

    def read_fresh(self) -> Snapshot:
        """:meth:`read` without the unchanged-copy shortcut: every copy CRC-checked (benchmarks)."""
        buf = self._mm[self._a : self._b]
        if _crc32(buf) == RESIDUE:
            return _tuple_new(self._snap, self._unpack(buf))
        return _tuple_new(self._snap, self._values_slow())

    def _values_slow(self) -> tuple[Any, ...]:
        mm, a, b, codec = self._mm, self._a, self._b, self._spec.codec
        deadline = time.monotonic() + READ_TIMEOUT
        tries = 0
        while True:
            tries += 1
            object.__setattr__(self, "retries", self.retries + 1)
            buf = mm[a:b]
            if _crc32(buf) == RESIDUE:
                return codec.unpack(buf)
            if tries % 32 == 0:
                if time.monotonic() > deadline:
                    raise ConsistencyError(
                        f"{self._place.path}: no copy passed its checksum in {READ_TIMEOUT * 1000:.0f} ms "
                        "(the writer died mid-write, or a raw write bypassed the protocol)"
                    )
                time.sleep(RETRY_SLEEP)

    @property
    def seq(self) -> int:
        return int(self.read().seq)

    def read_unchecked(self) -> tuple[Any, ...]:
        """Raw values read field by field with word bus cycles and NO consistency check.

        This is what a reader that bypasses the protocol would see; tests use it to show tearing.
        """
        read_word = self._mem.read_word
        base = self._place.base
        out = []
        for f in self._spec.value_fields:
            words = [read_word(base + f.offset // 2 + i) for i in range(f.words)]
            raw = b"".join(x.to_bytes(2, "little") for x in words)
            out.append(struct.unpack("<" + f.fmt, raw)[0])
        return tuple(out)

    # ---- writing -------------------------------------------------------------------------------
    # write() and overwrite() are generated per layout (record_methods); these are the general paths

    def write(self, **fields: Any) -> None:
        """Write raw values of several fields at once (read-modify-write, one consistent update)."""
        self._write_checked(fields, keep=True)

    def overwrite(self, **fields: Any) -> None:
        """Write the given fields and zero/empty all others, without reading the record first."""
        self._write_checked(fields, keep=False)

    def update(self, **fields: Any) -> None:
        """The same as :meth:`write`: named fields, the others kept."""
        self.write(**fields)

    def write_quiet(self, **fields: Any) -> None:
        """:meth:`write` without waking the record's waiters (a mailbox's ack: no one waits for it)."""
        changes = self._checked(fields)
        self.store(self.read()._replace(**changes), wake=False)

    def _write_checked(self, fields: dict[str, Any], keep: bool) -> None:
        changes = self._checked(fields)
        if keep:
            base = self.read()
        else:
            base = self._snap._make(default_raw(f) for f in self._spec.value_fields)._replace(seq=self.seq_word())
        self.store(base._replace(**changes))

    def store(self, snapshot: Snapshot, wake: bool = True) -> None:
        """Store a snapshot's raw values, UNCHECKED, as the record's next copy (its seq + 1, a fresh
        CRC). The checked writes end here; so does a bus cycle's read-modify-write of one word."""
        self._mm[self._a : self._b] = self._copy_of(snapshot)
        if wake and self._spec.decl.doorbell:
            self._mem.doorbell_wake(self._a)

    def _copy_of(self, snapshot: Snapshot) -> bytes:
        body = self._spec.body.pack(*snapshot._replace(seq=(snapshot.seq + 1) & MASK32))
        return body + _U32.pack(_crc32(body))

    def encode(self, **fields: Any) -> bytes:
        """The bytes a write of ``fields`` would store (for bus-cycle-level tests)."""
        return self._copy_of(self.read()._replace(**self._checked(fields)))

    def seq_word(self) -> int:
        """The live seq word, read without the consistency check (a doorbell's change detector)."""
        return int(_U32.unpack_from(self._mm, self._a)[0])

    def sleep_while(self, seq: int, timeout: float) -> None:
        """Sleep (futex) at most ``timeout`` s while the seq word still reads ``seq``; may return early."""
        self._mem.doorbell_wait(self._a, count_arg("seq", seq, MASK32), seconds_arg("timeout", timeout))

    def wait_change(self, seq: int, timeout: float) -> bool:
        """Sleep until the record's seq differs from ``seq`` (doorbell records wake waiters)."""
        seq = count_arg("seq", seq, MASK32)
        deadline = time.monotonic() + seconds_arg("timeout", timeout)
        while True:
            now_seq = _U32.unpack_from(self._mm, self._a)[0]
            if now_seq != seq:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._mem.doorbell_wait(self._a, now_seq, remaining)


# ------------------------------------------------------------------------------------------------
# Several records read as one


def _empty_copy(spec: BlockSpec) -> bytes:
    """A whole record of zero bytes and its CRC: any record of that length leaves crc32 the same residue."""
    body = bytes(spec.body.size)
    return body + _U32.pack(_crc32(body))


class RecordGroup:
    """Several records read together each sample: one copy of each, one CRC-32 over the copies laid end
    to end, one unpack of all of them (a card's commands and its neighbours' exchange entries).

    :meth:`read` gives one flat tuple: each record's raw values (seq first, the CRC left out, as in a
    :class:`Snapshot`) one after the other; record ``i``'s field ``name`` is at
    ``offsets[i] + spec.index[name]``. CRC-32 is affine, so a whole record brings the register back to
    the same state whatever it holds: the CRC of whole records end to end is a constant of their lengths
    (:attr:`residue`). When the copies do not give it, each record is read alone through
    :meth:`RecordView.read` (retries, then :class:`ConsistencyError`): a record that fails its own CRC is
    refused exactly as there. Copies byte for byte those accepted last time return the same tuple.
    """

    __slots__ = ("_last", "_mm", "_spans", "_unpack", "_views", "offsets", "residue")

    def __init__(self, views: Sequence[RecordView]) -> None:
        if not views or any(not v._spec.consistent for v in views):
            raise MapError("a record group holds one checksummed record or more")
        if any(v._mm is not views[0]._mm for v in views):
            raise MapError("a record group's records are in one memory")
        self._views = tuple(views)
        self._mm = views[0]._mm
        self._spans = tuple(slice(v._a, v._b) for v in views)
        # each record's read format ("<" + fields + "4x": the CRC skipped), end to end
        self._unpack = struct.Struct("<" + "".join(v._spec.codec.format[1:] for v in views)).unpack
        offsets, at = [], 0
        for v in views:
            offsets.append(at)
            at += len(v._spec.value_fields)  # seq and the fields (the CRC is not among them)
        self.offsets = tuple(offsets)
        self.residue = _crc32(b"".join(_empty_copy(v._spec) for v in views))
        self._last: tuple[bytes, tuple[Any, ...]] = (b"", ())

    def read(self) -> tuple[Any, ...]:
        """The raw values of every record, from copies that check (see the class docstring)."""
        # map over the bound __getitem__: the slices are copied in C, no Python frame per record
        buf = b"".join(map(self._mm.__getitem__, self._spans))
        last = self._last
        if buf == last[0]:
            return last[1]
        if _crc32(buf) == self.residue:
            values = self._unpack(buf)
            self._last = (buf, values)
            return values
        return tuple(itertools.chain.from_iterable(v.read() for v in self._views))


# ------------------------------------------------------------------------------------------------
# The per-sample writer of a record with one writer


def body_index(spec: BlockSpec) -> dict[str, int]:
    """A record's field name -> its place in :attr:`RecordWriter.values` (declaration order, seq left out)."""
    if not spec.consistent:
        raise MapError(f"{spec.name} is not a checksummed record")
    return {f.name: i for i, f in enumerate(spec.value_fields[1:])}


class RecordWriter:
    """A record's field values kept in a list and stored whole, unchecked: the per-sample writer of a
    record that one process alone writes (a card's status, exchange entry and log).

    ``values`` holds the raw values in declaration order (without seq); ``index`` gives a field's place
    by name, looked up once (``values[index["position"]] = p``). A store writes seq + 1, the values
    and the CRC with the block's precompiled struct, in one slice assignment, as every record write
    does. The values are not checked per store: each is in range where the caller computes it, struct
    refuses one outside its C type, and :meth:`check` runs the checks of the memory API (tests; the
    empty start values pass them). The side's write permission is checked when the writer is built.
    ``compiled=False`` keeps it on the Python path even where hil/memory/_frame.c is built (tests).
    """

    __slots__ = ("_a", "_b", "_mem", "_mm", "_pack", "_path", "_spec", "_store", "_wake", "index", "values")

    def __init__(self, view: RecordView, *, compiled: bool = True) -> None:
        if view._why_not is not None:
            raise AccessError(view._why_not)
        spec = view._spec
        fields = spec.value_fields[1:]  # after seq
        self._spec = spec
        self._path = view._place.path
        self._mem = view._mem
        self._mm = view._mm
        self._pack = spec.body.pack
        self._wake = bool(spec.decl.doorbell)
        self._a, self._b = view._a, view._b
        self.index = body_index(spec)
        self.values: list[Any] = [default_raw(f) for f in fields]
        self._store = _frame.store if compiled and _frame is not None else None

    @property
    def compiled(self) -> bool:
        """Whether :meth:`store` runs hil/memory/_frame.c."""
        return self._store is not None

    def store(self) -> None:
        """Write the values as the record's next copy (seq + 1, fresh CRC)."""
        mm = self._mm
        a = self._a
        if self._store is not None:  # the same, compiled: one call instead of four
            self._store(mm, a, self._b, self._pack, self.values)
        else:
            body = self._pack((_U32.unpack_from(mm, a)[0] + 1) & MASK32, *self.values)
            mm[a : self._b] = body + _U32.pack(_crc32(body))
        if self._wake:
            self._mem.doorbell_wake(a)

    def check(self) -> None:
        """The memory API's checks on the current values (range, flags, enums); the first error raises."""
        for f, v in zip(self._spec.value_fields[1:], self.values, strict=True):
            stored = v.ljust(f.size, b"\0") if isinstance(v, bytes) else v  # struct pads a string with NULs
            if check_raw(f"{self._path}.{f.name}", f, v) != stored:
                raise FieldValueError(f"{self._path}.{f.name}: {v!r} is not a raw value the record stores as is")


# ------------------------------------------------------------------------------------------------
# Generated fast writers


class _Missing:
    __slots__ = ()

    def __repr__(self) -> str:
        return "<not given>"


MISSING: Any = _Missing()


def _inline_test(f: FieldInfo, var: str) -> str:
    """A Python expression that is true when ``var`` is a raw value ``check_raw`` would accept
    unchanged (the inline test never accepts anything check_raw would refuse or convert)."""
    kind = f.meta.kind
    if kind == "str":
        return f"(type({var}) is bytes and len({var}) <= {f.size})"  # struct's "Ns" pads with NULs
    if kind == "flags" and f.meta.enum is not None:
        return f"(type({var}) is int and 0 <= {var} <= 0xFFFF and not {var} & {~f.meta.flag_mask & 0xFFFF:#x})"
    lo, hi = f.raw_range
    return f"(type({var}) is int and {lo} <= {var} <= {hi})"


def _hit_test(f: FieldInfo) -> str:
    """The rest of the condition under which a write of a given (checked) value is noted."""
    if f.not_implemented:
        return ""
    values = sorted(f.meta.not_implemented_values)
    if f.meta.kind == "flags":
        return f" and {f.name} & {f.meta.unimplemented_mask:#x}"
    return f" and {f.name} in {tuple(values)!r}"


def record_methods(spec: BlockSpec) -> dict[str, Callable[..., Any]]:
    """``write`` and ``overwrite`` for one record layout, each field a keyword parameter.

    Raises :class:`MapError` when a field's empty value would not pass its own check (overwrite
    stores it for every field not given).
    """
    fields = spec.value_fields[1:]  # after seq
    names = [f.name for f in fields]
    for f in fields:
        try:
            check_raw(f"{spec.name}.{f.name}", f, default_raw(f))
        except ValueError:
            raise MapError(f"{spec.name}.{f.name}: its empty value {default_raw(f)!r} is outside its range") from None
    consts: dict[str, Any] = {
        "_pack": spec.body.pack, "_crc": _crc32, "_pack_crc": _U32.pack, "_seq_of": _U32.unpack_from,
        "_M": MISSING, "AccessError": AccessError, "_defaults": {f.name: default_raw(f) for f in fields},
        "_note": note_unimplemented, "_fields": {f.name: f for f in fields},
    }
    # fields (or values) declared but not implemented: a write of one is noted (logged once)
    tagged = [f for f in fields if f.not_implemented or f.meta.not_implemented_values]
    notes = "".join(
        f"    if _g_{f.name}{_hit_test(f)}:\n"
        f"        _note(self._place.path + '.{f.name}', _fields[{f.name!r}], {f.name})\n"
        for f in tagged
    )
    wake = "    self._mem.doorbell_wake(self._a)\n" if spec.decl.doorbell else ""
    store = (
        "    if self._why_not is not None:\n"
        "        raise AccessError(self._why_not)\n"
        f"{notes}"
        "    body = _pack(seq, {args})\n"
        "    self._mm[self._a : self._b] = body + _pack_crc(_crc(body))\n"
        f"{wake}"
    ).format(args=", ".join(names))
    tests = " and ".join(_inline_test(f, f.name) for f in fields)
    given_only = f"{{k: v for k, v in (({', '.join(f'({n!r}, {n})' for n in names)},)) if v is not _M}}"
    mark_given = [f"    _g_{f.name} = {f.name} is not _M" for f in tagged]

    # overwrite: every field has its empty value as default, so "not given" needs no test (but a
    # tagged field's default is _M, to tell a write of it from its absence)
    untagged = {f.name for f in fields} - {f.name for f in tagged}
    params = ", ".join(f"{n}=_defaults[{n!r}]" if n in untagged else f"{n}=_M" for n in names)
    given_ow = ("{k: v for k, v, g in (("
                + ", ".join(f"({n!r}, {n}, {'True' if n in untagged else f'_g_{n}'})" for n in names)
                + ",)) if g and v is not _M}")
    src = [
        f"def overwrite(self, *, {params}, **_extra):",
        *mark_given,
        *(f"    if not _g_{f.name}:\n        {f.name} = _defaults[{f.name!r}]" for f in tagged),
        f"    if _extra or not ({tests}):",
        f"        return self._write_checked(dict({given_ow}, **_extra), False)",
        "    seq = (_seq_of(self._mm, self._a)[0] + 1) & 0xFFFFFFFF",
        store,
    ]
    # write: fields not given keep the record's current value (read first, one consistent copy)
    params_w = ", ".join(f"{n}=_M" for n in names)
    src += [
        f"def write(self, *, {params_w}, **_extra):",
        "    if _extra:",
        f"        return self._write_checked(dict({given_only}, **_extra), True)",
        *mark_given,
        "    cur = self.read()",
        "    seq = (cur.seq + 1) & 0xFFFFFFFF",
    ]
    for f in fields:  # (a tagged field replaced by its current value is not a write of it: given_ow)
        src += [
            f"    if {f.name} is _M:",
            f"        {f.name} = cur.{f.name}",
            f"    elif not {_inline_test(f, f.name)}:",
            f"        return self._write_checked({given_ow}, True)",
        ]
    src.append(store)
    ns: dict[str, Any] = {}
    code = "\n".join(src)
    exec(compile(code, f"<record methods of {spec.name}>", "exec"), consts, ns)
    ns["write"].__doc__ = RecordView.write.__doc__
    ns["overwrite"].__doc__ = RecordView.overwrite.__doc__
    return {"write": ns["write"], "overwrite": ns["overwrite"], "_source": code}
