"""An SDO-only master: BaseNode402 without PDOs, in PRE-OPERATIONAL, no SYNC, holding the drive enabled.

    hil bus serve lab &
    hil drive --axis 1 --can hil:lab --mech inertia:3e-4:1e-4 &
    python examples/canopen_402_sdo_only.py --channel lab

A master that never starts the node (no NMT start, so no PDO moves) and never sends SYNC: canopen's
BaseNode402 then reads the statusword and writes the controlword and the mode by SDO. The drive's
supervision is CiA's (RPDO deadline monitoring armed only by an RPDO, the heartbeat consumer only
where configured), so nothing faults it: it stays enabled for as long as the master wants, and its
loops run on the drive's own clock. The script runs profile velocity, then homing on the current
position, and prints what it saw.
"""

from __future__ import annotations

import time

import canopen
from _common import arguments, patient
from canopen.profiles.p402 import BaseNode402


def main() -> int:
    args = arguments(__doc__ or "")
    network = canopen.Network()
    network.connect(interface="hil", channel=args.channel)
    try:
        node = BaseNode402(args.node, args.eds)  # no setup_402_state_machine(): no PDOs, SDO only
        network.add_node(node)
        patient(node, args.slow)
        node.nmt.wait_for_heartbeat(timeout=5.0 * args.slow)
        assert node.nmt.state == "PRE-OPERATIONAL", node.nmt.state
        print(f"power-on mode: {node.op_mode}")
        node.op_mode = "PROFILED VELOCITY"
        node.state = "OPERATION ENABLED"
        node.sdo["Target velocity"].raw = 300  # rpm
        end = time.monotonic() + 1.0 * args.slow
        while time.monotonic() < end:  # held enabled, nothing but SDO on the bus
            time.sleep(0.05)
            if node.state != "OPERATION ENABLED":
                print(f"lost OPERATION ENABLED: statusword 0x{node.statusword:04X}")
                return 1
        velocity = node.sdo["Velocity actual value"].raw
        print(f"profile velocity: {velocity} rpm, state {node.state}")
        node.sdo["Target velocity"].raw = 0
        end = time.monotonic() + 2.0 * args.slow
        while abs(node.sdo["Velocity actual value"].raw) > 5 and time.monotonic() < end:
            time.sleep(0.02)  # at standstill before homing on the current position
        node.sdo["Home offset"].raw = 1000
        node.sdo["Homing method"].raw = 37  # the current position is home
        homed = node.homing(timeout=5.0 * args.slow)
        position = node.sdo["Position actual value"].raw
        print(f"homing: {'attained' if homed else 'failed'}, position {position}")
        end = time.monotonic() + 1.0 * args.slow
        while time.monotonic() < end:
            time.sleep(0.05)
        held = node.state == "OPERATION ENABLED"
        print(f"after {2 * args.slow:.0f} s of SDO only: {node.state}")
        node.state = "SWITCH ON DISABLED"
        return 0 if held and homed and abs(velocity - 300) <= 20 else 1
    finally:
        network.disconnect()


if __name__ == "__main__":
    raise SystemExit(main())
