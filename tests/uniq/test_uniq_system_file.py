"""The system file's seed 002 tables (docs/host.md): ``[axis.amplifier]`` and ``[axis.uniq]`` in a
``layout = "uniq"`` system, checked when the file is loaded, and the nodes ``hil up`` builds from them."""

from __future__ import annotations

from importlib import resources

import pytest

from hil.host.processes import Role, build_nodes
from hil.host.system import SystemFileError, load_system, loads_system

UNIQ = resources.files("hil").joinpath("systems", "uniq.toml").read_text()
AXIS1 = "[[axis]]\naxis = 1\n[axis.uniq]\nroutine = \"seed\"\n"


def test_the_uniq_profile_is_three_amplifiers_and_three_uniq_cards() -> None:
    s = load_system("uniq")
    assert s.is_uniq and all(a.uniq is not None and a.firmware is None for a in s.axes)
    nodes = build_nodes(s, with_cards=True)
    modules = ["io", "observer", "trajectory", "controller", "storage", "logger"]  # in the order they run
    assert [n.name for n in nodes] == ["bus", "plant", "amp1", "amp2", "amp3", "uniq1", "uniq2", "uniq3",
                                       *(f"vme-{m}" for m in modules), "sync"]
    for m in modules:  # every support module drives every axis from the plant's pose, with the same settings
        vme = next(n for n in nodes if n.name == f"vme-{m}").argv
        assert vme[vme.index("--module") + 1] == m
        assert vme[vme.index("--axes") + 1] == "1,2,3" and vme[vme.index("--start") + 1] == "0.0,-1.5707963,0.0"
        assert vme[vme.index("--mode") + 1] == "current" and vme[vme.index("--kp") + 1] == "2000,2000,2000"
    assert not any(n.role in (Role.DRIVE, Role.CARD) for n in nodes)
    card3 = next(n for n in nodes if n.name == "uniq3").argv
    assert card3[card3.index("--routine") + 1] == "seed" and card3[card3.index("--memory") + 1] == "uniq"


def test_amplifier_and_card_settings_reach_both_processes() -> None:
    text = UNIQ.replace(AXIS1, "[[axis]]\naxis = 1\n[axis.amplifier]\ninductance = 158e-6\npwm_frequency = 78125\n"
                              "[axis.uniq]\nroutine = \"fixed\"\nkp = 0.25\n", 1)
    s = loads_system(text, "two.toml")
    ax = s.axis(1)
    assert ax.uniq is not None and ax.uniq.routine == "fixed" and ax.uniq.kp == 0.25
    nodes = {n.name: n.argv for n in build_nodes(s, with_cards=True)}
    assert "inductance=0.000158" in nodes["amp1"] and "pwm_frequency=78125" in nodes["amp1"]
    assert "inductance=0.000158" in nodes["uniq1"] and "kp=0.25" in nodes["uniq1"]  # its gains follow the motor
    assert "kp=0.25" not in nodes["amp1"] and "inductance=0.000158" not in nodes["amp2"]


BAD = [
    (AXIS1, AXIS1 + "[axis.amplifier]\ncolour = 1\n", r"\[\[axis\]\] #1\.amplifier = .*unknown amplifier parameter"),
    (AXIS1, AXIS1 + "[axis.amplifier]\ninductance = -1.0\n", r"\[\[axis\]\] #1\.amplifier = .*inductance"),
    (AXIS1, AXIS1 + "[axis.amplifier]\ninductance = \"big\"\n", r"amplifier\.inductance = 'big': must be a number"),
    (AXIS1, AXIS1.replace('"seed"', '"buggy"'), r"#1\.uniq\.routine = 'buggy': must be one of seed, fixed"),
    (AXIS1, AXIS1 + "kp = 0\n", r"\[\[axis\]\] #1\.uniq\.kp = 0\.0: must be a finite number > 0"),
    (AXIS1, AXIS1 + "[axis.firmware]\nmodel = \"pid\"\n", r"\[\[axis\]\] #1\.firmware = .*no C50 firmware"),
    ("sample_period = 0.001", "sample_period = 0.0011", r"system\.sample_period = 0\.0011: .*125 us"),
]


@pytest.mark.parametrize(("old", "new", "message"), BAD, ids=[b[2][:40] for b in BAD])
def test_bad_uniq_tables_name_the_key_and_value(old: str, new: str, message: str) -> None:
    assert old in UNIQ
    with pytest.raises(SystemFileError, match=message):
        loads_system(UNIQ.replace(old, new, 1), "bad.toml")


def test_a_scara_system_refuses_uniq_tables() -> None:
    scara = resources.files("hil").joinpath("systems", "scara.toml").read_text()
    text = scara.replace("drive_node = 1\n", "drive_node = 1\n[axis.amplifier]\ninductance = 1e-4\n", 1)
    with pytest.raises(SystemFileError, match=r"#1\.amplifier = .*only a system with layout = \"uniq\""):
        loads_system(text, "bad.toml")


def test_the_vme_table_round_trips_through_the_effective_system_file() -> None:
    from hil.cli.systems import system_toml

    s = load_system("uniq")
    again = loads_system(system_toml(s))
    assert again.vme == s.vme and [a.uniq for a in again.axes] == [a.uniq for a in s.axes]  # --dry-run keeps them


@pytest.mark.parametrize(("new", "message"), [
    ('[vme]\nmode = "torque"', "vme.mode"),
    ("[vme]\nkp = [1.0, 2.0]", "vme.kp"),
    ("[vme]\ngain = 3", "unknown key"),
])
def test_bad_vme_tables_name_the_key(new: str, message: str) -> None:
    base = UNIQ.split("[vme]")[0]
    with pytest.raises(SystemFileError, match=message):
        loads_system(base + new + "\n")
