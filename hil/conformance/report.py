"""The readable summary of a conformance run: one line per node and check, with its clause."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from enum import Enum


class Outcome(Enum):
    PASS = "PASS"
    FAIL = "FAIL"
    SKIP = "SKIP"


@dataclass(frozen=True)
class Row:
    node: str
    outcome: Outcome
    clause: str
    check: str
    test_id: str
    reason: str = ""


def summary_text(bus: str, rows: list[Row]) -> str:
    """A plain-text table (stable, greppable): per node, every check with its outcome and clause."""
    counts = Counter(r.outcome for r in rows)
    lines = [f"hil conformance on {bus}: {len(rows)} checks, {counts[Outcome.PASS]} passed, "
             f"{counts[Outcome.FAIL]} failed, {counts[Outcome.SKIP]} skipped"]
    nodes = sorted({r.node for r in rows}, key=lambda n: (not n.isdigit(), int(n) if n.isdigit() else 0, n))
    width = max((len(r.check) for r in rows), default=10)
    width = min(width, 70)
    for node in nodes:
        mine = [r for r in rows if r.node == node]
        failed = sum(r.outcome is Outcome.FAIL for r in mine)
        lines.append("")
        verdict = "FAIL" if failed else "PASS"
        lines.append(f"node {node}: {verdict} ({len(mine) - failed}/{len(mine)} checks not failed)")
        for r in mine:
            lines.append(f"  {r.outcome.value:4}  {r.check[:width]:{width}}  {r.clause}")
            if r.outcome is Outcome.FAIL and r.reason:
                lines.append(f"        -> {r.reason[:200]}")
    return "\n".join(lines) + "\n"
