"""A fault rule acts on one segment: the CAN wire by default, another segment by name, or every segment
with "*" (issue 14: the mech segment reuses 0x181-0x184 for its shaft frames, and a rule by identifier
hit them too). On both transports, through the bus's ``inject`` control request."""

from __future__ import annotations

import can
import pytest
from bus_support import BusFactory


def sent_through(name: str, segment: str) -> bytes | None:
    """What a receiver on ``segment`` gets of one 0x181 frame sent there (None: dropped)."""
    channel = name if segment == "" else f"{name}/{segment}"
    with can.Bus(interface="hil", channel=channel) as tx, can.Bus(interface="hil", channel=channel) as rx:
        tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=segment.encode() or b"wire"))
        tx.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"end"))
        first = rx.recv(timeout=5)
        assert first is not None
        return None if bytes(first.data) == b"end" else bytes(first.data)


@pytest.mark.parametrize("transport", ["ring", "relay"])
@pytest.mark.parametrize(("segment", "hits"), [(None, {""}), ("", {""}), ("mech", {"mech"}), ("*", {"", "mech"})])
def test_a_rule_drops_only_on_its_segment(start_bus: BusFactory, transport: str, segment: str | None,
                                          hits: set[str]) -> None:
    name = start_bus("--transport", transport)
    request = {"can_id": 0x181, "count": 2} | ({} if segment is None else {"segment": segment})
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        reply = ctl.request("inject", action="drop", **request)  # type: ignore[attr-defined]
        assert reply["ok"], reply
        where = {None: "on the CAN wire", "": "on the CAN wire", "mech": "on segment mech", "*": "on every segment"}
        assert reply["rule"].endswith(where[segment])
        for seg in ("", "mech"):
            got = sent_through(name, seg)
            assert (got is None) == (seg in hits), (seg, got)
        # a rule of count 2 that hit one segment once is still armed and says where it acts
        info = ctl.request("info")  # type: ignore[attr-defined]
        assert [r.endswith(where[segment]) for r in info["faults"]] == ([] if len(hits) == 2 else [True])


@pytest.mark.parametrize("bad", ["a/b", 7, "x" * 40, "\udcff"])
def test_a_bad_segment_is_refused_and_nothing_is_armed(bus_name: str, bad: object) -> None:
    with can.Bus(interface="hil", channel=bus_name, control_only=True) as ctl:
        reply = ctl.request("inject", action="drop", can_id=0x181, segment=bad)  # type: ignore[attr-defined]
        assert not reply["ok"] and "segment" in reply["error"]
        assert ctl.request("info")["faults"] == []  # type: ignore[attr-defined]
    assert sent_through(bus_name, "") == b"wire"
