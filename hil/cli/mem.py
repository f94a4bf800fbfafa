"""``hil mem``: look at and poke the global memory (map, peek, poke, dump, watch, create, remove).

The memory is the default system's (``scara``, what ``hil up`` starts) unless ``-m NAME`` or
``--system SYSTEM`` names another (hil.cli.common: one rule for names); a memory called ``default``,
the name older versions used, is still found when no ``scara`` memory exists.
"""

from __future__ import annotations

import argparse
import math
import re
import time
from typing import Any

from hil.bus.spec import DEFAULT_SYSTEM
from hil.cli.common import load_named_system
from hil.errors import ConfigError
from hil.memory import GlobalMemory, list_memories, memory_path, remove
from hil.memory import layout as L
from hil.memory.addrmap import FieldInfo, Placement
from hil.memory.docs import map_table
from hil.memory.errors import AccessError, BusError, MemoryNotFoundError, UnknownFieldError
from hil.memory.values import parse_text, show

DEFAULT_MEMORY = DEFAULT_SYSTEM  # the default system's memory
OLD_DEFAULT_MEMORY = "default"  # what older versions called it: still found when DEFAULT_MEMORY is not there


def memory_name(args: argparse.Namespace) -> str:
    """The memory ``-m NAME`` or ``--system SYSTEM`` names, else the default system's."""
    if getattr(args, "mem", None):
        return str(args.mem)
    if getattr(args, "system", None):
        return load_named_system(args.system).memory
    if not memory_path(DEFAULT_MEMORY).exists() and memory_path(OLD_DEFAULT_MEMORY).exists():
        return OLD_DEFAULT_MEMORY
    return DEFAULT_MEMORY


