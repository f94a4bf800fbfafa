"""A deliberately broken drive as a process: hil's ServoDrive with one conformance bug.

    python broken_drive.py --can hil:NAME --node 1 --bug level-reset

Each bug breaks one clause family of the conformance suite, so the tests can show that the check
of that family fails, naming its clause, against it:

* ``heartbeat-period`` (NMT): the heartbeat comes every 1.5 x 0x1017;
* ``wrong-abort`` (SDO): a missing subindex is answered with 0x06020000 (no object), not 0x06090011;
* ``pdo-skip`` (PDO): the synchronous TPDOs go out on every second SYNC only;
* ``level-reset`` (CiA 402): fault reset on the level of controlword bit 7, not its rising edge;
* ``emcy-repeat`` (EMCY): the latched alarm's EMCY again on every SYNC in FAULT.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from hil.bus.spec import open_bus
from hil.canopen.errors import AbortCode, SdoAbort
from hil.servo_drive.cia402 import State
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import InertiaLoad

BUGS = ("heartbeat-period", "wrong-abort", "pdo-skip", "level-reset", "emcy-repeat")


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
