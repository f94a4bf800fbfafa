"""One option to name a system (issue 14): ``--system`` in hil bus and hil conformance too, beside the older
positional NAME and --can; a bus name given twice, differently, is one line."""

from __future__ import annotations

import json
from collections.abc import Callable

import pytest

from hil.cli.main import main

Hil = Callable[..., tuple[int, str, str]]


@pytest.fixture
def hil(capsys: pytest.CaptureFixture[str]) -> Hil:
    def run(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run


def test_bus_commands_take_the_bus_as_name_or_system(bus_name: str, hil: Hil) -> None:
    by_name = hil("bus", "info", bus_name)
    by_option = hil("bus", "info", "--system", bus_name)
    assert by_name[0] == by_option[0] == 0, by_name[2] + by_option[2]
    assert json.loads(by_option[1])["mode"] == json.loads(by_name[1])["mode"]
    code, out, err = hil("bus", "inject", "--system", bus_name, "drop", "--id", "0x181", "--count", "2")
    assert code == 0 and out.startswith("drop the next 2 frame(s) matching id 0x181"), out + err
    assert hil("bus", "inject", bus_name, "drop")[0] == 0  # the older spelling still works


def test_a_bus_named_twice_differently_is_one_line(bus_name: str, hil: Hil) -> None:
    code, out, err = hil("bus", "info", bus_name, "--system", "other")
    assert code == 1 and out == ""
    assert err == f"error: give the system once: SYSTEM {bus_name!r} or --system 'other'\n"


def test_without_a_name_the_bus_is_the_default_systems(hil: Hil, run_dir: object) -> None:
    from hil.host.teardown import running_systems

    if running_systems():
        pytest.skip("a system is up in this run directory: it would be the default")
    code, _, err = hil("bus", "info")
    assert code == 1 and err.startswith("error: no hil bus named 'scara' is running")


def test_conformance_takes_the_system_instead_of_can(hil: Hil) -> None:
    code, _, err = hil("conformance", "--system", "uniq", "--can", "hil:other", "--node", "1")
    assert code == 1 and err == "error: give the bus once: --system uniq (bus hil:uniq) or --can hil:other\n"
    code, _, err = hil("conformance", "--system", "nosuchbus", "--node", "1")  # a bus of its own: hil:NAME
    assert code == 1 and err.startswith("error: no hil bus named 'nosuchbus' is running"), err
    assert err.count("\n") == 1
