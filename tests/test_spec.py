"""The one --can option."""

from __future__ import annotations

import pytest

from hil.bus import open_bus, parse_bus_spec
from hil.errors import ConfigError


@pytest.mark.parametrize(
    ("text", "interface", "channel", "options"),
    [
        ("hil:lab", "hil", "lab", {}),
        ("lab", "hil", "lab", {}),
        ("socketcan:can0", "socketcan", "can0", {}),
        ("virtual:x,receive_own_messages=true,bitrate=500000", "virtual", "x",
         {"receive_own_messages": True, "bitrate": 500000}),
        ("pcan:PCAN_USBBUS1,bitrate=0x7A120,fd=off", "pcan", "PCAN_USBBUS1", {"bitrate": 500000, "fd": False}),
    ],
)
def test_parse(text: str, interface: str, channel: str, options: dict[str, object]) -> None:
    spec = parse_bus_spec(text)
    assert (spec.interface, spec.channel, spec.options) == (interface, channel, options)
    assert parse_bus_spec(str(spec)) == spec


@pytest.mark.parametrize("text", ["", ":x", "hil:", "nosuch:x", "virtual:x,flag", "udp" + "_multicast:224.0.0.1"])
def test_bad_specs_name_the_valid_forms(text: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_bus_spec(text)
    message = str(info.value)
    assert "hil:NAME" in message or "known interfaces" in message


def test_open_virtual() -> None:
    with open_bus("virtual:spec-test") as a, open_bus("virtual:spec-test") as b:
        import can

        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        msg = b.recv(timeout=1)
        assert msg is not None and msg.arbitration_id == 0x123
