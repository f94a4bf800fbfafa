"""A deliberately broken drive as a process: hil's ServoDrive with one conformance bug.

    python broken_drive.py --can hil:NAME --node 1 --bug level-reset

Each bug breaks one clause family of the conformance suite, so the tests can show that the check
of that family fails, naming its clause, against it:

* ``heartbeat-period`` (NMT): the heartbeat comes every 1.5 x 0x1017;
* ``sdo-in-stopped`` (NMT): a STOPPED node still answers SDO requests;
* ``wrong-abort`` (SDO): a missing subindex is answered with 0x06020000 (no object), not 0x06090011;
* ``pdo-skip`` (PDO): the synchronous TPDOs go out on every second SYNC only;
* ``stale-mapping`` (PDO): a TPDO mapping written by SDO never takes effect;
* ``level-reset`` (CiA 402): fault reset on the level of controlword bit 7, not its rising edge;
* ``command-kept`` (CiA 402 / seed step 3): a command written before servo-on is stored, not ignored;
* ``emcy-repeat`` (EMCY): the latched alarm's EMCY again on every SYNC in FAULT.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

import can

from hil.bus.spec import open_bus
from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.node import NmtState
from hil.canopen.od import Entry, Value
from hil.canopen.pdo import Direction
from hil.servo_drive.cia402 import State
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import InertiaLoad
from hil.servo_drive.objects import COMMAND_OBJECTS

BUGS = ("heartbeat-period", "sdo-in-stopped", "wrong-abort", "pdo-skip", "stale-mapping", "level-reset",
        "command-kept", "emcy-repeat")


class BrokenDrive(ServoDrive):
    bug = ""

    def _send_heartbeat(self) -> None:
        super()._send_heartbeat()
        if self.bug == "heartbeat-period" and self._next_heartbeat is not None:
            self._next_heartbeat += 0.5 * self.store.get_int(0x1017) / 1000.0  # poll() adds the other period

    def sdo_read(self, index: int, subindex: int) -> bytes:
        try:
            return super().sdo_read(index, subindex)
        except SdoAbort as exc:
            if self.bug == "wrong-abort" and exc.code is AbortCode.NO_SUBINDEX:
                raise SdoAbort(AbortCode.NO_OBJECT, "wrong code on purpose") from None
            raise

    def _handle_sync(self, now: float) -> None:
        if self.bug == "pdo-skip" and self.counters.syncs % 2 == 1:
            tpdos, self.tpdos = self.tpdos, []  # this SYNC: no TPDOs
            try:
                super()._handle_sync(now)
            finally:
                self.tpdos = tpdos
            return
        super()._handle_sync(now)

    def _dispatch(self, msg: can.Message, now: float) -> None:
        if self.bug == "sdo-in-stopped" and self.nmt is NmtState.STOPPED and msg.arbitration_id == self._sdo_rx:
            response = self.sdo.handle(bytes(msg.data), now)
            if response is not None:
                self._transmit(self._sdo_tx, response)
            return
        super()._dispatch(msg, now)

    def _compile_pdo(self, direction: Direction, number: int) -> None:
        if self.bug == "stale-mapping" and self.started:
            return  # the mapping compiled at power-on stays
        super()._compile_pdo(direction, number)

    def _on_write(self, entry: Entry, value: Value) -> Value:
        if self.bug == "command-kept" and entry.key in COMMAND_OBJECTS and self.state is not State.OPERATION_ENABLED:
            return value
        return super()._on_write(entry, value)

    def _controlword(self, value: int) -> None:
        if self.bug == "level-reset" and value & 0x80 and self.state is State.FAULT:
            self.previous_controlword = value
            self._fault_reset()  # the level counts: a bug
            return
        super()._controlword(value)

    def _on_sync(self, now: float) -> None:
        super()._on_sync(now)
        if self.bug == "emcy-repeat" and self.state is State.FAULT and self.alarms:
            alarm = self.alarms[0]
            self.emcy(alarm.code, bytes([alarm.number]) + bytes(4))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--can", required=True)
    parser.add_argument("--node", type=int, default=1)
    parser.add_argument("--bug", choices=BUGS, required=True)
    args = parser.parse_args()
    bus = open_bus(args.can)
    BrokenDrive.bug = args.bug
    drive = BrokenDrive(bus, args.node, link=InertiaLoad(args.node, 3e-4))

    def on_term(signum: int, frame: FrameType | None) -> None:
        drive.stop()

    signal.signal(signal.SIGTERM, on_term)
    print(f"broken drive ({args.bug}) node {args.node} on {args.can}", flush=True)
    try:
        drive.run()
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
