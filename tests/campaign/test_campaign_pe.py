"""The estimates converge on the emulated system (issue 15 part 4): the adaptive law on joints 1-2 of the
SCARA as real processes in lock-step time, the 20 s multisine, its inertia estimates 30 % low, the
converging gains. The relative error of a1, a2, a3, j2 (replayed from the log) must at least halve.
Measured: 0.300 -> 0.103 (docs/campaigns.md); the tracking error after 5 s about 3 mrad.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.campaign.report import write_report
from hil.campaign.run import run_isolated
from hil.campaign.spec import load_campaign

pytestmark = pytest.mark.slow
HERE = Path(__file__).resolve().parent


@pytest.mark.timeout(1200)
def test_the_estimates_halve_their_error_along_the_multisine(tmp_path: Path) -> None:
    campaign = load_campaign(HERE / "pe.toml")
    (spec,) = campaign.runs
    row = run_isolated(spec, tmp_path)
    assert row["status"] == "ok", row["error"]
    assert row["estimate_error_initial"] == pytest.approx(0.3, rel=1e-3)
    assert row["estimate_error_ratio"] < 0.5, row
    assert row["rms(error1, 5)"] < 0.01 and row["rms(error2, 5)"] < 0.01, row
    assert math.isclose(row["emulated_s"], 20.0, abs_tol=0.01)
    assert (tmp_path / "runs" / spec.run_id / "estimates.npz").exists()
    rows = [{k: repr(v) if isinstance(v, float) else str(v) for k, v in row.items()}]
    paths = write_report(campaign, rows, tmp_path)
    assert any(p.name.startswith("estimates-") for p in paths)
