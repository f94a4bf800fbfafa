"""Fault injection scoped to a segment (issue 14): ``hil bus inject NAME drop --id 0x181`` is meant for the
CAN wire, but the mechanical link segment (NAME/mech) reuses 0x181-0x184 for its shaft frames, and a rule
without a segment hit them too. The first test is the reproducer (expected to fail while hil/bus/faults.py's
rules have no segment); ``--segment`` names one (the CAN wire by default, mech, or '*'); a rule the bus arms
on every segment that reaches the link's identifiers is noted on stderr, and --sender scopes it to one node."""

from __future__ import annotations

import can
import pytest

from hil.bus.faults import FaultRule
from hil.cli.main import main

SEGMENTS = "segment" in FaultRule.__dataclass_fields__  # the bus's fault rules know segments


@pytest.mark.xfail(not SEGMENTS, strict=True, reason="fault rules match every segment: no segment in hil/bus/faults.py")
def test_a_fault_by_identifier_leaves_the_mech_segment_alone(bus_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with can.Bus(interface="hil", channel=f"{bus_name}/mech") as mech_tx, \
            can.Bus(interface="hil", channel=f"{bus_name}/mech") as mech_rx, \
            can.Bus(interface="hil", channel=bus_name) as wire_tx, \
            can.Bus(interface="hil", channel=bus_name) as wire_rx:
        assert main(["bus", "inject", bus_name, "drop", "--id", "0x181", "--count", "1"]) == 0
        capsys.readouterr()
        mech_tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"shaft"))
        wire_tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"tpdo"))
        wire_tx.send(can.Message(arbitration_id=0x182, is_extended_id=False, data=b"next"))
        got = mech_rx.recv(timeout=5)
        assert got is not None and bytes(got.data) == b"shaft"  # the link's frame is not the wire's TPDO
        first = wire_rx.recv(timeout=5)
        assert first is not None and bytes(first.data) == b"next"  # the wire's 0x181 was the one dropped


def test_inject_says_when_a_rule_reaches_the_mech_link(bus_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    every = ["--segment", "*"] if SEGMENTS else []  # unscoped: the bus's default before its rules knew segments
    assert main(["bus", "inject", bus_name, "drop", "--id", "0x181", *every]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("drop the next 1 frame(s) matching id 0x181")
    assert err == (f"note: the rule matches every segment of bus {bus_name}, the mech link's 0x181 (shaft of axis 1) "
                   "too; to touch one node's frames only, add --sender CLIENT (hil bus list names them)\n")
    for ident in ("0x701", "0x123"):  # a heartbeat; an id of axis 35, which no system has
        assert main(["bus", "inject", bus_name, "drop", "--id", ident, *every]) == 0
        assert capsys.readouterr().err == ""
    if SEGMENTS:  # scoped to the wire (the default) or to the link: no note
        for where in ([], ["--segment", "mech"]):
            assert main(["bus", "inject", bus_name, "drop", "--id", "0x181", *where]) == 0
            out, err = capsys.readouterr()
            assert err == "" and out.rstrip().endswith(" on the CAN wire" if not where else " on segment mech"), out


def test_sender_scopes_a_fault_to_one_nodes_frames(bus_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The workaround the note gives: the drive's TPDO 0x181 dropped, the plant's shaft frame 0x181 not."""
    with can.Bus(interface="hil", channel=f"{bus_name}/mech", client_name="plant-x") as mech_tx, \
            can.Bus(interface="hil", channel=f"{bus_name}/mech") as mech_rx, \
            can.Bus(interface="hil", channel=bus_name, client_name="drive-x") as wire_tx, \
            can.Bus(interface="hil", channel=bus_name) as wire_rx:
        assert main(["bus", "inject", bus_name, "drop", "--id", "0x181", "--sender", "drive-x"]) == 0
        assert capsys.readouterr().err == ""
        mech_tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"shaft"))
        wire_tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"tpdo"))
        wire_tx.send(can.Message(arbitration_id=0x182, is_extended_id=False, data=b"next"))
        got = mech_rx.recv(timeout=5)
        assert got is not None and bytes(got.data) == b"shaft"
        first = wire_rx.recv(timeout=5)
        assert first is not None and bytes(first.data) == b"next"
