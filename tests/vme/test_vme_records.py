"""The support modules' per-period record paths (hil/vme/split.py's readers and publishers, hil/vme/cage.py's
DualPort) on a real UNIQ global memory, against the checked memory API they replace: the same bytes stored,
the same values read, the fields a module does not publish kept."""

from __future__ import annotations

import random
from collections.abc import Iterator

import pytest
from support import unique_name

from hil.memory import DriveMode, GlobalMemory
from hil.vme.cage import DualPort
from hil.vme.split import MICRO, MILLI, RECORD, ModuleKind, Records

NAMES = ("q", "w", "qd", "wd", "ad", "tau")


@pytest.fixture
def mems() -> Iterator[tuple[GlobalMemory, GlobalMemory]]:
    """Two memories: one written through the fast paths, one through the checked API."""
    made = []
    try:
        for tag in ("a", "b"):
            made.append(GlobalMemory.create(unique_name(f"vmerec{tag}"), axes=3, card_layout="uniq"))
        yield made[0], made[1]
    finally:
        for mem in made:
            mem.close()
            mem.remove()


def counts(value: float, scale: float) -> int:
    return max(-(1 << 31), min((1 << 31) - 1, round(value / scale)))


def region(mem: GlobalMemory, kind: ModuleKind) -> bytes:
    view = mem.view(f"vme{RECORD[kind]}")
    return bytes(mem.mapping[2 * view.address: 2 * view.address + view.spec.size])


@pytest.mark.parametrize("joints", [(0, 1, 2), (1, 2), (2,)])
def test_a_publisher_stores_what_the_checked_write_stores_and_a_reader_reads_it_back(
        mems: tuple[GlobalMemory, GlobalMemory], joints: tuple[int, ...]) -> None:
    fast, checked = mems
    rnd = random.Random(len(joints))
    records = Records(fast, joints)
    kind = ModuleKind.CONTROLLER
    hold = records.writer(kind, "tau")
    publish = records.writer(kind, *NAMES)
    read_back = records.reader(kind, *NAMES)
    assert read_back() is None  # never written: seq 0
    view = checked.view(f"vme{RECORD[kind]}")
    for runs in range(200):
        names = ("tau",) if runs == 0 else NAMES
        signals = {name: [rnd.choice((0.0, -0.0, rnd.uniform(-5.0, 5.0), rnd.uniform(-1e4, 1e4), 3e3, -3e3))
                          for _ in joints] for name in names}
        (hold if runs == 0 else publish)(runs, [v for name in names for v in signals[name]])
        words = {"module": RECORD[kind] + 1, "runs": runs}
        for name in names:  # (3e3 rad is out of the i32 of micro-units: clamped on both paths)
            for k, j in enumerate(joints):
                words[f"{name}{j}"] = counts(signals[name][k], MILLI if name == "tau" else MICRO)
        view.write(**words)
        assert region(fast, kind) == region(checked, kind), runs
        snap = view.read()
        got = read_back()
        assert got == [[getattr(snap, f"{name}{j}") * (MILLI if name == "tau" else MICRO) for j in joints]
                       for name in NAMES]
        assert records.read(kind, "q", "tau") == [got[0], got[5]]


def test_the_storage_copy_of_counts_is_the_float_path_to_the_bit(mems: tuple[GlobalMemory, GlobalMemory]) -> None:
    fast, _ = mems
    rnd = random.Random(3)
    records = Records(fast, (0, 1, 2))
    as_floats = records.reader(ModuleKind.CONTROLLER, *NAMES)
    as_counts = records.reader(ModuleKind.CONTROLLER, *NAMES, raw=True)
    publish = records.writer(ModuleKind.CONTROLLER, *NAMES, raw=True)
    edges = [0, 1, -1, (1 << 31) - 1, -(1 << 31), (1 << 30) + 1]
    for runs in range(1, 300):
        raw = [rnd.choice(edges) if rnd.random() < 0.2 else rnd.randint(-(1 << 31), (1 << 31) - 1) for _ in range(18)]
        publish(runs, raw)
        assert list(as_counts() or ()) == raw
        floats = as_floats()
        assert floats is not None
        again = [counts(v, MILLI if n == "tau" else MICRO) for n, row in zip(NAMES, floats, strict=True) for v in row]
        assert again == raw  # round(c * s / s) == c: what the global-storage card's copy relies on


def test_a_publisher_keeps_the_fields_its_module_does_not_publish(mems: tuple[GlobalMemory, GlobalMemory]) -> None:
    fast, _ = mems
    kind = ModuleKind.IO
    fast.view(f"vme{RECORD[kind]}").write(module=RECORD[kind] + 1, runs=7, q0=5, tau1=-9, ad2=11)
    Records(fast, (0, 1, 2)).writer(kind, "q", "w")(8, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    snap = fast.view(f"vme{RECORD[kind]}").read()
    assert (snap.runs, snap.q0, snap.w2, snap.tau1, snap.ad2) == (8, 100000, 600000, -9, 11)


def test_the_dual_port_commands_store_what_the_checked_write_stores(mems: tuple[GlobalMemory, GlobalMemory]) -> None:
    fast, checked = mems
    rnd = random.Random(5)
    port = DualPort([fast.card(j) for j in range(3)])
    for _ in range(200):
        words = [(rnd.randint(-40000, 40000), rnd.choice((0, 1)), rnd.randint(-40000, 40000)) for _ in range(3)]
        port.command(words)
        for j, (tau, mode, vel) in enumerate(words):
            checked.card(j).dpram.write(torque_command=max(-32768, min(32767, tau)), drive_mode=DriveMode(mode),
                                        velocity_command=max(-32768, min(32767, vel)))
            a, b = (2 * m.card(j).dpram.address for m in (fast, checked))
            size = fast.card(j).dpram.spec.size
            assert fast.mapping[a:a + size] == checked.mapping[b:b + size]


def test_a_group_reads_what_its_records_read_alone_and_names_the_first_that_does_not(
        mems: tuple[GlobalMemory, GlobalMemory]) -> None:
    fast, _ = mems
    records = Records(fast, (1, 2))
    wanted = ((ModuleKind.IO, ("q", "w")), (ModuleKind.OBSERVER, ("w",)), (ModuleKind.TRAJECTORY, ("qd", "wd", "ad")))
    group = records.group(*wanted)
    singles = [records.reader(kind, *names) for kind, names in wanted]
    publishers = [records.writer(kind, *names) for kind, names in wanted]
    assert group() == 0  # nothing written yet: seq 0 everywhere, the first one named
    rnd = random.Random(9)
    for runs in range(1, 60):
        for (_, names), publish in zip(wanted, publishers, strict=True):
            if runs > 1 or publish is not publishers[2]:  # the trajectory's record first written at run 2
                publish(runs, [rnd.uniform(-3.0, 3.0) for _ in range(2 * len(names))])
        alone = [single() for single in singles]
        if runs == 1:
            assert group() == 2 and alone[2] is None
            continue
        assert group() == [row for got in alone for row in got or []]
    view = fast.view(f"vme{RECORD[ModuleKind.OBSERVER]}")
    a = 2 * view.address
    fast.mapping[a + 8:a + 12] = b"\x55\xaa\x55\xaa"  # a torn observer record (its writer killed mid-store)
    assert group() == 1 and singles[1]() is None
