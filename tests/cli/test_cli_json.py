"""``hil conformance --json`` (issue 14): one JSON document on stdout with the verdicts, the pass/skip/fail
counts and every case with its reason, pytest's own text on stderr; against a real drive process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from support import unique_name, wait_clients

from hil.conformance.report import Outcome

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]


def test_conformance_json_is_one_document_of_the_run(start_bus: Any, processes: Any, tmp_path: Path) -> None:
    bus = start_bus(name=unique_name("cj"))
    processes.hil("drive", "--axis", "1", "--can", f"hil:{bus}", "--no-realtime", stdout=subprocess.DEVNULL)
    wait_clients(bus, 1, timeout=60)
    report = tmp_path / "r.xml"
    run = subprocess.run([sys.executable, "-m", "hil.cli.main", "conformance", "--can", f"hil:{bus}", "--node", "1",
                          "-k", "heartbeat", "--json", "--report", str(report)], capture_output=True, text=True,
                         timeout=300)
    data = json.loads(run.stdout)  # the whole of stdout: nothing else mixed in
    assert data["bus"] == f"hil:{bus}"
    assert run.returncode == (1 if data["verdict"] == "FAIL" else 0), run.stderr[-3000:]  # the verdict is the drive's
    cases = data["cases"]
    counts = {k: sum(c["outcome"] == o.value for c in cases) for k, o in
              (("passed", Outcome.PASS), ("skipped", Outcome.SKIP), ("failed", Outcome.FAIL))}
    assert data["counts"] == counts and counts["passed"] > 0
    assert data["verdict"] == ("FAIL" if counts["failed"] else "PASS")
    assert all(c["reason"] for c in cases if c["outcome"] == "FAIL")  # a failure says why
    assert [n["node"] for n in data["nodes"]] == ["1"] and data["nodes"][0]["counts"] == counts
    assert sum(g["counts"]["passed"] for g in data["nodes"][0]["groups"]) == counts["passed"]
    assert all(c["reason"] for c in cases if c["outcome"] == "SKIP")  # a skip says why
    assert all(c["check"] and c["clause"] and c["group"] for c in cases)
    assert "hil conformance summary" in run.stderr  # the human text, on stderr
    text = report.with_suffix(".txt").read_text()  # and the report files as without --json
    assert text.startswith(f"hil conformance on hil:{bus}: {len(cases)} cases, {counts['passed']} passed, "
                           f"{counts['skipped']} skipped, {counts['failed']} failed")
