"""Discoverability (issue 14): hil firmware list / show, hil systems list, hil up --dry-run; each read
from what it describes (the firmware registry and the models' declarations, the shipped profiles, the
system loader), so a model, parameter or profile added later shows without touching the CLI."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import pytest

from firmware_models import REGISTRY, cycle_budget
from hil.bus.spec import DEFAULT_SYSTEM
from hil.cli.main import main
from hil.host.system import load_system, loads_system, profile_names
from hil.host.teardown import running_systems


@pytest.fixture
def hil(capsys: pytest.CaptureFixture[str]) -> Callable[..., tuple[int, str, str]]:
    """``hil(*args)``: the hil command in this process (its parser and code, as typed); exit code, stdout, stderr."""

    def run(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture
def ok(hil: Callable[..., tuple[int, str, str]]) -> Callable[..., str]:
    """``ok(*args)``: the stdout of a hil command that must succeed without a word on stderr."""

    def run(*args: str) -> str:
        code, out, err = hil(*args)
        assert code == 0 and err == "", out + err
        return out

    return run


Hil = Callable[..., tuple[int, str, str]]
Ok = Callable[..., str]


# ----------------------------------------------------------------------------------------------- firmware

def test_firmware_list_names_every_installed_model_once(ok: Ok) -> None:
    lines = ok("firmware", "list").splitlines()
    models = list(REGISTRY)
    assert len(models) >= 5
    for cls in models:
        line = next(x for x in lines if x.split()[0] == cls.name)
        assert cls.description in line and f"v{cls.version}" in line, line
    assert lines[-1] == f"{len(models)} models; their parameters: hil firmware show NAME"


@pytest.mark.parametrize("name", [cls.name for cls in REGISTRY])
def test_firmware_show_is_the_models_own_declaration(ok: Ok, name: str) -> None:
    cls = REGISTRY.get(name)
    data = json.loads(ok("firmware", "show", name, "--json"))
    assert [p["name"] for p in data["parameters"]] == [p.name for p in cls.parameters]
    for shown, spec in zip(data["parameters"], cls.parameters, strict=True):
        assert (shown["units"], shown["default"], shown["minimum"], shown["maximum"], shown["format"]) == (
            spec.units, spec.default, spec.minimum, spec.maximum, spec.fmt.name)
    period = cls.default_sample_period
    assert data["cost"]["budget"] == cycle_budget(period) and data["cost"]["sample_period"] == period
    assert data["cost"]["cycles"] == cls(cls.example_params(period), period, check=False).cycle_cost()
    text = ok("firmware", "show", name)
    assert text.startswith(f"{name} v{cls.version}: {cls.description}\n")
    rows = {line.split()[0]: line for line in text.splitlines()[5:]}
    for spec in cls.parameters:
        row = rows[spec.name].split()
        default = "(required)" if spec.default is None else f"{spec.default:g}"
        assert row[1] == (spec.units or "-") and row[2] == default
        assert row[3] == f"{spec.minimum:g}..{spec.maximum:g}" and row[4] == spec.fmt.name


def test_firmware_show_of_a_cost_that_depends_on_the_parameters_says_so(ok: Ok) -> None:
    text = ok("firmware", "show", "state_space")
    assert "cost: 76 of 20000 cycles per 1 ms sample (0.4 %), with its example parameters (it depends on them)" in text
    assert "cost: 90 of 20000 cycles per 1 ms sample (0.5 %)\n" in ok("firmware", "show", "pid")


def test_firmware_show_of_an_unknown_model_is_one_line(hil: Hil) -> None:
    code, _, err = hil("firmware", "show", "nosuch")
    assert code == 1 and err.count("\n") == 1
    assert err.startswith("error: unknown firmware model 'nosuch' (installed: ") and "pid" in err


# ----------------------------------------------------------------------------------------------- systems

def test_systems_list_has_every_shipped_profile(ok: Ok) -> None:
    lines = ok("systems", "list").splitlines()
    assert len(lines) == len(profile_names()) + 1
    for name in profile_names():
        system = load_system(name)
        line = next(x for x in lines if x.split()[0] == name)
        assert f"{len(system.axes)} axes, {system.time_mode}" in line and system.description in line, line
        assert line.endswith("(default)") == (name == DEFAULT_SYSTEM), line
    data = json.loads(ok("systems", "list", "--json"))
    assert [d["profile"] for d in data] == profile_names()


# ----------------------------------------------------------------------------------------------- hil up --dry-run

@pytest.mark.parametrize("profile", profile_names())
def test_up_dry_run_prints_the_effective_system_and_starts_nothing(ok: Ok, profile: str, tmp_path: Path) -> None:
    name = f"dry{profile}"
    text = ok("up", profile, "--name", name, "--dry-run")
    expected = load_system(profile, name)
    again = loads_system(text, "dry-run", None)
    assert dataclasses.replace(again, source=expected.source) == expected  # every setting, loadable unchanged
    assert f'name = "{name}"' in text and f'can = "hil:{name}"' in text
    assert name not in running_systems()  # nothing started (the run directory stays empty: conftest checks)
    copy = tmp_path / "copy.toml"
    copy.write_text(text)
    assert ok("up", "--dry-run", str(copy)).splitlines()[1:] == text.splitlines()[1:]  # its first line: the source


def test_up_dry_run_fills_in_the_defaults(ok: Ok, tmp_path: Path) -> None:
    path = tmp_path / "small.toml"
    path.write_text('[system]\nname = "small"\n[bus]\ncan = "hil:small"\n[plant]\nmodel = "scara"\n'
                    '[[axis]]\naxis = 1\n')
    text = ok("up", "--dry-run", str(path))
    for line in ('time_mode = "lockstep"', "sample_period = 0.001", 'restart = "on-failure"', "card_node = 33",
                 "drive_node = 1"):
        assert f"\n{line}\n" in text, text
    assert "[axis.limits]\nlower = " in text  # the plant's joint limits, as the loader took them
    assert loads_system(text) == dataclasses.replace(load_system(path), source="<string>")
