"""hil monitor against a running system (hil up): the screen, driven headless by textual's test pilot,
shows every axis with live values and the decoded frames, says in one line that the system stopped
and keeps running; --json streams the same snapshots."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.monitor.app import MonitorApp, headline
from hil.monitor.model import Monitor

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

SCARA = Path(__file__).parents[2] / "hil" / "systems" / "scara.toml"
WAIT = 120.0  # wall s: a limit for the loaded machine, never a figure


def hil(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


def scara_file(path: Path, name: str, axes: int) -> Path:
    """scara.toml under ``name`` with its first ``axes`` joints (the plant brakes the others)."""
    head, *tables = SCARA.read_text().split("[[axis]]")
    path.write_text("[[axis]]".join([head.replace('name = "scara"', f'name = "{name}"')
                                     .replace('can = "hil:scara"', f'can = "hil:{name}"'), *tables[:axes]]))
    return path


@pytest.fixture(params=[4])
def system(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """The SCARA up (``request.param`` axes: 4, the whole system, unless a test asks for fewer), its axes
    servo on; its name. Stopped after the test (idempotent)."""
    name = f"mon{os.getpid()}"
    try:
        up = hil("up", str(scara_file(tmp_path / "system.toml", name, request.param)))
        assert up.returncode == 0, up.stdout + up.stderr
        on = hil("host", "servo", "on", "--all", "--system", name)
        assert on.returncode == 0, on.stdout + on.stderr
        yield name
    finally:
        assert hil("down", name).returncode == 0


async def until(pilot: object, condition: object, what: str) -> None:
    deadline = time.monotonic() + WAIT
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"{what} did not happen within {WAIT:g} s"
        await pilot.pause(0.1)  # type: ignore[attr-defined]


def test_the_screen_shows_live_axes_and_survives_the_system_stopping(system: str, tmp_path: Path) -> None:
    system_file = tmp_path / "system.toml"  # the fixture's file: the whole 4-axis SCARA
    async def drive() -> None:
        app = MonitorApp(Monitor(system), interval=0.2)
        async with app.run_test(size=(160, 60)) as pilot:
            axes = app.query_one("#axes")
            ids = app.query_one("#ids")

            def live() -> bool:
                snap = app.snapshot
                return (snap is not None and snap.problem is None and axes.row_count == 4  # type: ignore[attr-defined]
                        and all(a.drive_state == "OPERATION_ENABLED" for a in snap.axes)
                        and snap.frames_per_s is not None and snap.frames_per_s > 0)

            await until(pilot, live, "four live axes")
            first = [a.samples for a in app.snapshot.axes]  # type: ignore[union-attr]
            await until(pilot, lambda: all(a.samples > n for a, n in zip(app.snapshot.axes, first, strict=True)),  # type: ignore[union-attr]
                        "every axis's sample counter moving")
            for r in range(4):
                row = axes.get_row_at(r)  # type: ignore[attr-defined]
                unit = "m" if r == 2 else "rad"  # joint 3 is the SCARA's prismatic axis
                assert row[0] == str(r + 1) and row[2].endswith(f" {unit}") and row[5] == "OPERATION_ENABLED", row
            await until(pilot, lambda: any(i.name == "Node33_Heartbeat" and i.decoded == "NMT_State=OPERATIONAL"
                                           for i in app.snapshot.ids), "a card's heartbeat decoded")  # type: ignore[union-attr]
            names = {ids.get_row_at(r)[1] for r in range(ids.row_count)}  # type: ignore[attr-defined]
            assert {"SYNC", "Drive1_RPDO1", "Drive2_TPDO1", "Drive1_Heartbeat"} <= names, names
            drive1 = next(n for n in app.snapshot.nodes if n.name == "drive1")  # type: ignore[union-attr]
            assert drive1.nmt == "OPERATIONAL" and drive1.late is not None

            down = await asyncio.to_thread(hil, "down", system)
            assert down.returncode == 0, down.stdout + down.stderr
            await until(pilot, lambda: app.snapshot.problem is not None, "the stop seen")  # type: ignore[union-attr]
            text = headline(app.snapshot)  # type: ignore[arg-type]
            assert "\n" not in text and system in text and ("not running" in text or "went away" in text), text
            assert "Traceback" not in text
            await pilot.pause(1.0)  # still refreshing, nothing raised
            assert app.is_running and app.snapshot.problem is not None  # type: ignore[union-attr]

            up = await asyncio.to_thread(hil, "up", str(system_file))  # the same system again: attached again
            assert up.returncode == 0, up.stdout + up.stderr
            await until(pilot, lambda: app.snapshot.problem is None and axes.row_count == 4  # type: ignore[union-attr,attr-defined]
                        and app.snapshot.frames_per_s is not None, "the restarted system seen")  # type: ignore[union-attr]
            await pilot.press("q")
        assert app.return_code in (0, None)

    asyncio.run(drive())


@pytest.mark.parametrize("system", [2], indirect=True)  # two axes: fewer processes, a quicker test
def test_json_streams_snapshots_and_one_line_when_stopped(system: str) -> None:
    out = hil("monitor", system, "--json", "--count", "10", "--interval", "0.3")
    assert out.returncode == 0, out.stderr
    snaps = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(snaps) == 10 and all(s["problem"] is None for s in snaps)
    assert [a["axis"] for a in snaps[-1]["axes"]] == [1, 2] and snaps[-1]["axes"][0]["unit"] == "rad"
    # a rate needs frames between two refreshes: the first has none, a loaded machine may lag a few
    assert snaps[0]["frames_per_s"] is None and any((s["frames_per_s"] or 0) > 0 for s in snaps[1:])
    assert hil("down", system).returncode == 0
    gone = hil("monitor", system, "--json", "--count", "1")
    assert gone.returncode == 0 and gone.stderr == ""
    assert json.loads(gone.stdout)["problem"] == f"system {system} is not running: waiting for it (hil up)"
