"""Profile position with python canopen's BaseNode402, as its documentation drives a CiA 402 drive.

    hil bus serve lab &                      # an emulated bus
    hil drive --axis 1 --can hil:lab --mech inertia:3e-4:1e-4 &
    python examples/canopen_402_pp.py --channel lab

From PRE-OPERATIONAL (the state a drive boots into): read the PDO configuration, start the node,
select the mode, enable, then move by the CiA 402 set-point handshake: target position (RPDO4),
controlword bit 4 (new set-point) until the drive acknowledges (statusword bit 12), bit 4 low, wait
for target reached (bit 10). Everything goes through canopen's own API; no SYNC is needed (the
drive's loops run on its own clock until a SYNC comes). Prints one line per move.
"""

from __future__ import annotations

import time

import canopen
from _common import arguments, patient
from canopen.profiles.p402 import BaseNode402

COUNTS_PER_TURN = 2048 * 4  # the drive's encoder: 2048 lines, quadrature
NEW_SETPOINT, TARGET_REACHED, SETPOINT_ACK = 1 << 4, 1 << 10, 1 << 12


def wait_bit(node: BaseNode402, bit: int, value: bool, timeout: float) -> None:
    end = time.monotonic() + timeout
    while bool(node.statusword & bit) != value:
        if time.monotonic() > end:
            raise RuntimeError(f"statusword 0x{node.statusword:04X}: bit 0x{bit:04X} not {int(value)}")
        time.sleep(0.005)


def move(node: BaseNode402, target: int, timeout: float) -> int:
    """One absolute move; the position actual at target reached."""
    node.rpdo[4]["Target position"].raw = target
    node.rpdo[4].transmit()
    node.controlword = 0x000F | NEW_SETPOINT
    wait_bit(node, SETPOINT_ACK, True, timeout)
    node.controlword = 0x000F
    wait_bit(node, TARGET_REACHED, False, timeout)  # the move has begun (or, already there, stays)
    wait_bit(node, TARGET_REACHED, True, timeout)
    return int(node.sdo["Position actual value"].raw)


def main() -> int:
    args = arguments(__doc__ or "")
    network = canopen.Network()
    network.connect(interface="hil", channel=args.channel)
    try:
        node = BaseNode402(args.node, args.eds)
        network.add_node(node)
        patient(node, args.slow)
        node.nmt.wait_for_heartbeat(timeout=5.0 * args.slow)
        node.setup_402_state_machine()  # in PRE-OPERATIONAL: the PDO configuration by SDO
        node.nmt.state = "OPERATIONAL"
        node.op_mode = "PROFILED POSITION"  # RPDO4 carries 0x6060, TPDO2 shows 0x6061
        assert node.op_mode == "PROFILED POSITION", node.op_mode
        node.sdo["Profile velocity"].raw = 600  # rpm
        node.sdo["Profile acceleration"].raw = 6000  # rpm/s
        node.sdo["Profile deceleration"].raw = 6000
        node.state = "OPERATION ENABLED"
        for turns in (2, -1, 0):
            position = move(node, turns * COUNTS_PER_TURN, timeout=10.0 * args.slow)
            print(f"target {turns * COUNTS_PER_TURN} counts: at {position}")
            if abs(position - turns * COUNTS_PER_TURN) > node.sdo["Position window"].raw:
                return 1
        node.state = "SWITCH ON DISABLED"
        node.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
