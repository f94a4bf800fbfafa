"""A servo on that is not reached says where each axis stands (its card's state and faults, its drive's
state and statusword), so that a user sees at once whether a drive is in FAULT or was never heard."""

from __future__ import annotations

import dataclasses

import pytest
from support import unique_name

from hil.host.session import Host, HostError
from hil.host.system import TimeMode, load_system


@pytest.mark.slow
def test_a_servo_on_not_reached_names_each_axis_state() -> None:
    base = load_system("scara", name=unique_name("servoerr"))
    system = dataclasses.replace(base, axes=base.axes[:2], time_mode=TimeMode.LOCKSTEP)
    with Host.up(system) as host:
        with pytest.raises(HostError) as info:
            host.servo_on(timeout=0.0)  # no sample may pass: the drives are not enabled yet
        text = str(info.value)
        assert "servo on of axes [1, 2]: not reached" in text
        for axis in (1, 2):  # the handshake has not begun: the card runs, its drive waits switched off
            assert f"axis {axis}: card " in text and "drive " in text and "(0x" in text, text
        host.servo_on()  # and the same request, given its time, is reached
        assert host.servo_is_on(1) and host.servo_is_on(2)
