"""The compiled record store (hil/memory/_frame.c) against RecordWriter.store's Python path, byte for byte:
two memories, the same values stored into every record layout by one writer per path, the records' words
compared after every store; a value struct refuses is refused by both, with nothing written."""

from __future__ import annotations

import importlib.util
import os
import random
import struct
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest
from support import uniq_tool_memories

from hil.memory import GlobalMemory
from hil.memory import records as records_module
from hil.memory.addrmap import FieldInfo
from hil.memory.records import RecordWriter

BUILT = importlib.util.find_spec("hil.memory._frame") is not None
needs_compiled = pytest.mark.skipif(records_module._frame is None, reason="hil.memory._frame is not built "
                                    "(setup.py found no C compiler) or HIL_PURE_PYTHON is set")
RECORDS = ["card0.command", "card0.status", "card0.mailbox_h2c", "card0.log_card", "card0.sensors", "card0.dpram",
           "exchange1", "log0[3]", "download.request", "download.status"]


@pytest.fixture
def pair() -> Iterator[tuple[GlobalMemory, GlobalMemory]]:
    """Two uniq memories opened as tool: every record layout, every record writable."""
    with uniq_tool_memories("frm") as mems:
        yield mems


def _value(f: FieldInfo, rng: random.Random) -> Any:
    """Any value the field's struct code takes (RecordWriter stores them unchecked)."""
    if f.meta.kind == "str":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randint(0, f.size)))
    bits = 8 * f.size
    if f.fmt.islower():  # a signed struct code
        return rng.randint(-(1 << (bits - 1)), (1 << (bits - 1)) - 1)
    return rng.randint(0, (1 << bits) - 1)


def _words(mem: GlobalMemory, path: str) -> bytes:
    view = mem.view(path)
    return bytes(mem.mapping[2 * view.address : 2 * view.address + view.spec.size])


@needs_compiled
@pytest.mark.parametrize("path", RECORDS)
def test_the_compiled_store_writes_the_python_paths_bytes(pair: tuple[GlobalMemory, GlobalMemory], path: str) -> None:
    fast, pure = RecordWriter(pair[0].view(path)), RecordWriter(pair[1].view(path), compiled=False)
    assert fast.compiled and not pure.compiled
    assert _words(pair[0], path) == _words(pair[1], path)
    fields = pair[0].view(path).spec.value_fields[1:]
    rng = random.Random(path)
    for k in range(300):
        values = [_value(f, rng) for f in fields]
        fast.values = values if k % 2 else tuple(values)  # type: ignore[assignment]  # any iterable, as *values
        pure.values = list(values)
        fast.store()
        pure.store()
        assert _words(pair[0], path) == _words(pair[1], path)
    assert pair[0].view(path).written()
    # a value beyond its struct code: refused by both, nothing written
    before = _words(pair[0], path)
    bad = [_value(f, rng) for f in fields]
    bad[next(i for i, f in enumerate(fields) if f.meta.kind != "str")] = 1 << 40
    for w in (fast, pure):
        w.values = list(bad)
        with pytest.raises(struct.error):
            w.store()
    assert _words(pair[0], path) == before == _words(pair[1], path)


@needs_compiled
def test_the_seq_wraps_at_32_bits_on_both_paths(pair: tuple[GlobalMemory, GlobalMemory]) -> None:
    for mem, compiled in zip(pair, (True, False), strict=True):
        view = mem.view("card0.status")
        mem.mapping[2 * view.address : 2 * view.address + 4] = struct.pack("<I", 0xFFFFFFFF)
        RecordWriter(view, compiled=compiled).store()
        assert view.read().seq == 0
    assert _words(pair[0], "card0.status") == _words(pair[1], "card0.status")


@pytest.mark.skipif(not BUILT, reason="hil.memory._frame is not built")
def test_hil_pure_python_selects_the_python_store() -> None:
    code = "from hil.memory import records; print(records._frame is None)"
    base = {k: v for k, v in os.environ.items() if k != "HIL_PURE_PYTHON"}
    for env, expected in (({}, "False"), ({"HIL_PURE_PYTHON": "1"}, "True")):
        out = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True,
                             check=True, timeout=60)
        assert out.stdout.strip() == expected
