"""The readable report (issue 14's surprises): whole titles wrapped between words, skip reasons on the
console, separate passed / skipped / failed counts per node and group, failures with their frames."""

from __future__ import annotations

from hil.conformance.clauses import Clause
from hil.conformance.report import Outcome, Row, markdown_text, summary_text

LONG = ("between any two SYNCs exactly one RPDO1 to its drive, of the DBC's length, controlword one of the "
        "handshake commands; the drive answers every SYNC with its TPDO1 within the deadline")


def row(outcome: Outcome, which: Clause, title: str, reason: str = "", trace: tuple[str, ...] = ()) -> Row:
    return Row("1", outcome, which.text, title, f"t::{title[:8]}", reason, which.info.group.value,
               which.info.reference, trace)


ROWS = [
    row(Outcome.PASS, Clause.SDO_EXPEDITED, LONG),
    row(Outcome.SKIP, Clause.HEARTBEAT_CONSUMER, "heartbeat consumer",
        "the EDS declares no 0x1016:01 (consumer heartbeat time): not offered"),
]


def test_titles_whole_and_skip_reasons_shown() -> None:
    text = summary_text("hil:lab", ROWS)
    assert "node 1: PASS (1 passed, 1 skipped, 0 failed)" in text
    assert "checks not failed" not in text
    assert "  SDO            1 passed, 0 skipped, 0 failed" in text
    assert "skipped: the EDS declares no 0x1016:01 (consumer heartbeat time): not offered" in text
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("    PASS  between"))
    words = " ".join(" ".join(lines[start:start + 3]).split()).removeprefix("PASS ")
    assert words.startswith(LONG), words  # every word whole, none cut
    assert all(len(line) <= 110 for line in lines)


def test_failure_with_frames_and_markdown() -> None:
    failed = row(Outcome.FAIL, Clause.SDO_TOGGLE, "wrong toggle", "abort 0x08000000, expected 0x05030000",
                 ("TX 601#6000000000000000", "RX 581#8000000000000008"))
    text = summary_text("hil:lab", [*ROWS, failed])
    assert "node 1: FAIL (1 passed, 1 skipped, 1 failed)" in text
    assert "-> abort 0x08000000, expected 0x05030000" in text and "RX 581#8000000000000008" in text
    md = markdown_text("hil:lab", [*ROWS, failed])
    assert md.startswith("# hil conformance on `hil:lab`")
    assert "| 1 | SDO | 1 | 0 | 1 |" in md and "| 1 | error control | 0 | 1 | 0 |" in md
    assert "`TX 601#6000000000000000`" in md