def open_memory(args: argparse.Namespace, side: str) -> GlobalMemory:
    name = memory_name(args)
    try:
        return GlobalMemory.open(name, side=side)
    except MemoryNotFoundError:
        there = list_memories()
        raise MemoryNotFoundError(
            f"no global memory {name!r}: is its system up (hil up{'' if name == DEFAULT_MEMORY else ' ...'})? "
            + (f"memories here: {', '.join(there)} (name one with -m NAME)" if there else "no memory is up")
        ) from None


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser("mem", help="inspect and poke the global memory",
                              description="Inspect and poke the global memory (32K x 16-bit words).")
    sub = p.add_subparsers(title="actions", metavar="ACTION", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        which = sp.add_mutually_exclusive_group()
        which.add_argument("-m", "--mem", default=None, metavar="NAME",
                           help=f"memory name (default {DEFAULT_MEMORY}, the default system's)")
        which.add_argument("--system", metavar="SYSTEM", help="the memory of this system (a running system's "
                           "name, a profile or a .toml file)")

    sp = sub.add_parser("create", help="create a memory")
    common(sp)
    sp.add_argument("--axes", type=int, default=4, help="card windows (default 4)")
    sp.add_argument("--layout", choices=[m.name.lower() for m in L.CardLayout], default="scara",
                    help="card-window layout (default scara)")
    sp.add_argument("--sample-period", type=float, default=0.001, metavar="S", help="s (default 0.001)")
    sp.set_defaults(func=cmd_create)

    sp = sub.add_parser("remove", help="remove a memory (idempotent)")
    common(sp)
    sp.set_defaults(func=cmd_remove)

    sp = sub.add_parser("list", help="list the memories in the run directory")
    sp.set_defaults(func=cmd_list)

    sp = sub.add_parser("map", help="the address map as a table",
                        description=f"The address map of memory NAME; without -m, of the memory "
                        f"{DEFAULT_MEMORY!r} if it exists, else of the 4-axis scara layout.")
    sp.add_argument("-m", "--mem", default=None, metavar="NAME", help="memory name")
    sp.add_argument("--layout", choices=[m.name.lower() for m in L.CardLayout], default=None,
                    help="show a layout without opening a memory")
    sp.add_argument("--axes", type=int, default=None)
    sp.set_defaults(func=cmd_map)

    sp = sub.add_parser("peek", help="read a word address or a field")
    common(sp)
    sp.add_argument("target", metavar="ADDR|FIELD",
                    help="word address (0x0116), field (card0.status.position) or block (card0.status)")
    sp.set_defaults(func=cmd_peek)

    sp = sub.add_parser("poke", help="write a word address or a field",
                        description="Write a field, or a word address: an address that starts a field writes "
                        "the whole field (through the consistency protocol), one inside a multi-word field is "
                        "refused as misaligned, a staging word is written raw.")
    common(sp)
    sp.add_argument("target", metavar="ADDR|FIELD")
    sp.add_argument("value", metavar="VALUE", help="integer (0x.., -5), enum name, string; a number with --phys")
    sp.add_argument("--phys", action="store_true", help="VALUE is physical (V, s, degC, ...)")
    sp.add_argument("--side", choices=["host", "card"], default="host", help="write as (default host)")
    sp.add_argument("--force", action="store_true", help="write any side's field (not the read-only constants)")
    sp.set_defaults(func=cmd_poke)

    sp = sub.add_parser("dump", help="every block: names, raw and physical values")
    common(sp)
    only = sp.add_mutually_exclusive_group()
    only.add_argument("--axis", type=int, default=None, metavar="N", help="only axis N (1-based)")
    only.add_argument("--card", type=int, default=None, metavar="I", help="only card window I (axis I + 1)")
    sp.add_argument("--raw", action="store_true", help="raw values only")
    sp.set_defaults(func=cmd_dump)

    sp = sub.add_parser("watch", help="print fields live until Ctrl-C")
    common(sp)
    sp.add_argument("fields", nargs="+", metavar="FIELD")
    sp.add_argument("--interval", type=float, default=0.2, metavar="S", help="s between readings (default 0.2)")
    sp.add_argument("--count", type=int, default=0, metavar="N", help="stop after N lines (0: until Ctrl-C)")
    sp.add_argument("--phys", action="store_true", help="physical values")
    sp.set_defaults(func=cmd_watch)


def _parse_address(text: str) -> int | None:
    try:
        return int(text, 0)
    except ValueError:
        return None


def cmd_create(args: argparse.Namespace) -> int:
    with GlobalMemory.create(memory_name(args), axes=args.axes, sample_period=args.sample_period,
                             card_layout=args.layout) as mem:
        print(f"created {mem.path} ({mem.layout.name.lower()}, {mem.axes} axes, {mem.sample_period * 1e3:g} ms)")
    return 0


def cmd_remove(args: argparse.Namespace) -> int:
    name = memory_name(args)
    print(f"removed {name}" if remove(name) else f"no memory {name!r} (nothing to do)")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    for name in list_memories():
        print(name)
    return 0


def cmd_map(args: argparse.Namespace) -> int:
    if args.layout is not None or args.axes is not None:
        axes = 4 if args.axes is None else args.axes
        if not 1 <= axes <= L.MAX_CARDS:
            raise ConfigError(f"--axes must be 1..{L.MAX_CARDS}")
        print(map_table(L.CardLayout[(args.layout or "scara").upper()], axes))
        return 0
    if args.mem is None and not memory_path(memory_name(args)).exists():
        print(map_table(L.CardLayout.SCARA, 4))
        return 0
    with open_memory(args, "tool") as mem:
        print(map_table(mem.layout, mem.axes))
    return 0


CARD_PATH = re.compile(r"^card(\d+)\.")


def _numbered_from_zero(mem: GlobalMemory, path: str, exc: UnknownFieldError) -> UnknownFieldError:
    """``exc``, saying how card windows are numbered when ``path`` names one beyond the memory's axes (card4
    of a 4-axis memory is an axis 5 it does not have)."""
    match = CARD_PATH.match(path)
    if match is None or int(match.group(1)) < mem.axes:
        return exc
    return UnknownFieldError(f"{exc}: the card windows are card0..card{mem.axes - 1}, numbered from 0, for "
                             f"axes 1..{mem.axes} (memory {mem.name!r} has {mem.axes} axes)")


def _resolve(mem: GlobalMemory, path: str) -> tuple[Placement, FieldInfo]:
    try:
        return mem.amap.resolve(path)
    except UnknownFieldError as exc:
        raise _numbered_from_zero(mem, path, exc) from None


def _field(mem: GlobalMemory, path: str) -> Any:
    try:
        return mem.field(path)
    except UnknownFieldError as exc:
        raise _numbered_from_zero(mem, path, exc) from None


def _field_line(mem: GlobalMemory, place: Placement, f: FieldInfo, raw: Any, raw_only: bool = False) -> str:
    addr = place.base + f.offset // 2
    raw_text, phys_text = show(f, raw)
    path = f"{place.path}.{f.name}"
    if raw_only:
        return f"{addr:#06x}  {path:<40} {raw_text}"
    return f"{addr:#06x}  {path:<40} {raw_text:<12} {phys_text}"


def cmd_peek(args: argparse.Namespace) -> int:
    with open_memory(args, "tool") as mem:
        address = _parse_address(args.target)
        if address is not None:
            word = mem.read_word(address)  # bus error for holes and outside the map
            loc = mem.amap.locate(address)
            if loc is None:
                print(f"{address:#06x}  {mem.describe_address(address):<40} {word:#06x}")
                return 0
            place, f, _ = loc
        elif args.target in mem.amap.by_path:  # a whole block: one consistent snapshot
            _dump_block(mem, args.target, raw_only=False)
            return 0
        else:
            place, f = _resolve(mem, args.target)
        view = mem.view(place.path)
        print(_field_line(mem, place, f, view.get(f.name)))
    return 0


def cmd_poke(args: argparse.Namespace) -> int:
    side = "tool" if args.force else args.side
    with open_memory(args, side) as mem:
        address = _parse_address(args.target)
        if address is not None:
            mem.read_word(address)  # bus errors first
            loc = mem.amap.locate(address)
            if loc is None:  # raw words (staging)
                value = _parse_address(args.value)
                if value is None or args.phys:
                    raise ConfigError(f"{args.value!r} is not an integer word value")
                mem.write_word(address, value)
                print(f"{address:#06x} = {mem.read_word(address):#06x}")
                return 0
            place, f, index = loc
            if index:
                raise BusError(f"bus error: misaligned: {address:#06x} is word {index} of the {8 * f.size}-bit "
                               f"field {place.path}.{f.name} at {address - index:#06x}; poke the field or its "
                               "first word", address)
        else:
            place, f = _resolve(mem, args.target)
        path = f"{place.path}.{f.name}"
        if f.name == "seq":
            raise AccessError(f"{path} is kept by the consistency protocol")
        view = mem.view(place.path)
        why = mem.why_not_writable(place, f)
        if why is not None:
            raise AccessError(why + ("" if args.force else " (use --force to write it anyway)"))
        raw = parse_text(path, f, args.value, args.phys)
        view.write(**{f.name: raw})
        print(_field_line(mem, place, f, view.get(f.name)))
    return 0


def _dump_block(mem: GlobalMemory, path: str, raw_only: bool) -> None:
    snapshot = mem.view(path).read()  # one consistent copy of the whole block
    place = mem.amap.placement(path)
    for f in place.block.value_fields:
        print(_field_line(mem, place, f, getattr(snapshot, f.name), raw_only))


def cmd_dump(args: argparse.Namespace) -> int:
    with open_memory(args, "tool") as mem:
        if args.axis is not None:
            if not 1 <= args.axis <= mem.axes:
                raise ConfigError(f"--axis must be 1..{mem.axes} (memory {mem.name!r} has {mem.axes} axes)")
            args.card = args.axis - 1
        if args.card is not None and not 0 <= args.card < mem.axes:
            raise ConfigError(f"--card must be 0..{mem.axes - 1} (card windows of axes 1..{mem.axes})")
        cards = [args.card] if args.card is not None else list(range(mem.axes))
        paths = [] if args.card is not None else ["header"]
        for n in cards:
            paths += [p.path for p in mem.amap.placements if p.path.startswith(f"card{n}.")]
            paths.append(f"exchange{n}")
        if args.card is None:
            paths += ["download.request", "download.status"]
        for path in paths:
            print(f"# {path}")
            _dump_block(mem, path, args.raw)
        for n in cards:
            ring = mem.card(n).log
            print(f"# log{n}: {len(ring)} entries pending, {ring.overruns} overruns")
    return 0


def cmd_watch(args: argparse.Namespace) -> int:
    if not 0 < args.interval < math.inf:
        raise ConfigError(f"--interval must be a finite number of seconds > 0, got {args.interval}")
    if args.count < 0:
        raise ConfigError(f"--count must be >= 0, got {args.count}")
    with open_memory(args, "tool") as mem:
        fields = [_field(mem, name) for name in args.fields]  # unknown names fail before any output
        print("  ".join(["time", *args.fields]))
        t0 = time.monotonic()
        n = 0
        while True:
            cells = [f"t={time.monotonic() - t0:.3f} s"]  # each value labelled: lines stay readable alone
            for name, (view, f) in zip(args.fields, fields, strict=True):
                raw = view.get(f.name)
                raw_text, phys_text = show(f, raw)
                cells.append(f"{name}={phys_text if args.phys else raw_text}")
            print("  ".join(cells), flush=True)
            n += 1
            if args.count and n >= args.count:
                return 0
            time.sleep(args.interval)
