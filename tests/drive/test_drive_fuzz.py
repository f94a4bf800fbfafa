"""10,000 random frames: the drive stays alive and consistent (hypothesis)."""

from __future__ import annotations

import can
import pytest
from drive_support import Wire
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.servo_drive.cia402 import State, state_of

NODE = 1
INTERESTING = [0x000, 0x080, 0x081, 0x181, 0x201, 0x281, 0x301, 0x401, 0x501, 0x581, 0x601, 0x701, 0x602, 0x7FF]
EXAMPLES = 50
FRAMES = 200  # x EXAMPLES = 10,000 frames

ids = st.one_of(st.sampled_from(INTERESTING), st.integers(0, 0x7FF))
sdo_like = st.builds(
    lambda cmd, idx, sub, rest: bytes([cmd, idx & 0xFF, idx >> 8, sub]) + rest,
    st.integers(0, 255),
    st.sampled_from([0x1000, 0x1008, 0x1017, 0x1018, 0x1400, 0x1600, 0x1800, 0x1A00, 0x2110, 0x6040, 0x6060, 0x2100]),
    st.integers(0, 9),
    st.binary(min_size=4, max_size=4),
)
payloads = st.one_of(st.binary(max_size=8), sdo_like)
kinds = st.sampled_from(["data"] * 18 + ["remote", "extended"])
frames = st.tuples(ids, payloads, kinds)


@pytest.mark.slow
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames, min_size=FRAMES, max_size=FRAMES))
def test_random_frames_leave_the_drive_alive_and_consistent(batch: list[tuple[int, bytes, str]]) -> None:
    wire = Wire(NODE)
    node = wire.node
    for cob, data, kind in batch:
        if kind == "remote":
            msg = can.Message(arbitration_id=cob, is_remote_frame=True, dlc=len(data), is_extended_id=False)
        else:
            extended = kind == "extended"
            msg = can.Message(arbitration_id=cob | (0x10000 if extended else 0), data=data, is_extended_id=extended)
        node.handle(msg, wire.now)
        wire.now += 0.0005
        node.poll(wire.now)
    assert node.counters.internal_errors == 0
    # alive: NMT reset communication then pre-operational SDO works
    node.handle(can.Message(arbitration_id=0, data=[0x82, NODE], is_extended_id=False), wire.now)
    assert wire.read(0x1000)[4:8] == (0x00020192).to_bytes(4, "little")
    sw = wire.statusword()
    # consistent: the statusword shows the state the machine is in, the error code matches the alarms
    assert state_of(sw) is node.state
    if node.alarms:
        assert node.state in (State.FAULT, State.FAULT_REACTION_ACTIVE)
        assert node.store.get_int(0x603F) == node.alarms[-1].code
    else:
        assert node.store.get_int(0x603F) == 0
        assert node.store.get_int(0x1001) == 0
    assert all(len(m.data) <= 8 for m in wire.sent)

