"""Campaign files: runs expanded from fixed, swept and sampled parameters, stable ids, typed one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.campaign.params import configure
from hil.campaign.spec import CampaignError, load_campaign
from hil.errors import ConfigError
from hil.host.system import load_system

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "one_axis.toml").write_text((HERE / "one_axis.toml").read_text())
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_the_sweep_is_every_combination_and_ids_are_stable(tmp_path: Path) -> None:
    text = ('[campaign]\nsystem = "one_axis.toml"\n[fixed]\nduration = 0.5\n'
            '[sweep]\npayload = [0.0, 2.5, 5.0]\ncontroller = ["pid", "adaptive"]\n')
    a = load_campaign(write(tmp_path, text))
    assert len(a.runs) == 6 and a.swept == ("payload", "controller")
    assert all(r.params["duration"] == 0.5 for r in a.runs)
    assert {(r.params["payload"], r.params["controller"]) for r in a.runs} == {
        (p, c) for p in (0.0, 2.5, 5.0) for c in ("pid", "adaptive")}
    b = load_campaign(write(tmp_path, text))
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]
    assert len({r.run_id for r in a.runs}) == 6
    c = load_campaign(write(tmp_path, text.replace("0.5", "0.6")))
    assert not {r.run_id for r in a.runs} & {r.run_id for r in c.runs}  # another parameter: another run


def test_samples_are_seeded_and_quick_replaces_the_sweep(tmp_path: Path) -> None:
    text = ('[campaign]\nsystem = "one_axis.toml"\n[sweep]\ncontroller = ["pid", "adaptive"]\n'
            '[sample]\ncount = 3\nseed = 7\n[sample.ranges]\npayload = [0.0, 5.0]\nfriction = ["joint", "motor"]\n'
            '[quick]\nsweep = { controller = ["pid"] }\nsample = { count = 1 }\n')
    full = load_campaign(write(tmp_path, text))
    assert len(full.runs) == 6
    payloads = [r.params["payload"] for r in full.runs]
    assert all(0.0 <= p <= 5.0 for p in payloads) and len(set(payloads)) == 3
    assert payloads == [r.params["payload"] for r in load_campaign(write(tmp_path, text)).runs]
    quick = load_campaign(write(tmp_path, text), quick=True)
    assert len(quick.runs) == 1 and quick.runs[0].params["controller"] == "pid"


@pytest.mark.parametrize(("text", "message"), [
    ("[sweep]\npayload = [0.0, -1.0]\n", "sweep.payload = -1.0: must be a number 0..100"),
    ("[sweep]\npayloads = [1.0]\n", "unknown parameter 'payloads'"),
    ("[fixed]\ncontroller = \"lqr\"\n", "fixed.controller = 'lqr': must be one of pid, adaptive"),
    ("[campaign]\nmetrics = [\"rms(torque1)\"]\n", "unknown metric"),
    ("[campaign]\nsystem = \"nope\"\n", "campaign.system = 'nope'"),
    ("[fixed]\nfault = { kind = \"melt\", at = 1.0 }\n", "must be one of drop, delay, error"),
    ("[fixed]\npayload = 1.0\n[sweep]\npayload = [2.0]\n", "fixed, swept or sampled"),
    ("[other]\nx = 1\n", "unknown table"),
    ("[campaign\n", "not valid TOML"),
])
def test_a_bad_file_is_one_typed_error(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(CampaignError, match=None) as info:
        load_campaign(write(tmp_path, text))
    assert message in str(info.value) and "\n" not in str(info.value), str(info.value)


@pytest.mark.slow
def test_the_cli_says_one_line_and_lists_runs(tmp_path: Path) -> None:
    bad = write(tmp_path, "[sweep]\npayload = [\"heavy\"]\n")
    proc = subprocess.run([sys.executable, "-m", "hil.cli.main", "campaign", str(bad)], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith("error: campaign file") and "sweep.payload" in proc.stderr
    good = write(tmp_path, "[campaign]\nsystem = \"one_axis.toml\"\n[sweep]\npayload = [0.0, 5.0]\n")
    listed = subprocess.run([sys.executable, "-m", "hil.cli.main", "campaign", str(good), "--list"],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert listed.returncode == 0 and "2 runs" in listed.stdout, listed.stdout + listed.stderr


def test_the_cli_module_is_found_by_the_automatic_discovery() -> None:
    from hil.cli.main import subcommand_names

    assert "campaign" in subcommand_names()


def test_parameters_change_the_system_and_the_firmware() -> None:
    base = load_system("scara")
    system, exp = configure(base, {"payload": 5.0, "controller": "adaptive", "inertia_mismatch": 0.3,
                                   "friction": "motor", "firmware.3.kp": 40.0, "adaptive.kp1": 60.0})
    assert system.plant is not None and system.plant.payload == 5.0
    model, params = exp.firmware[1]
    assert model == "adaptive_ct" and params["kp1"] == 60.0
    assert params["a1_hat"] == pytest.approx(1.3 * exp.true_estimates["a1"])
    assert params["f1_hat"] == pytest.approx(0.000759 * 100**2) and params["c1_hat"] == pytest.approx(0.06867 * 100)
    assert exp.firmware[3] == ("pid", {**dict(base.axis(3).firmware.params), "kp": 40.0})  # type: ignore[union-attr]
    with pytest.raises(ConfigError, match="axis 5"):
        configure(base, {"firmware.5.kp": 1.0})
