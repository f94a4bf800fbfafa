"""hil status's tables at any width (issue 14): the drive state never cut ("SWITCHE…"), the 16-bit memory
heartbeat (it wraps at 65,536) not shown as if it were a count, the 32-bit sample counter whole."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from hil.host.status import CardRow, NodeRow, SystemStatus, render


def status() -> SystemStatus:
    cards = [CardRow(axis=a, state="RUNNING", faults=["DRIVE_FAULT"] if a == 2 else [], drive="SWITCH_ON_DISABLED",
                     algorithm="adaptive_ct v1", samples=70_000 + a, overruns=0, heartbeat=(70_000 + a) % 65_536,
                     position=0.1234 * a, unit="rad") for a in (1, 2, 3, 4)]
    nodes = [NodeRow(f"card{a}", 1000 + a, True, "running", 0, None, f"/tmp/run/card{a}.log") for a in (1, 2, 3, 4)]
    return SystemStatus("scara", "up", "lockstep", None, nodes=nodes, cards=cards)


@pytest.mark.parametrize("width", [60, 80, 200])
def test_status_tables_fold_and_never_cut(width: int) -> None:
    out = io.StringIO()
    Console(file=out, width=width, color_system=None).print(render(status()))
    text = out.getvalue()
    assert "…" not in text and all(len(line) <= width for line in text.splitlines()), text
    assert text.count("SWITCH") == 4 or width < 200  # narrower: the state folds over lines, whole
    if width == 200:  # wide enough for every cell on one line
        for a in (1, 2, 3, 4):
            row = next(line for line in text.splitlines() if line.lstrip("│ ").startswith(f"{a} "))
            assert f"{70_000 + a}" in row and f"{0.1234 * a:.4f} rad" in row, row
            assert f" {(70_000 + a) % 65_536} " not in row  # the wrapping heartbeat is not a column
