"""The CLI without surprises (issue 14), as a user types it against a running system (hil up):
moves checked on arrival, arguments checked before any work, one rule for system names, 1-based
axes, status columns that are never cut and show joint positions, labelled hil mem watch lines."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.cli.main import main
from hil.memory import GlobalMemory

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]  # the first test also waits for hil up

SCARA = Path(__file__).parents[2] / "hil" / "systems" / "scara.toml"


def hil(*args: str, timeout: float = 180, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, env=None if env is None else {**os.environ, **env})


def two_axis_scara(path: Path, name: str) -> Path:
    """scara.toml with joints 1 and 2 only (the plant brakes 3 and 4): fewer processes, a quicker test."""
    head, *axes = SCARA.read_text().split("[[axis]]")
    path.write_text("[[axis]]".join([head.replace('name = "scara"', f'name = "{name}"')
                                     .replace('can = "hil:scara"', f'can = "hil:{name}"'), *axes[:2]]))
    return path


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A 2-axis SCARA up (hil up, detached supervisor) for the module's tests, its axes servo on; its name."""
    name = f"cs{os.getpid()}"
    path = two_axis_scara(tmp_path_factory.mktemp("sys") / "two.toml", name)
    try:
        up = hil("up", str(path))
        assert up.returncode == 0, up.stdout + up.stderr
        on = hil("host", "servo", "on", "--all", "--system", name)  # a running system's name, not a file
        assert on.returncode == 0 and on.stdout.count(": on") == 2, on.stdout + on.stderr
        yield name
    finally:
        down = hil("down", name)
        assert down.returncode == 0, down.stdout + down.stderr


def commands(name: str) -> list[tuple[int, ...]]:
    with GlobalMemory.open(name, side="tool") as mem:
        return [tuple(mem.card(n).command.read()) for n in range(mem.axes)]


# ----------------------------------------------------------------------------------------------- moves

def test_a_move_that_ends_off_target_exits_nonzero(system: str) -> None:
    # before: "moved axes 1 ... 1=0.5375", exit 0, whatever the distance to the target
    move = hil("host", "move", "1=0.3", "--settle", "0", "--timeout", "0", "--tolerance", "1e-6", "--system", system)
    assert move.returncode == 1, move.stdout + move.stderr
    assert move.stdout.startswith("axis 1: target 0.3000, at ")
    assert move.stderr.startswith("error: move not completed: axis 1 is ") and "tolerance 1e-06" in move.stderr
    assert move.stderr.count("\n") == 1


def test_a_move_within_tolerance_succeeds_and_says_so(system: str) -> None:
    move = hil("host", "move", "1=0.1", "2=-0.1", "--system", system)
    assert move.returncode == 0, move.stdout + move.stderr
    lines = move.stdout.splitlines()
    assert lines[-1].startswith("moved axes 1, 2 in ") and lines[-1].endswith("each within 0.005 of its target")
    for axis, target in ((1, 0.1), (2, -0.1)):
        line = next(x for x in lines if x.startswith(f"axis {axis}: "))
        at = float(line.split(" at ")[1].split()[0])
        assert abs(at - target) <= 0.005, line


def test_move_and_log_speak_json(system: str, tmp_path: Path) -> None:
    move = hil("host", "move", "2=0.05", "--json", "--system", system)
    assert move.returncode == 0, move.stdout + move.stderr
    outcome = json.loads(move.stdout)
    assert outcome["ok"] is True and outcome["tolerance"] == 0.005
    axis = outcome["axes"]["2"]
    assert axis["within_tolerance"] and axis["inside_soft_limits"] and abs(axis["position"] - 0.05) <= 0.005
    log = hil("host", "log", "--duration", "0.1", "--output", str(tmp_path / "j.mat"), "--json", "--system", system)
    assert log.returncode == 0, log.stderr
    written = json.loads(log.stdout)
    assert written["mat"] == str(tmp_path / "j.mat") and written["samples"] == 100 and written["can_log"] is None


def test_help_has_no_raw_markup() -> None:
    # before: hil host --help showed ``--system`` and named a wrong option (--can for --can-log)
    from hil.cli.main import build_parser

    parser = build_parser()
    texts = [parser.format_help()]
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for action in subs:
        for sub in action.choices.values():
            texts.append(sub.format_help())
            texts += [s.format_help() for a in sub._actions if isinstance(a, argparse._SubParsersAction)
                      for s in a.choices.values()]
    assert len(texts) > 30 and not [t.splitlines()[0] for t in texts if "``" in t]
    host = next(t for t in texts if t.startswith("usage: hil host [-h]"))
    assert "[--can-log run.log]" in host and "[--can run.log]" not in host


