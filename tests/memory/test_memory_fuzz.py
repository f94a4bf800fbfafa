"""Wrong argument types and values through the public memory API (issue 12): only typed errors.

A seeded fuzz run calls every public entry point of :mod:`hil.memory` with arguments drawn from a
pool of right and wrong types and values. A call either succeeds or raises an error of hil's tree
(:class:`hil.errors.HilError`: the memory's :class:`MemoryFault` leaves, or :class:`ConfigError`
for the life-cycle arguments); a refused call leaves the memory byte for byte as it was.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from hil.errors import HilError
from hil.memory import ArgumentError, BusError, GlobalMemory, Lane, MemoryFault, UnknownFieldError
from hil.memory import layout as L

SEED = 20261217
SECONDS = 3.0  #: the fuzz run's budget (it stops earlier after CASES calls)
CASES = 20_000


class _Odd:
    """An object no API expects."""

    def __index__(self) -> int:
        raise RuntimeError("an __index__ that fails")


POOL: tuple[Any, ...] = (
    0, 1, 2, 3, -1, 7, 0x100, 0x116, 0x1000, 0x7FFF, 0x8000, -0x8000, 0xFFFF, 0x10000, 2**31, 2**40, -(2**70),
    True, False, 1.5, -0.0, 0.0, 1e-3, math.nan, math.inf, -math.inf, 1e300,
    "", "card0", "card0.status", "card0.status.position", "card1.command.servo_request", "header",
    "header.host_heartbeat", "download.request", "staging", "ON", "RUNNING", "nope", "0x116", "card9.status",
    b"", b"abc", b"\xff" * 20, bytearray(b"xy"), None, [], [1, 2], (), {}, {"a": 1}, object(), _Odd(),
    Lane.HIGH, L.CardState.RUNNING,
)


def _pick(rng: random.Random) -> Any:
    return rng.choice(POOL)


def _short(t: Any) -> Any:
    """A wait's timeout from the pool, at most 1 ms when it is a valid one (the run stays short)."""
    if isinstance(t, int | float) and not isinstance(t, bool) and 0.001 < t < math.inf:
        return 0.001
    return t


def _calls(mem: GlobalMemory) -> list[tuple[str, Callable[..., Any], int]]:
    """(name, callable, number of positional arguments) of the public API of one open memory."""
    st = mem.card(1).status
    cmd = mem.card(1).command
    box = mem.card(1).mailbox
    ring = mem.card(1).log
    staging = mem.download.staging
    return [
        ("read_word", mem.read_word, 1), ("write_word", mem.write_word, 2), ("read_byte", mem.read_byte, 2),
        ("write_byte", mem.write_byte, 3), ("read_words", mem.read_words, 2),
        ("describe_address", mem.describe_address, 1), ("view", mem.view, 1), ("card", mem.card, 1),
        ("exchange", mem.exchange, 1), ("field", mem.field, 1), ("get", mem.get, 1), ("get_phys", mem.get_phys, 1),
        ("set", mem.set, 2), ("set_phys", mem.set_phys, 2),
        ("amap.resolve", mem.amap.resolve, 1), ("amap.placement", mem.amap.placement, 1),
        ("amap.locate", mem.amap.locate, 1),
        ("status.get", st.get, 1), ("status.get_phys", st.get_phys, 1), ("status.info", st.info, 1),
        ("command.get", cmd.get, 1),
        ("status.wait_change", lambda seq, t: st.wait_change(seq, _short(t)), 2),
        ("mailbox.send", box.send, 3), ("mailbox.wait", lambda t, spin: box.wait(_short(t), _short(spin)), 2),
        ("log.entry", ring.entry, 1), ("log.drain", ring.drain, 1),
        ("staging.write", staging.write, 2), ("staging.read", staging.read, 2),
    ]


