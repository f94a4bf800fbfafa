"""The readable reports of a conformance run: the console summary and the one-page Markdown report.

Both group the cases the way CiA's conformance test tool (CCT) does (:class:`~hil.conformance.clauses.Group`):
per node a verdict, per group the counts of passed, skipped and failed cases, then every case with its
clause; a skipped case with the reason, a failed one with its message and the frames sent (TX) and
received (RX) while it ran. The JUnit XML is pytest's (``--junitxml``), with the same properties.
"""

from __future__ import annotations

import textwrap
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum

from hil.conformance.clauses import Group

WIDTH = 110  # console lines wrap here, between words
TRACE_LINES = 12  # frames shown with a failure (the last ones)


class Outcome(Enum):
    PASS = "PASS"
    FAIL = "FAIL"
    SKIP = "SKIP"


@dataclass(frozen=True)
class Row:
    node: str
    outcome: Outcome
    clause: str  # the clause's text: reference (title)
    check: str  # the case's title
    test_id: str
    reason: str = ""  # a failure's message or a skip's reason
    group: str = ""  # the Group's value
    reference: str = ""  # the clause's reference alone
    trace: tuple[str, ...] = field(default=())  # "TX 601#40001000..." lines of a failed case


GROUP_ORDER = [g.value for g in Group]


def _node_key(node: str) -> tuple[bool, int, str]:
    return (not node.isdigit(), int(node) if node.isdigit() else 0, node)


def _group_key(group: str) -> int:
    return GROUP_ORDER.index(group) if group in GROUP_ORDER else len(GROUP_ORDER)


def counts_text(rows: Iterable[Row]) -> str:
    """``12 passed, 3 skipped, 0 failed``: the three counts, always all three."""
    c = Counter(r.outcome for r in rows)
    return f"{c[Outcome.PASS]} passed, {c[Outcome.SKIP]} skipped, {c[Outcome.FAIL]} failed"


def by_group(rows: Sequence[Row]) -> list[tuple[str, list[Row]]]:
    groups = sorted({r.group for r in rows}, key=_group_key)
    return [(g, [r for r in rows if r.group == g]) for g in groups]


def verdict(rows: Iterable[Row]) -> str:
    return "FAIL" if any(r.outcome is Outcome.FAIL for r in rows) else "PASS"


def _wrap(text: str, first: str, rest: str) -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=first, subsequent_indent=rest, break_long_words=False,
                         break_on_hyphens=False) or [first.rstrip()]


def summary_text(bus: str, rows: list[Row]) -> str:
    """The console table (stable, greppable): per node the verdict and the group counts, then every case."""
    lines = [f"hil conformance on {bus}: {len(rows)} cases, {counts_text(rows)}"]
    for node in sorted({r.node for r in rows}, key=_node_key):
        mine = [r for r in rows if r.node == node]
        lines += ["", f"node {node}: {verdict(mine)} ({counts_text(mine)})"]
        groups = by_group(mine)
        width = max(len(g) for g, _ in groups)
        lines += [f"  {g or '-':{width}}  {counts_text(rs)}" for g, rs in groups]
        for group, cases in groups:
            lines += ["", f"  {group or '-'}"]
            for r in cases:
                lines += _wrap(f"{r.check}  [{r.reference or r.clause}]", f"    {r.outcome.value}  ", " " * 10)
                if r.outcome is Outcome.SKIP:
                    lines += _wrap(r.reason or "no reason given", "          skipped: ", " " * 19)
                elif r.outcome is Outcome.FAIL:
                    lines += _wrap(r.reason[:600] or "failed", "          -> ", " " * 13)
                    lines += [f"             {t}" for t in r.trace[-TRACE_LINES:]]
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_text(bus: str, rows: list[Row]) -> str:
    """The one-page Markdown report: the counts per node and group, then every case."""
    out = [f"# hil conformance on `{bus}`", "", f"{len(rows)} cases: {counts_text(rows)}.", ""]
    nodes = sorted({r.node for r in rows}, key=_node_key)
    out += ["| node | group | passed | skipped | failed |", "| --- | --- | ---: | ---: | ---: |"]
    for node in nodes:
        for group, cases in by_group([r for r in rows if r.node == node]):
            c = Counter(r.outcome for r in cases)
            out.append(f"| {node} | {group} | {c[Outcome.PASS]} | {c[Outcome.SKIP]} | {c[Outcome.FAIL]} |")
    for node in nodes:
        mine = [r for r in rows if r.node == node]
        out += ["", f"## node {node}: {verdict(mine)} ({counts_text(mine)})"]
        for group, cases in by_group(mine):
            out += ["", f"### {group or '-'} ({counts_text(cases)})", "",
                    "| | case | clause | reason, frames |", "| --- | --- | --- | --- |"]
            for r in cases:
                note = r.reason if r.outcome is not Outcome.PASS else ""
                if r.trace and r.outcome is Outcome.FAIL:
                    note += "<br>" + "<br>".join(f"`{t}`" for t in r.trace[-TRACE_LINES:])
                out.append(f"| {r.outcome.value} | {_cell(r.check)} | {_cell(r.clause)} | {_cell(note)} |")
    return "\n".join(out) + "\n"


def _counts(rows: Iterable[Row]) -> dict[str, int]:
    c = Counter(r.outcome for r in rows)
    return {"passed": c[Outcome.PASS], "skipped": c[Outcome.SKIP], "failed": c[Outcome.FAIL]}


def json_report(bus: str, rows: list[Row]) -> dict[str, object]:
    """The run as one JSON document (``hil conformance --json``): the same verdicts, counts and cases as the
    console summary."""
    nodes = []
    for node in sorted({r.node for r in rows}, key=_node_key):
        mine = [r for r in rows if r.node == node]
        nodes.append({"node": node, "verdict": verdict(mine), "counts": _counts(mine),
                      "groups": [{"group": g, "counts": _counts(rs)} for g, rs in by_group(mine)]})
    cases = [{"node": r.node, "group": r.group, "outcome": r.outcome.value, "check": r.check, "clause": r.clause,
              "reference": r.reference, "reason": r.reason, "trace": list(r.trace), "test_id": r.test_id}
             for r in rows]
    return {"bus": bus, "verdict": verdict(rows), "counts": _counts(rows), "nodes": nodes, "cases": cases}