def test_a_move_that_overshoots_the_soft_limit_fails(system: str) -> None:
    # before: 1=2.0 printed success at 2.0789 rad, beyond the 2.0 soft limit, exit 0
    move = hil("host", "move", "1=2.0", "--system", system)
    back = hil("host", "move", "1=0", "--timeout", "5", "--system", system)  # from beyond the limit, back
    assert back.returncode == 0, back.stdout + back.stderr
    if move.returncode == 0:  # the controller did not overshoot: then every sample stayed inside
        assert "beyond" not in move.stdout
    else:
        assert "beyond its soft limits -2..2 (the controller's overshoot)" in move.stderr, move.stderr
    refused = hil("host", "move", "1=2.01", "--system", system)
    assert refused.returncode == 1 and "beyond the joint limits -2..2; refused" in refused.stderr


@pytest.mark.parametrize(("argv", "message"), [
    (["--tolerance", "0"], "--tolerance must be a finite number > 0"),
    (["--tolerance", "nan"], "--tolerance must be a finite number > 0"),
    (["--timeout", "-1"], "--timeout must be a finite number of seconds >= 0"),
    (["--settle", "inf"], "--settle must be a finite number of seconds >= 0"),
])
def test_move_options_are_checked_first(system: str, argv: list[str], message: str) -> None:
    before = commands(system)
    move = hil("host", "move", "1=0.05", *argv, "--system", system)
    assert move.returncode == 1 and move.stderr.startswith(f"error: {message}, got ") and move.stderr.count("\n") == 1
    assert commands(system) == before  # nothing written


# ----------------------------------------------------------------------------------------------- log

@pytest.mark.parametrize(("argv", "message"), [
    (["--duration", "-1", "--output", "{tmp}/a.mat"], "--duration must be a finite number of seconds > 0, got -1"),
    (["--duration", "0", "--output", "{tmp}/a.mat"], "--duration must be a finite number of seconds > 0, got 0"),
    (["--duration", "5", "--output", "/proc/x.mat"], "--output /proc/x.mat: cannot be written"),
    (["--duration", "5", "--output", "{tmp}"], "give a .mat file"),
    (["--duration", "5", "--output", "{tmp}/a.txt"], "give a .mat file"),
    (["--duration", "5", "--output", "{tmp}/a.mat", "--can-log", "{tmp}/c.nope"], "unknown log format '.nope'"),
    (["--duration", "5", "--output", "{tmp}/a.mat", "--can-log", "/proc/c.log"], "--can-log /proc/c.log: cannot"),
])
def test_log_checks_its_arguments_before_recording(system: str, tmp_path: Path, argv: list[str],
                                                   message: str) -> None:
    # before: /proc/x.mat failed after the recording with a scipy message; --duration -1 logged "-1 s", exit 0
    start = time.monotonic()
    log = hil("host", "log", *[a.replace("{tmp}", str(tmp_path)) for a in argv], "--system", system)
    assert log.returncode == 1, log.stdout + log.stderr
    assert log.stderr.startswith("error: ") and log.stderr.count("\n") == 1 and message in log.stderr, log.stderr
    assert time.monotonic() - start < 60  # a limit, not a figure: it never recorded the 5 s
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written


# ----------------------------------------------------------------------------------------------- names

def test_one_rule_for_system_names(system: str, run_dir: Path) -> None:
    # before: hil drive/sync defaulted to hil:default, hil mem to the memory 'default'
    for sub in ("drive", "sync"):
        helped = hil(sub, "--help")
        assert "(default hil:scara)" in " ".join(helped.stdout.split()), helped.stdout
    peek = hil("mem", "peek", "header.axes")  # no memory scara here
    assert peek.returncode == 1 and "no global memory 'scara'" in peek.stderr
    assert "hil mem create" not in peek.stderr and system in peek.stderr  # it names the memory that is up
    by_option = hil("mem", "peek", "--system", system, "header.axes")
    by_m = hil("mem", "peek", "-m", system, "header.axes")
    assert by_option.returncode == 0 and by_option.stdout == by_m.stdout and by_m.stdout.split()[-2] == "2"
    status = hil("status", "--system", system, "--json")
    assert status.returncode == 0, status.stderr
    assert json.loads(status.stdout)["name"] == system
    both = hil("status", system, "--system", "other")
    assert both.returncode == 1 and both.stderr.startswith("error: give the system once")


