"""hil demo is campaigns/seed000.toml's quick point: the same runs (ids), its logs kept, its table's
step columns as the demo's table; a file without one PID and one adaptive quick run is one typed error."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from hil.campaign.spec import CampaignError, load_campaign
from hil.cli.demo import SEED000, demo_campaign, step_rows


def args(**kw: object) -> argparse.Namespace:
    return argparse.Namespace(**({"campaign": SEED000, "system": None, "duration": None} | kw))


def test_the_demo_runs_are_the_campaigns_quick_runs() -> None:
    demo = demo_campaign(args())
    quick = load_campaign(SEED000, quick=True)
    assert [r.run_id for r in demo.runs] == [r.run_id for r in quick.runs]
    assert sorted(r.params["controller"] for r in demo.runs) == ["adaptive", "pid"]
    assert all(r.keep_logs for r in demo.runs) and not any(r.keep_logs for r in quick.runs)


def test_a_changed_duration_is_another_run() -> None:
    demo = demo_campaign(args(duration=0.5))
    assert all(r.params["duration"] == 0.5 for r in demo.runs)
    assert not {r.run_id for r in demo.runs} & {r.run_id for r in load_campaign(SEED000, quick=True).runs}
    with pytest.raises(CampaignError):
        demo_campaign(args(duration=-1.0))


def test_a_file_without_the_two_controllers_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "one.toml"
    path.write_text(SEED000.read_text().replace('sweep = { controller = ["pid", "adaptive"] }',
                                                'sweep = { controller = ["pid"] }'))
    with pytest.raises(CampaignError, match="one pid and one adaptive"):
        demo_campaign(args(campaign=path))
    with pytest.raises(CampaignError, match=r"missing\.toml"):
        demo_campaign(args(campaign=tmp_path / "missing.toml"))


def test_the_table_is_the_rows_step_columns() -> None:
    row = {f"{m}.{j}": str(v) for j in (1, 2) for m, v in (("rise_time", 0.4521), ("overshoot", 0.471),
           ("settling_time", 0.7019), ("max_error", 0.00471), ("final_error", 0.000912), ("rms_error", 0.30471))}
    never = dict(row, **{"settling_time.2": "", "rise_time.2": ""})
    table = step_rows({"pid": row, "adaptive": never}, (1, 2))
    assert table[1] == ["pid", "1", "0.452", "0.47", "0.702", "0.0047", "0.00091", "0.3047"]
    assert table[4][2] == "" and table[4][4] == "never" and len(table) == 5
