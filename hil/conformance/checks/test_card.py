"""The joint card, as much as it shows on CAN (docs/card.md): it has no SDO server and no NMT slave,
so the checks are its SYNC production, its heartbeat (when it has a node id) and the drive it
commands: one D/A-code RPDO per SYNC, CSA12 handshake controlwords in their RPDO, NMT start after the drive's boot-up.
The card's own boot-up is sent once, when it starts; it cannot be asked for again, so it is not checked.
"""

from __future__ import annotations

import itertools
import statistics

import can
import pytest

from hil.conformance.clauses import Clause, clause
from hil.conformance.layouts import Layouts
from hil.conformance.options import Config
from hil.conformance.probe import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE,
    CW_FAULT_RESET,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    HB_OPERATIONAL,
    NMT_RESET_NODE,
    NMT_START,
)
from hil.conformance.tester import HEARTBEAT_BASE, NMT_ID, SYNC_ID, Tester, frame_text, limit, tolerance

pytestmark = pytest.mark.hil_profile("card")

HANDSHAKE = {CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_FAULT_RESET}
SYNC_COUNT = 200


def card_drive(hil_config: Config) -> int:
    if hil_config.card_drive is None:
        pytest.skip("no drive named (--hil-card-drive or --hil-node)")
    return hil_config.card_drive


def sync_log(tester: Tester, period: float, count: int) -> list[can.Message]:
    """Everything from the first SYNC to the ``count``-th one after it."""
    start = tester.mark()
    position, _ = tester.wait_for(tester.is_id(SYNC_ID), limit(1.0) + 10 * period, start, "SYNC from the card")
    first = position
    for _ in range(count):
        position, _ = tester.wait_for(tester.is_id(SYNC_ID), limit(1.0) + 10 * period, position + 1, "SYNC")
    return tester.frames(first, None, position + 1)


@clause(Clause.CARD_SYNC)
def test_sync_period(tester: Tester, hil_config: Config) -> None:
    """SYNC: 0x080 without data, once per sample period"""
    period = hil_config.sync_period
    log = sync_log(tester, period, SYNC_COUNT)
    syncs = [m for m in log if m.arbitration_id == SYNC_ID]
    bad = [frame_text(m) for m in syncs if len(m.data) != 0]
    assert not bad, f"SYNC with data (the DBC declares none, there is no SYNC counter): {bad[:4]}"
    intervals = [float(b.timestamp) - float(a.timestamp) for a, b in itertools.pairwise(syncs)]
    median = statistics.median(intervals)
    allowed = tolerance(max(0.1 * period, 0.0002))
    assert abs(median - period) <= allowed, (
        f"SYNC period (median of {len(intervals)}) {median * 1000:.3f} ms, expected {period * 1000:.3f} ms "
        f"± {allowed * 1000:.3f}")
    # on a grid of period T there are at most span / T + 1 SYNCs (a late one may be sent late, never extra)
    span = float(syncs[-1].timestamp) - float(syncs[0].timestamp)
    most = span / period + 1 + tolerance(0.5)
    assert len(syncs) <= most, f"{len(syncs)} SYNCs in {span * 1000:.1f} ms: more than one producer or off the grid"


@clause(Clause.CARD_HEARTBEAT)
def test_card_heartbeat(tester: Tester, hil_config: Config) -> None:
    """the card's heartbeat: state OPERATIONAL, at its period"""
    if hil_config.card_node is None:
        pytest.skip("the card has no node id (--hil-card-node): it sends no heartbeat")
    period = hil_config.card_heartbeat
    states = []
    stamps = []
    position = tester.mark()
    for _ in range(6):
        position, msg = tester.wait_for(tester.is_heartbeat(hil_config.card_node), limit(3 * period + 0.5), position,
                                        f"heartbeat of the card (node {hil_config.card_node})")
        position += 1
        states.append(msg.data[0] if msg.data else -1)
        stamps.append(float(msg.timestamp))
    assert states == [HB_OPERATIONAL] * 6, f"card heartbeat states {states}, expected 05"
    mean = statistics.fmean(b - a for a, b in itertools.pairwise(stamps))
    allowed = tolerance(max(0.1 * period, 0.005))
    assert abs(mean - period) <= allowed, f"card heartbeat every {mean * 1000:.1f} ms, expected {period * 1000:.0f} ms"


