"""The conformance suite passes against freshly started emulated nodes (real processes on a paced
``hil bus serve``), and its report lists every check per node with its clause."""

from __future__ import annotations

import re
import subprocess
import sys
from typing import Any

import pytest

from hil.conformance.clauses import Clause, Group
from hil.memory import GlobalMemory

pytestmark = [pytest.mark.slow, pytest.mark.timeout(480)]
CCT_CASES = 127  # the published CCT run against CANopenNode's demo device: 127 cases in 10 groups
# Where hil's drive breaks a rule the suite checks, the case is listed here with why and may fail; any other
# failure fails this test. Remove an entry once fixed (0x2120:00 and 0x605A 3..5 were, the day they were found).
KNOWN_DRIVE_FINDINGS: dict[str, str] = {}  # case -> why it fails on the emulated drive (none today)


def normalized(name: str) -> str:
    """``test_x[node1-a]`` -> ``test_x[a]``, ``test_x[node1]`` -> ``test_x``."""
    return re.sub(r"\[node\d+\]$", "", re.sub(r"\[node\d+-", "[", name))
# The card's sample period here: 5 ms, so its heartbeat (counted in samples) keeps time on a loaded
# 2-core machine; at 1 ms it stretches there (see docs/conformance.md, findings).
CARD_PERIOD = 0.005


def test_suite_passes_against_two_emulated_drives(lab: Any) -> None:
    lab.drive(1)
    lab.drive(2)
    result = lab.conformance("--node", "1", "--node", "2", timeout=420)
    cases = result.cases()
    failed = {normalized(c["name"]) for c in cases if c["outcome"] == "failed"}
    unexpected = sorted(failed - set(KNOWN_DRIVE_FINDINGS))
    assert not unexpected, f"failed, not a known drive finding: {unexpected}\n" + "\n".join(
        line for line in result.summary.splitlines() if "->" in line)
    assert result.returncode == (1 if failed else 0), result.explain()
    for node in ("1", "2"):
        mine = [c for c in cases if c["node"] == node]
        assert len(mine) >= CCT_CASES, len(mine)
        groups = {c["group"] for c in mine}
        assert groups >= {g.value for g in Group if g is not Group.CARD}, groups
        assert all(c["clause"] for c in mine)
        assert f"node {node}: {'FAIL' if failed else 'PASS'} (" in result.summary
    named = {c["clause"] for c in cases}
    drive_clauses = {c.text for c in Clause if c.info.group is not Group.CARD}
    assert drive_clauses <= named, drive_clauses - named  # every drive clause was checked
    skipped = [c for c in cases if c["outcome"] == "skipped"]
    # a skip only for what the drive's EDS does not offer (or block transfer, refused with 0x05040001)
    summary = result.summary
    assert summary.count("skipped: ") == len(skipped), summary
    for line in (ln.strip() for ln in summary.splitlines() if "skipped: " in ln):
        assert ("the EDS declares no" in line or "block transfer not offered" in line), line
    markdown = result.report.with_suffix(".md").read_text()
    assert markdown.startswith(f"# hil conformance on `{lab.can}`") and "| node | group |" in markdown
    print(result.summary)


def test_card_profile_passes_against_card_and_drive(lab: Any) -> None:
    name = f"{lab.name}m"
    mem = GlobalMemory.create(name, axes=1, sample_period=CARD_PERIOD)
    try:
        lab.drive(1, "--param", f"cycle_period={round(CARD_PERIOD * 1e6)}")
        with open(lab.run_dir / f"{name}.card.log", "wb") as log:
            card = lab.processes.hil("card", "--axis", "1", "--can", lab.can, "--memory", name, "--sync-producer",
                                     "--period", str(CARD_PERIOD), "--node-id", "0x21",
                                     stdout=log, stderr=subprocess.STDOUT)
        lab.wait_heartbeat(0x21, card)
        result = lab.conformance("--profile", "card", "--card-node", "0x21", "--card-drive", "1",
                                 "--sync-period", str(CARD_PERIOD))
        assert result.returncode == 0, result.explain()
        cases = result.cases()
        assert {c["clause"] for c in cases} == {c.text for c in Clause if c.info.group is Group.CARD}
        assert all(c["outcome"] == "passed" for c in cases), result.explain()
        print(result.summary)
        # the drive profile must be the drive's only master: refused while the card produces SYNC
        refused = subprocess.run([sys.executable, "-m", "hil.cli.main", "conformance", "--can", lab.can,
                                  "--node", "1"], capture_output=True, timeout=60)
        assert refused.returncode == 1, refused.stdout.decode()[-3000:]
        error = refused.stderr.decode().strip()
        assert error.startswith(f"error: another master produces SYNC on {lab.can}"), error
        assert "use --profile card --card-drive ID" in error
        card.terminate()
        card.wait(timeout=10)
    finally:
        mem.remove()
        mem.close()


def test_bad_options_fail_with_one_line() -> None:
    out = subprocess.run([sys.executable, "-m", "hil.cli.main", "conformance", "--can", "hil:nowhere"],
                         capture_output=True, timeout=60)
    assert out.returncode == 1
    assert out.stderr.decode().strip() == "error: --profile drive needs the drives under test: --node ID (repeatable)"
