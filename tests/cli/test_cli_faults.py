"""Fault injection scoped to a segment (issue 14): ``hil bus inject NAME drop --id 0x181`` is meant for the
CAN wire, but the mechanical link segment (NAME/mech) reuses 0x181-0x184 for its shaft frames, and the rule
hits them too. The bus server's fault rules (hil/bus/faults.py, the ring's rule table) have no segment yet:
the first test is the reproducer, expected to fail until they do (strict: it says so when it starts passing).
Until then hil bus inject says when a rule reaches the link's identifiers, and --sender scopes it to one node."""

from __future__ import annotations

import can
import pytest

from hil.cli.main import main


@pytest.mark.xfail(strict=True, reason="fault rules match every segment: hil/bus/faults.py has no segment field")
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
    assert main(["bus", "inject", bus_name, "drop", "--id", "0x181"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("drop the next 1 frame(s) matching id 0x181")
    assert err == (f"note: the rule matches every segment of bus {bus_name}, the mech link's 0x181 (shaft of axis 1) "
                   "too; to touch one node's frames only, add --sender CLIENT (hil bus list names them)\n")
    assert main(["bus", "inject", bus_name, "drop", "--id", "0x701"]) == 0  # a heartbeat: no link frame has it
    assert capsys.readouterr().err == ""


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
