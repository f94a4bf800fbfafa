"""1-based axes where hil mem meets the 0-based card windows of the register map (issue 14: a "card 4"
beyond a 4-axis memory said only that the map has no such block)."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from hil.cli.main import main
from hil.memory import GlobalMemory


@pytest.fixture
def memory() -> Iterator[str]:
    name = f"m1b{os.getpid()}"
    with GlobalMemory.create(name, axes=4):
        try:
            yield name
        finally:
            main(["mem", "remove", "-m", name])


@pytest.mark.parametrize("argv", [["peek", "card4.status.dac_code"], ["peek", "card6.status"],
                                  ["poke", "card4.command.setpoint_position", "1"],
                                  ["watch", "card5.status.dac_code", "--count", "1"]])
def test_a_card_window_beyond_the_axes_says_how_they_are_numbered(memory: str, argv: list[str],
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mem", argv[0], "-m", memory, *argv[1:]]) == 1
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.rstrip().endswith(f": the card windows are card0..card3, numbered from 0, for axes 1..4 (memory "
                                 f"{memory!r} has 4 axes)"), err


def test_an_unknown_block_of_an_existing_card_is_not_given_the_hint(memory: str,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mem", "peek", "-m", memory, "card3.nope.x"]) == 1
    assert capsys.readouterr().err == "error: no block 'card3.nope' in the scara map\n"
    assert main(["mem", "peek", "-m", memory, "card3.status.dac_code"]) == 0
    assert "card3.status.dac_code" in capsys.readouterr().out
