"""Generate ``docs/registers.md`` (and ``hil mem map``) from the address-map declaration.

    python -m hil.memory.docs            # print the reference
    python -m hil.memory.docs --write    # rewrite docs/registers.md
    python -m hil.memory.docs --check    # exit 1 when docs/registers.md is stale
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator, Sequence
from enum import IntEnum, IntFlag
from pathlib import Path

from hil.memory import layout as L
from hil.memory.addrmap import BlockSpec, FieldInfo, address_map, spec

DOCS_PATH = Path(__file__).resolve().parents[2] / "docs" / "registers.md"

#: (block title, declaration, address formula, first address) for each placed block kind
_PLACED: tuple[tuple[str, L.BlockDecl, str], ...] = (
    ("header", L.HEADER, f"{L.Region.HEADER:#06x}"),
    *(
        (f"card window: {d.name}", d, f"{L.Region.CARD_WINDOWS:#06x} + n*{L.WINDOW_WORDS:#x} + {off:#04x}")
        for off, d in L.WINDOW_BLOCKS[L.CardLayout.UNIQ]
    ),
    ("exchange entry", L.EXCHANGE, f"{L.Region.EXCHANGE:#06x} + n*{L.EXCHANGE_STRIDE:#x}"),
    ("download request", L.DOWNLOAD_REQUEST, f"{L.Region.DOWNLOAD + L.DownloadOffset.REQUEST:#06x}"),
    ("download status", L.DOWNLOAD_STATUS, f"{L.Region.DOWNLOAD + L.DownloadOffset.STATUS:#06x}"),
    ("log entry", L.LOG_ENTRY,
     f"{L.Region.LOG:#06x} + n*{L.LOG_WORDS_PER_CARD:#x} + k*{L.LOG_ENTRY_WORDS:#x} (k < {L.LOG_ENTRIES})"),
    ("VME module record (uniq)", L.VME_MODULE,
     f"{L.Region.VME:#06x} + k*{L.VME_MODULE_WORDS:#x} (k < {L.VME_MODULES}, but {L.VME_REQUEST_RECORD} and "
     f"{L.VME_ANSWER_RECORD})"),
    ("VME move request (uniq)", L.VME_REQUEST, f"{L.Region.VME + L.VME_REQUEST_RECORD * L.VME_MODULE_WORDS:#06x}"),
    ("VME move answer (uniq)", L.VME_ANSWER, f"{L.Region.VME + L.VME_ANSWER_RECORD * L.VME_MODULE_WORDS:#06x}"),
)


def _range(f: FieldInfo) -> str:
    if f.meta.kind in ("str", "bits", "flags", "enum"):
        return ""
    lo, hi = f.raw_range
    return f"{lo}..{hi}"


def _scale(f: FieldInfo) -> str:
    return "" if f.meta.scale == 1.0 else f"{f.meta.scale:.10g}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _block_rows(b: BlockSpec) -> Iterator[tuple[str, ...]]:
    at = 0
    for f in b.fields:
        if f.offset > at:
            yield (f"+{at // 2:#04x}", "(reserved)", f"{8 * (f.offset - at)}", "", "", "", "", "",
                   "reserved, unmapped (bus error)")
        doc = f.doc
        if f.not_implemented:
            whole = f.not_implemented == b.decl.not_implemented
            doc += " (**not implemented**, as the whole block)" if whole else \
                f". **Not implemented:** {f.not_implemented}"
        access = b.decl.access_of(f.name).value
        yield (f"+{f.offset // 2:#04x}", f.name, str(8 * f.size), f.type_name, access, f.meta.unit, _scale(f),
               _range(f), _cell(doc))
        at = f.offset + f.size
    if at < b.size:
        yield (f"+{at // 2:#04x}", "(reserved)", f"{8 * (b.size - at)}", "", "", "", "", "", "reserved")


def _table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _enum_tables() -> list[str]:
    out: list[str] = []
    seen: list[type[IntEnum] | type[IntFlag]] = []
    for _, decl, _ in _PLACED:
        for f in spec(decl).fields:
            if f.meta.enum is not None and f.meta.enum not in seen:
                seen.append(f.meta.enum)
    todo: dict[type[IntEnum] | type[IntFlag], dict[int, str]] = {}
    for _, decl, _ in _PLACED:
        for f in spec(decl).fields:
            if f.meta.enum is not None and f.meta.not_implemented_values:
                todo.setdefault(f.meta.enum, {}).update(f.meta.not_implemented_values)
    for e in seen:
        kind = "bit set" if issubclass(e, IntFlag) else "enumeration"
        out += ["", f"### {e.__name__} ({kind})", ""]
        missing = todo.get(e, {})
        out += _table(("value", "name"), [
            (f"{int(m):#06x}" if kind == "bit set" else str(int(m)),
             _cell(f"{m.name} (not implemented: {missing[int(m)]})" if int(m) in missing else str(m.name)))
            for m in e])
    out += ["", "### drive_state bits (CiA 402 statusword, hil.canopen.protocol.Statusword)", ""]
    n = len(L.STATUSWORD_BITS)
    out += _table(("bit", "name"), [(str(n - 1 - i), name) for i, name in enumerate(L.STATUSWORD_BITS)][::-1])
    return out


def generate() -> str:
    """The whole register reference, deterministic text."""
    out = [
        "# Global memory registers",
        "",
        "<!-- Generated from hil/memory/layout.py by `python -m hil.memory.docs --write`; do not edit. -->",
        "",
        f"{L.WORDS} little-endian 16-bit words ({L.BYTES} bytes), layout version {L.LAYOUT_VERSION}, "
        f"magic {L.MAGIC:#010x}. Addresses are word addresses. *Access* says who writes: `host`, `card` "
        "(the card owning the window / entry / ring), `ro` (set at creation). Every block except the "
        "header is a *record*: `seq` first, `crc` (CRC-32 of the preceding bytes) last, read and written "
        "whole by the consistency protocol of docs/memory.md. Physical value = raw x scale. An access to "
        "reserved space or outside the map is a bus error. A field or value marked **not implemented** is "
        "declared but nothing in hil acts on it yet; a write of one through the memory API logs a warning once.",
        "",
        "## Regions",
        "",
    ]
    out += _table(
        ("start", "end", "words", "region", "mapped", "description"),
        [(f"{r.start:#06x}", f"{r.start + r.words - 1:#06x}", str(r.words), r.name, "yes" if r.mapped else "no",
          _cell(r.doc)) for r in L.REGIONS],
    )
    for lay in L.CardLayout:
        out += ["", f"## Card window, {lay.name.lower()} layout", "",
                f"Card n (0..{L.MAX_CARDS - 1}) at {L.Region.CARD_WINDOWS:#06x} + n*{L.WINDOW_WORDS:#x}. "
                "Offsets not listed are reserved (bus error).", ""]
        rows = []
        for off, d in L.WINDOW_BLOCKS[lay]:
            b = spec(d)
            doc = f"{d.doc} **Not implemented:** {d.not_implemented}." if d.not_implemented else d.doc
            rows.append((f"+{off:#04x}", f"+{off + b.words - 1:#04x}", d.name, str(b.words), d.access.value,
                         "yes" if d.doorbell else "", _cell(doc)))
        out += _table(("from", "to", "block", "words", "writer", "doorbell", "description"), rows)
    out += ["", "## Blocks"]
    for title, decl, where in _PLACED:
        b = spec(decl)
        kind = "record" if decl.consistent else "plain words"
        note = f" **Not implemented:** {decl.not_implemented}." if decl.not_implemented else ""
        out += ["", f"### {title} (`{decl.name}`, {b.words} words, {kind})", "", f"Address: {where}. {decl.doc}{note}",
                ""]
        out += _table(("offset", "field", "bits", "type", "access", "unit", "scale", "raw range", "description"),
                      _block_rows(b))
    out += ["", "## Values", *_enum_tables(), ""]
    return "\n".join(out)


def map_table(layout: L.CardLayout, axes: int) -> str:
    """Every placed field of one system as a text table (``hil mem map``)."""
    m = address_map(layout, axes)
    head = ("address", "words", "field", "type", "access", "unit")
    rows: list[tuple[str, ...]] = []
    for path, addr, p, f in m.iter_fields():
        if p.path.startswith("log") and "[0]" not in p.path:
            continue
        rows.append((f"{addr:#06x}", str(f.words), path, f.type_name, p.access_of(f).value, f.meta.unit))
    for r in m.raw_areas:
        rows.append((f"{r.base:#06x}", str(r.words), f"{r.path}[0..{r.words - 1}]", "u16", r.access.value, ""))
    rows.sort(key=lambda r: int(r[0], 16))
    rows.insert(0, head)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"(log rings: entry k of card n at {L.Region.LOG:#06x} + n*{L.LOG_WORDS_PER_CARD:#x} + "
                 f"k*{L.LOG_ENTRY_WORDS:#x}, k < {L.LOG_ENTRIES}; only k = 0 shown)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.memory.docs", description="Generate docs/registers.md.")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help=f"rewrite {DOCS_PATH}")
    g.add_argument("--check", action="store_true", help="exit 1 when the committed file is stale")
    args = ap.parse_args(argv)
    for layout in L.CardLayout:
        address_map(layout, L.MAX_CARDS)  # the whole declaration checked (MapError) before anything is written
    text = generate()
    if args.write:
        DOCS_PATH.write_text(text, encoding="utf-8")
        print(f"wrote {DOCS_PATH}")
        return 0
    if args.check:
        current = DOCS_PATH.read_text(encoding="utf-8") if DOCS_PATH.exists() else ""
        if current != text:
            print(f"{DOCS_PATH} is stale: run python -m hil.memory.docs --write", file=sys.stderr)
            return 1
        return 0
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
