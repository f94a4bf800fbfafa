"""``hil mem``: map, peek, poke, dump, watch; bad input gives one line and changes nothing."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest

from hil.cli.main import main
from hil.memory import GlobalMemory
from hil.memory import layout as L


@pytest.fixture
def named(mem_name: str) -> Iterator[GlobalMemory]:
    with GlobalMemory.create(mem_name, axes=2, card_layout="uniq") as mem:
        yield mem


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_map_table_without_a_memory(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "mem", "map", "--layout", "uniq", "--axes", "1")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split() == ["address", "words", "field", "type", "access", "unit"]
    assert any(line.split()[:3] == ["0x0116", "2", "card0.status.position"] for line in lines)
    assert any("card0.sensors.motor_resolver" in line for line in lines)
    assert any("card0.dpram.torque_command" in line for line in lines)
    for axes in ("0", "9", "-1"):  # refused, not taken for the default
        code, _, err = run(capsys, "mem", "map", "--axes", axes)
        assert code == 1 and "--axes must be 1..8" in err, err


def test_map_of_an_open_memory_and_the_default(capsys: pytest.CaptureFixture[str], named: GlobalMemory) -> None:
    code, out, _ = run(capsys, "mem", "map", "-m", named.name)
    assert code == 0 and "card1.sensors.pwm" in out and "card2." not in out  # uniq, 2 axes
    code, out, _ = run(capsys, "mem", "map")
    assert code == 0 and "card3.status.position" in out and "sensors" not in out  # scara, 4 axes


def test_peek_and_poke_fields_and_addresses(capsys: pytest.CaptureFixture[str], named: GlobalMemory) -> None:
    m = named.name
    assert run(capsys, "mem", "poke", "-m", m, "card1.command.setpoint_position", "-1234")[0] == 0
    assert named.card(1).command.setpoint_position == -1234
    code, out, _ = run(capsys, "mem", "peek", "-m", m, "card1.command.setpoint_position")
    assert code == 0 and "-1234" in out
    addr = named.card(1).command.address + 6
    code, out, _ = run(capsys, "mem", "peek", "-m", m, hex(addr))
    assert code == 0 and "card1.command.setpoint_position" in out and "-1234" in out
    run(capsys, "mem", "poke", "-m", m, "card1.command.control_mode", "velocity")
    assert named.card(1).command.read().phys.control_mode.name == "VELOCITY"
    run(capsys, "mem", "poke", "-m", m, "--phys", "card1.command.feedforward", "-2.5")
    assert named.card(1).command.phys.feedforward == pytest.approx(-2.5)
    run(capsys, "mem", "poke", "-m", m, "0x1000", "0xabcd")
    assert named.read_word(0x1000) == 0xABCD
    run(capsys, "mem", "poke", "-m", m, "--side", "card", "card0.sensors.pwm", "24")
    assert named.card(0).sensors.pwm == 24
    run(capsys, "mem", "poke", "-m", m, "--force", "card0.status.card_state", "FAULT")
    assert named.card(0).status.read().phys.card_state.name == "FAULT"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["card0.status.position", "5"], "written by the card"),  # other side's field
        (["header.magic", "5"], "read-only"),
        (["--force", "header.axes", "1"], "read-only"),
        (["0x0107", "5"], "misaligned"),  # second word of a 32-bit field
        (["0x8000", "5"], "outside the map"),
        ([f"{L.Region.TOP_RESERVED:#06x}", "5"], "reserved"),
        (["-1", "5"], "outside the map"),
        (["card0.command.setpoint_position", "12abc"], "not an integer"),
        (["card0.command.feedforward", "5000"], "outside -2048..2047"),
        (["--phys", "card0.command.feedforward", "11"], "outside"),
        (["card0.command.control_mode", "FAST"], "unknown value"),
        (["card0.command.nothing", "1"], "no field"),
        (["nocard.status.x", "1"], "no block"),
        (["0x1000", "0x10000"], "-32768..65535"),
        (["0x1000", "x"], "not an integer"),
        (["card0.command.seq", "1"], "consistency protocol"),
    ],
)
def test_bad_pokes_are_one_line_and_change_nothing(
    capsys: pytest.CaptureFixture[str], named: GlobalMemory, argv: list[str], message: str
) -> None:
    before = named.image()
    code, out, err = run(capsys, "mem", "poke", "-m", named.name, *argv)
    assert code == 1
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err
    assert out == ""
    assert named.image() == before


def test_peek_a_whole_block(capsys: pytest.CaptureFixture[str], named: GlobalMemory) -> None:
    named.card(1).command.write(setpoint_position=99)
    code, out, _ = run(capsys, "mem", "peek", "-m", named.name, "card1.command")
    assert code == 0
    assert [line.split()[1] for line in out.splitlines()][:3] == ["card1.command.seq", "card1.command.servo_request",
                                                                 "card1.command.reset_request"]
    assert "99" in next(line for line in out.splitlines() if "setpoint_position" in line)


def test_peek_errors(capsys: pytest.CaptureFixture[str], named: GlobalMemory) -> None:
    code, _, err = run(capsys, "mem", "peek", "-m", named.name, "0x0010")
    assert code == 1 and "bus error" in err
    code, _, err = run(capsys, "mem", "peek", "-m", "no-such-mem", "0")
    assert code == 1 and "no global memory" in err


def test_dump_shows_names_raw_and_physical(capsys: pytest.CaptureFixture[str], named: GlobalMemory) -> None:
    with GlobalMemory.open(named.name, side="card", card=1) as card:
        card.card(1).status.write(dac_code=1024, position=77)
    code, out, _ = run(capsys, "mem", "dump", "-m", named.name, "--card", "1")
    assert code == 0
    line = next(x for x in out.splitlines() if "card1.status.dac_code" in x)
    assert "1024" in line and "5 V" in line
    assert "# card1.sensors" in out and "card0" not in out
    code, out, _ = run(capsys, "mem", "dump", "-m", named.name, "--raw")
    line = next(x for x in out.splitlines() if "card1.status.dac_code" in x)
    assert line.split()[-1] == "1024"
    assert "# header" in out and "# download.request" in out


def test_watch_prints_live_values(capsys: pytest.CaptureFixture[str], named: GlobalMemory) -> None:
    code, out, _ = run(capsys, "mem", "watch", "-m", named.name, "header.host_heartbeat", "card0.status.position",
                       "--count", "3", "--interval", "0.01")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split() == ["time", "header.host_heartbeat", "card0.status.position"] and len(lines) == 4
    code, _, err = run(capsys, "mem", "watch", "-m", named.name, "card0.status.nope", "--count", "1")
    assert code == 1 and "no field" in err


@pytest.mark.parametrize(("argv", "message"), [
    (["watch", "header.axes", "--interval", "nan"], "--interval must be"),
    (["watch", "header.axes", "--interval", "inf"], "--interval must be"),
    (["watch", "header.axes", "--interval", "-1"], "--interval must be"),
    (["watch", "header.axes", "--count", "-2"], "--count must be"),
    (["peek", "1.5"], "no block"),
    (["peek", "[]"], "is not BLOCK.FIELD"),
    (["poke", "0x1000", "1.5"], "not an integer word value"),
    (["poke", "card0.command.feedforward", "nan", "--phys"], "not a finite number"),
    (["poke", "card0.command.feedforward", "1e400", "--phys"], "not a finite number"),
    (["poke", "card0.command.setpoint_position", "0x"], "not an integer"),
    (["dump", "--card", "9"], "--card must be"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_bad_arguments_are_one_typed_line_and_change_nothing(
    capsys: pytest.CaptureFixture[str], named: GlobalMemory, argv: list[str], message: str
) -> None:
    before = named.image()
    code, out, err = run(capsys, "mem", argv[0], "-m", named.name, *argv[1:])
    assert code == 1, (out, err)
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err
    assert named.image() == before


def test_real_command_line_process(processes: object, mem_name: str) -> None:
    create = processes.hil("mem", "create", "-m", mem_name, "--axes", "2",  # type: ignore[attr-defined]
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert create.wait(timeout=30) == 0
    poke = processes.hil("mem", "poke", "-m", mem_name, "card1.command.servo_request", "ON",  # type: ignore[attr-defined]
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert poke.wait(timeout=30) == 0
    bad = processes.hil("mem", "poke", "-m", mem_name, "0x0106", "zz",  # type: ignore[attr-defined]
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, err = bad.communicate(timeout=30)
    assert bad.returncode == 1 and err.decode().startswith("error: ") and err.count(b"\n") == 1
    with GlobalMemory.open(mem_name) as mem:
        assert mem.card(1).command.servo_request == 1
    remove_ = processes.hil("mem", "remove", "-m", mem_name)  # type: ignore[attr-defined]
    assert remove_.wait(timeout=30) == 0
