"""Every check family is shown able to fail: against a deliberately broken drive (broken_drive.py, a
real process) the suite exits non-zero and its report names the failing clause."""

from __future__ import annotations

from typing import Any

import pytest

from hil.conformance.clauses import Clause

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

# (bug of broken_drive.py, the checks to run (-k), the clause that must fail)
BROKEN = [
    ("heartbeat-period", "test_heartbeat_period", Clause.HEARTBEAT_PERIOD),
    ("sdo-in-stopped", "test_stopped_node_answers_no_sdo", Clause.NMT_STOPPED),
    ("wrong-abort", "test_abort_code", Clause.SDO_ABORT_CODES),
    ("pdo-skip", "test_tpdos_after_every_sync", Clause.PDO_SYNC),
    ("stale-mapping", "test_mapping_change_takes_effect", Clause.PDO_MAPPING),
    ("level-reset", "test_fault_reset_needs_the_rising_edge", Clause.DS402_FAULT_RESET_EDGE),
    ("command-kept", "test_command_before_servo_on_is_ignored", Clause.SEED_COMMAND_IGNORED),
    ("emcy-repeat", "test_one_emcy_per_event", Clause.EMCY_ONCE),
]


@pytest.mark.parametrize(("bug", "checks", "clause"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_drive_fails_naming_the_clause(lab: Any, bug: str, checks: str, clause: Clause) -> None:
    lab.broken_drive(1, bug)
    result = lab.conformance("--node", "1", "-k", checks)
    assert result.returncode == 1, result.explain()
    failed = [c for c in result.cases() if c["outcome"] == "failed"]
    assert failed, result.explain()
    assert {c["clause"] for c in failed} == {clause.text}, result.explain()
    assert any(line.startswith("  FAIL") and clause.text in line for line in result.summary.splitlines()), (
        result.summary)
    assert clause.text in result.stdout  # the readable summary on stdout names it too
    print(result.summary)