def _keyword_calls(mem: GlobalMemory) -> list[tuple[str, Callable[..., Any]]]:
    """Calls that take fields as keywords: (name, callable)."""
    st = mem.card(1).status
    cmd = mem.card(1).command
    return [
        ("status.write", st.write), ("status.overwrite", st.overwrite), ("status.write_phys", st.write_phys),
        ("command.write", cmd.write), ("command.update", cmd.update), ("command.write_quiet", cmd.write_quiet),
        ("header.write", mem.header.write), ("log.append", mem.card(1).log.append),
        ("exchange.write", mem.card(1).exchange.write),
    ]


FIELD_NAMES = ("position", "velocity", "card_state", "fault_bits", "algorithm_name", "servo_request", "feedforward",
               "dac_code", "sample_counter", "host_heartbeat", "seq", "crc", "nope", "control_mode")


def _cases(mem: GlobalMemory, rng: random.Random) -> Iterator[tuple[str, Callable[[], Any]]]:
    plain = _calls(mem)
    keyword = _keyword_calls(mem)
    while True:
        if rng.random() < 0.7:
            name, fn, n = rng.choice(plain)
            args = [_pick(rng) for _ in range(n)]
            yield f"{name}{tuple(args)!r}", lambda fn=fn, args=args: fn(*args)
        else:
            name, fn = rng.choice(keyword)
            kwargs = {rng.choice(FIELD_NAMES): _pick(rng) for _ in range(rng.randint(1, 3))}
            yield f"{name}(**{kwargs!r})", lambda fn=fn, kwargs=kwargs: fn(**kwargs)


def test_wrong_types_raise_typed_errors_and_refused_calls_change_nothing(mem_name: str) -> None:
    rng = random.Random(SEED)
    with GlobalMemory.create(mem_name, axes=2, side="tool") as mem:
        calls = refused = 0
        kinds: set[str] = set()
        deadline = time.monotonic() + SECONDS
        for text, call in _cases(mem, rng):
            if calls >= CASES or time.monotonic() > deadline:
                break
            calls += 1
            before = mem.image()
            try:
                call()
            except HilError as exc:
                refused += 1
                kinds.add(type(exc).__name__)
                assert mem.image() == before, f"{text} raised {exc!r} but changed the memory"
            except Exception as exc:  # pragma: no cover - what the test is for
                pytest.fail(f"{text} raised an untyped {type(exc).__name__}: {exc}")
        assert calls > 500 and refused > 100, (calls, refused)
        assert {"BusError", "ArgumentError", "FieldValueError", "UnknownFieldError"} <= kinds, kinds


@pytest.mark.parametrize(("call", "error"), [
    (lambda m: m.read_words([], 2), BusError),
    (lambda m: m.read_words(0x100, []), ArgumentError),
    (lambda m: m.read_words(0x100, -1), ArgumentError),
    (lambda m: m.describe_address(1.5), BusError),
    (lambda m: m.describe_address("0x116"), BusError),
    (lambda m: m.view(1.5), UnknownFieldError),
    (lambda m: m.get(None), UnknownFieldError),
    (lambda m: m.card(0).status.get(3), UnknownFieldError),
    (lambda m: m.card(0).mailbox.wait("soon"), ArgumentError),
    (lambda m: m.card(0).mailbox.wait(math.nan), ArgumentError),
    (lambda m: m.card(0).log.drain("all"), ArgumentError),
    (lambda m: m.card(0).log.entry(1.5), ArgumentError),
    (lambda m: m.download.staging.write("text", 0), ArgumentError),
    (lambda m: m.download.staging.read(1.5), ArgumentError),
    (lambda m: m.card(0).status.wait_change("x", 0.01), ArgumentError),
], ids=["read_words-address", "read_words-count", "read_words-negative", "describe_address-float",
        "describe_address-str", "view", "get", "view.get", "mailbox.wait", "mailbox.wait-nan", "log.drain",
        "log.entry", "staging.write", "staging.read", "wait_change"])
def test_each_known_wrong_type_has_its_typed_error(mem_name: str, call: Callable[[GlobalMemory], Any],
                                                   error: type[MemoryFault]) -> None:
    with GlobalMemory.create(mem_name, axes=2, side="tool") as mem:
        before = mem.image()
        with pytest.raises(error) as info:
            call(mem)
        assert str(info.value)  # a message that says what was wrong
        assert mem.image() == before
