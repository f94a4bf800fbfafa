"""hil's drive with one more object, a writable DOMAIN, as a process: something long to block-download.

    python domain_drive.py --can hil:NAME --node 1

hil's drive has no writable object longer than 4 bytes (its strings are const), so a download of many
segments and sub-blocks needs this one: 0x2FF0:00, read-write DOMAIN of up to MAX_BYTES, empty at
power-on and after reset node. The SDO server, the node and the loop are the drive's own; only the
object access for 0x2FF0 is added here. ``domain.eds`` declares it for an EDS reader (the conformance
suite's ``--eds``, canopen's RemoteNode).
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from hil.bus.spec import open_bus
from hil.canopen.errors import AbortCode, SdoAbort
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import InertiaLoad

DOMAIN = 0x2FF0
MAX_BYTES = 4096


class DomainDrive(ServoDrive):
    domain = b""

    def _reset(self, application: bool, now: float) -> None:
        if application:
            self.domain = b""
        super()._reset(application, now)

    def sdo_read(self, index: int, subindex: int) -> bytes:
        if index == DOMAIN:
            self._only_sub_0(subindex)
            return self.domain
        return super().sdo_read(index, subindex)

    def sdo_check_write(self, index: int, subindex: int) -> None:
        if index == DOMAIN:
            self._only_sub_0(subindex)
            return
        super().sdo_check_write(index, subindex)

    def sdo_size(self, index: int, subindex: int) -> int | None:
        return None if index == DOMAIN else super().sdo_size(index, subindex)

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        if index == DOMAIN:
            self._only_sub_0(subindex)
            if len(data) > MAX_BYTES:
                raise SdoAbort(AbortCode.LENGTH_TOO_HIGH, f"{len(data)} bytes, at most {MAX_BYTES}")
            self.domain = bytes(data)
            return
        super().sdo_write(index, subindex, data)

    @staticmethod
    def _only_sub_0(subindex: int) -> None:
        if subindex != 0:
            raise SdoAbort(AbortCode.NO_SUBINDEX, f"0x{DOMAIN:04X} is a VAR")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--can", required=True)
    parser.add_argument("--node", type=int, default=1)
    args = parser.parse_args()
    bus = open_bus(args.can)
    drive = DomainDrive(bus, args.node, link=InertiaLoad(args.node, 3e-4))

    def on_term(signum: int, frame: FrameType | None) -> None:
        drive.stop()

    signal.signal(signal.SIGTERM, on_term)
    print(f"domain drive node {args.node} on {args.can}", flush=True)
    try:
        drive.run()
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