@clause(Clause.CARD_COMMANDS_DRIVE)
def test_card_commands_its_drive(tester: Tester, hil_config: Config, layouts: Layouts) -> None:
    """between two SYNCs one D/A-code RPDO (the DBC's layout) and the drive's per-SYNC TPDO; every
    controlword RPDO (sent on change and as a refresh) a CSA12 handshake command"""
    drive = card_drive(hil_config)
    rpdo = layouts.message(drive, layouts.kind(drive, "Analog_Command_Code", "RPDO"))
    control = layouts.message(drive, layouts.kind(drive, "Controlword", "RPDO"))
    tpdo = layouts.message(drive, layouts.kind(drive, "Speed_Monitor_Voltage", "TPDO"))
    log = sync_log(tester, hil_config.sync_period, SYNC_COUNT)
    at = [i for i, m in enumerate(log) if m.arbitration_id == SYNC_ID]
    problems = []
    for k, (a, b) in enumerate(itertools.pairwise(at)):
        window = log[a + 1:b]
        mine = [m for m in window if m.arbitration_id == rpdo.frame_id]
        if len(mine) != 1:
            problems.append(f"SYNC {k}: {len(mine)} {rpdo.name}")
            continue
        if len(mine[0].data) != rpdo.length:
            problems.append(f"SYNC {k}: {rpdo.name} {frame_text(mine[0])} is not {rpdo.length} bytes")
    for msg in (m for m in log[at[0]:] if m.arbitration_id == control.frame_id):
        if len(msg.data) != control.length:
            problems.append(f"{control.name} {frame_text(msg)} is not {control.length} bytes")
            continue
        decoded = control.decode(bytes(msg.data), decode_choices=False, scaling=False)
        assert isinstance(decoded, dict)
        cw = decoded["Controlword"]
        assert isinstance(cw, int)
        if cw not in HANDSHAKE:
            problems.append(f"controlword 0x{cw:04X} is none of the CSA12 handshake commands")
    assert not problems, f"{len(problems)} problems in {len(at) - 1} SYNC periods: " + "; ".join(problems[:6])
    # the drive answers every SYNC (a TPDO late on a loaded machine may fall after the next SYNC)
    answers = sum(m.arbitration_id == tpdo.frame_id for m in log[at[0]:])
    assert answers >= len(at) - 2, f"{answers} {tpdo.name} of drive {drive} for {len(at)} SYNCs"


@clause(Clause.CARD_NMT_MASTER)
def test_card_starts_its_drive(tester: Tester, hil_config: Config) -> None:
    """the drive is OPERATIONAL; after an NMT reset of the drive the card sends NMT start again"""
    drive = card_drive(hil_config)
    _, beat = tester.wait_for(tester.is_heartbeat(drive), limit(2.0), tester.mark(), f"heartbeat of drive {drive}")
    assert beat.data[0] == HB_OPERATIONAL, (
        f"drive {drive} heartbeat state 0x{beat.data[0]:02X}: the card did not start it")
    start = tester.mark()
    tester.nmt(NMT_RESET_NODE, drive)
    position, _ = tester.wait_for(lambda m: tester.is_heartbeat(drive)(m) and bytes(m.data) == b"\x00", limit(3.0),
                                  start, f"boot-up of drive {drive}")
    tester.wait_for(lambda m: m.arbitration_id == NMT_ID and bytes(m.data) in (bytes([NMT_START, drive]),
                                                                                        bytes([NMT_START, 0])),
                             limit(1.0), position, "NMT start from the card after the drive's boot-up")
    tester.wait_for(lambda m: m.arbitration_id == HEARTBEAT_BASE + drive and bytes(m.data) == bytes([HB_OPERATIONAL]),
                    limit(3.0), position, f"OPERATIONAL heartbeat of drive {drive} after the card's NMT start")