def test_old_default_memory_name_still_found(capsys: pytest.CaptureFixture[str], run_dir: Path) -> None:
    if (run_dir / "scara.mem").exists() or (run_dir / "default.mem").exists():
        pytest.skip("a memory scara or default exists in this run directory")
    with GlobalMemory.create("default", axes=1):
        try:
            assert main(["mem", "peek", "header.axes"]) == 0
            assert capsys.readouterr().out.split()[-2] == "1"
        finally:
            main(["mem", "remove", "-m", "default"])
            capsys.readouterr()


# ----------------------------------------------------------------------------------------------- axes, status

def test_axes_are_one_based(system: str) -> None:
    dump = hil("mem", "dump", "--system", system, "--axis", "2", "--raw")
    assert dump.returncode == 0 and "# card1.status" in dump.stdout and "# card0" not in dump.stdout
    bad = hil("mem", "dump", "--system", system, "--axis", "3")
    assert bad.returncode == 1 and bad.stderr == f"error: --axis must be 1..2 (memory {system!r} has 2 axes)\n"


def test_status_columns_fit_and_show_positions(system: str) -> None:
    # before: a narrow terminal cut the drive state ("SWITCHE…"); no joint positions
    for width in ("60", "100"):
        status = hil("status", system, env={"COLUMNS": width})
        assert status.returncode == 0, status.stdout + status.stderr
        assert "…" not in status.stdout, status.stdout
        assert all(len(line) <= int(width) for line in status.stdout.splitlines()), status.stdout
    wide = hil("status", system, env={"COLUMNS": "200"}).stdout
    row = next(line for line in wide.splitlines() if line.lstrip("│ ").startswith("1 "))
    assert "OPERATION_ENABLED" in row and " rad" in row, wide
    data = json.loads(hil("status", system, "--json").stdout)
    assert [c["unit"] for c in data["cards"]] == ["rad", "rad"]
    assert all(isinstance(c["position"], float) for c in data["cards"])


def test_mem_watch_labels_its_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    # before: the rows were bare numbers under one header line
    mem_name = f"w{os.getpid()}"
    with GlobalMemory.create(mem_name, axes=1):
        try:
            assert main(["mem", "watch", "-m", mem_name, "header.axes", "card0.status.dac_code", "--count", "2",
                         "--interval", "0.01", "--phys"]) == 0
        finally:
            main(["mem", "remove", "-m", mem_name])
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("t=") and " header.axes=1" in lines[1] and " card0.status.dac_code=" in lines[1]
    assert lines[1].rstrip().endswith(" V"), lines[1]


# ----------------------------------------------------------------------------------------------- DBC

def test_cantools_decodes_every_frame_of_a_recorded_run(system: str, tmp_path: Path) -> None:
    # before: heartbeats (0x701.., the cards' 0x721..), NMT and SDO were "Unknown frame id"; the D/A in LSB
    can_log = tmp_path / "run.log"
    log = hil("host", "log", "--duration", "0.5", "--output", str(tmp_path / "run.mat"), "--can-log", str(can_log),
              "--system", system)
    assert log.returncode == 0, log.stdout + log.stderr
    dbc = Path(__file__).parents[2] / "docs" / "generated" / "hil.dbc"
    with open(can_log) as stdin:
        decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
                                 stdin=stdin, capture_output=True, text=True, timeout=120)
    assert decoded.returncode == 0, decoded.stderr
    lines = decoded.stdout.splitlines()
    assert len(lines) == len(can_log.read_text().splitlines()) > 500
    assert [line for line in lines if "Unknown frame id" in line] == []
    names = {line.split(" :: ")[1].split("(")[0] for line in lines}
    assert {"SYNC", "Drive1_RPDO1", "Drive2_TPDO1", "Node33_Heartbeat", "Node34_Heartbeat"} <= names, names
    command = next(line for line in lines if "Drive1_RPDO1(" in line)
    assert command.rstrip().endswith(" V)"), command  # Analog_Command_Code in volts
