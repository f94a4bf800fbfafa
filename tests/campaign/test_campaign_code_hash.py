"""The code hash of a campaign row: the same source gives the same hash, an edited file another, and
report.md says when a table's rows ran different code (their CAN-log hashes need not agree)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from hil.campaign import run as campaign_run
from hil.campaign.report import summary
from hil.campaign.spec import load_campaign

HERE = Path(__file__).resolve().parent


def test_the_code_hash_follows_the_source(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    package = tmp_path / f"codehash{id(tmp_path)}"
    package.mkdir()
    (package / "__init__.py").write_text("X = 1\n")
    (package / "law.py").write_text("GAIN = 2.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(campaign_run, "CODE_PACKAGES", (package.name,))
    try:
        first = campaign_run.code_hash()
        assert campaign_run.code_hash() == first and len(first) == 16
        (package / "law.py").write_text("GAIN = 2.5\n")
        assert campaign_run.code_hash() != first
    finally:
        sys.modules.pop(package.name, None)


def test_the_shipped_code_has_one_hash() -> None:
    assert campaign_run.code_hash() == campaign_run.code_hash()


def test_the_report_flags_rows_of_different_code(tmp_path: Path) -> None:
    campaign = load_campaign(HERE / "tiny.toml")
    rows = [{"run_id": r.run_id, "index": str(r.index), "status": "ok", "error": "", "wall_s": "10.0",
             "start_s": "8.0", "code_hash": code, **{k: str(v) for k, v in r.params.items()},
             **{m: "0.1" for m in campaign.metrics}} for r, code in zip(campaign.runs, ("aaaa", "bbbb"), strict=True)]
    text = summary(campaign, rows, [], tmp_path)
    assert "2 versions of the code" in text and "aaaa" in text and "mean 8.0 s" in text
    same = summary(campaign, [dict(r, code_hash="aaaa") for r in rows], [], tmp_path)
    assert "Code hash aaaa in every run." in same
