"""The conformance suite passes against freshly started emulated nodes (real processes on a paced
``hil bus serve``), and its report lists every check per node with its clause."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest

from hil.conformance.clauses import Clause, Family
from hil.memory import GlobalMemory

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]
# The card's sample period here: 5 ms, so its heartbeat (counted in samples) keeps time on a loaded
# 2-core machine; at 1 ms it stretches there (see docs/conformance.md, findings).
CARD_PERIOD = 0.005


def test_suite_passes_against_two_emulated_drives(lab: Any) -> None:
    lab.drive(1)
    lab.drive(2)
    result = lab.conformance("--node", "1", "--node", "2")
    assert result.returncode == 0, result.explain()
    cases = result.cases()
    assert cases and all(c["outcome"] != "failed" for c in cases), result.explain()
    for node in ("1", "2"):
        mine = [c for c in cases if c["node"] == node]
        families = {c["family"] for c in mine}
        assert families >= {f.value for f in Family if f is not Family.CARD}, families
        assert all(c["clause"] for c in mine)
        assert f"node {node}: PASS" in result.summary
    named = {c["clause"] for c in cases}
    drive_clauses = {c.text for c in Clause if c.info.family is not Family.CARD}
    assert drive_clauses <= named, drive_clauses - named  # every drive clause was checked
    assert sum(c["outcome"] == "skipped" for c in cases) == 0, [c["name"] for c in cases if c["outcome"] == "skipped"]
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
        assert {c["clause"] for c in cases} == {c.text for c in Clause if c.info.family is Family.CARD}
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
