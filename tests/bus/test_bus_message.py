"""The receive path's can.Message: the compiled builder (hil._native.message) makes the same object as
the pure-Python one (hil.bus.wire.decode_frame) for every flag combination."""

from __future__ import annotations

import itertools
import sys

import can
import pytest

from hil.bus import ring, wire


@pytest.mark.skipif(ring._make_message is None, reason="hil._native is not built here (the pure-Python path)")
def test_the_compiled_message_is_decode_frames_message() -> None:
    assert ring._make_message is not None
    for flags, (dlc, data), channel in itertools.product(range(128), [(0, b""), (3, b"abc"), (15, bytes(64))],
                                                          [None, "scara", "scara/mech"]):
        ours = ring._make_message(1_234_567_891, 0x1ABCDEF0, flags, dlc, data, channel)
        theirs = wire.decode_frame(flags, dlc, 0x1ABCDEF0, 1_234_567_891, data, channel)
        assert type(ours) is can.Message
        for name in wire.MESSAGE_SLOTS:
            assert getattr(ours, name) == getattr(theirs, name), (flags, name)
            assert type(getattr(ours, name)) is type(getattr(theirs, name)), (flags, name)
        assert ours.equals(theirs)
    msg = ring._make_message(0, 0x123, 0, 8, b"12345678", None)
    assert sys.getrefcount(msg) == 2  # the builder keeps no reference of its own
    with pytest.raises(TypeError):
        ring._make_message(0, 0x123, 0, 8, bytearray(b"x"), None)  # data comes from a ring record: bytes
