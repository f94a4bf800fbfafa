"""A fault by time and kind (issue 15): the card's command frames (RPDO1 of drive 1) dropped from 0.05 s after
the step on, for 100 frames, on the 1-axis system: the drive misses 50 SYNC periods of commands and faults
with an EMCY (docs/drive.md, 0x200A), which the run's emcy_count shows; the same run without the fault has none."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.campaign.run import run_isolated
from hil.campaign.spec import parse_campaign
from hil.canopen.protocol import FunctionCode, cob_id

pytestmark = pytest.mark.slow
HERE = Path(__file__).resolve().parent


@pytest.mark.timeout(900)
def test_a_dropped_command_stream_faults_the_drive(tmp_path: Path) -> None:
    fault = {"kind": "drop", "at": 0.05, "id": cob_id(FunctionCode.RPDO1, 1), "count": 100}
    campaign = parse_campaign({"campaign": {"system": "one_axis.toml", "metrics": ["emcy_count", "max_error.1"]},
                               "fixed": {"duration": 0.3, "settle": 0.02}, "sweep": {"fault": ["none", fault]}},
                              "faults", HERE)
    rows = {r.params["fault"] == "none": run_isolated(r, tmp_path) for r in campaign.runs}
    clean, faulted = rows[True], rows[False]
    assert clean["status"] == "ok" and faulted["status"] == "ok", (clean["error"], faulted["error"])
    assert clean["emcy_count"] == 0 and faulted["emcy_count"] >= 1, (clean, faulted)
    assert clean["can_hash"] != faulted["can_hash"]
    assert faulted["fault"].startswith("{") and '"kind":"drop"' in faulted["fault"]
