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
* ``emcy-repeat`` (EMCY): the latched alarm's EMCY again on every SYNC in FAULT;
* ``eds-default`` (EDS): the const 0x2005 reads another value than the EDS's default;
* ``ro-writable`` (EDS, SDO): a download into the read-only 0x1001 is taken;
* ``no-error-register`` (OD, EDS): 0x1001 answers "no object";
* ``specifier-code`` (SDO): an unknown command specifier is aborted 0x08000000, not 0x05040001;
* ``range-code`` (SDO): a value outside the limits is aborted 0x08000000, not 0x06090030;
* ``answer-client-abort`` (SDO): the server answers a client's abort with an abort;
* ``stop-ignored`` (NMT): NMT stop is ignored in PRE-OPERATIONAL;
* ``reset-comm-all`` (NMT): reset communication restores the application objects too;
* ``unknown-nmt-resets`` (NMT): an unknown NMT command resets the node;
* ``pdo-rules-off`` (PDO): PDO parameters written without the CiA 301 rules (valid bit, sub 0, limits);
* ``rpdo-length-silent`` (PDO, EMCY): an RPDO of the wrong length is dropped without EMCY;
* ``sync-fixed`` (SYNC): the SYNC consumer stays on 0x080 whatever 0x1005 says;
* ``mode-display-stuck`` (CiA 402): 0x6061 always shows the power-on mode;
* ``halt-disables`` (CiA 402): controlword bit 8 (halt) disables operation;
* ``wo-readable`` (SDO, EDS): a write-only object uploads (0 bytes of its size) instead of 0x06010001;
* ``timeout-code`` (SDO): a transfer the client left open is aborted 0x08000000, not 0x05040000;
* ``block-crc-init`` (SDO): the block CRC starts from 0xFFFF (CRC-16/CCITT-FALSE), not 0 (XMODEM);
* ``block-crc-ignored`` (SDO): a block download's wrong CRC is taken;
* ``block-crc-forced`` (SDO): the block download CRC is checked when the client said it has none;
* ``block-seq-ignored`` (SDO): a block download segment is taken whatever its sequence number;
* ``block-size-any`` (SDO): a block upload takes block sizes 0 and 128 (as 127);
* ``block-length-code`` (SDO): a block download of more or fewer bytes than announced (or than the
  object has) is aborted 0x08000000, not 0x06070010/12/13;
* ``block-last-n`` (SDO): a block upload's end says 0 unused bytes, whatever the last segment held;
* ``pp-never-reached`` (CiA 402): in profile position the statusword never shows target reached (bit 10);
* ``homing-never-attained`` (CiA 402): in homing the statusword never shows homing attained (bit 12);
* ``pv-half-speed`` (CiA 402): profile velocity runs at half of 0x60FF;
* ``halt-ignored-pv`` (CiA 402): halt (bit 8) does nothing in profile velocity.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType
from typing import Any

import can

from hil.bus.spec import open_bus
from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.node import NmtState
from hil.canopen.od import Entry, Value
from hil.canopen.pdo import SYNCHRONOUS_MAX, Direction, PdoChannel
from hil.canopen.protocol import (
    SDO_BLOCK_LAST,
    ClientCommand,
    CommObject,
    Controlword,
    FunctionCode,
    NmtCommand,
    Statusword,
    sdo_crc,
    sdo_specifier,
)
from hil.canopen.sdo import abort_frame
from hil.canopen.sdo_block import BlockDownload, BlockUpload, Writer
from hil.servo_drive.cia402 import State
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import InertiaLoad
from hil.servo_drive.objects import COMMAND_OBJECTS, DRIVE_OD, K_MODES_DISPLAY

MODES_DISPLAY_KEY = K_MODES_DISPLAY
MODES_DISPLAY_DEFAULT = DRIVE_OD.entry(*K_MODES_DISPLAY).default

BUGS = ("heartbeat-period", "sdo-in-stopped", "wrong-abort", "pdo-skip", "stale-mapping", "level-reset",
        "command-kept", "emcy-repeat", "eds-default", "ro-writable", "no-error-register", "specifier-code",
        "range-code", "answer-client-abort", "stop-ignored", "reset-comm-all", "unknown-nmt-resets", "pdo-rules-off",
        "rpdo-length-silent", "sync-fixed", "mode-display-stuck", "halt-disables", "wo-readable", "timeout-code",
        "block-crc-init", "block-crc-ignored", "block-crc-forced", "block-seq-ignored", "block-size-any",
        "block-length-code", "block-last-n", "pp-never-reached", "homing-never-attained", "pv-half-speed",
        "halt-ignored-pv")
ENCODER_MULTIPLIER = 0x2005  # const 4 in the drive's EDS
ERROR_REGISTER = int(CommObject.ERROR_REGISTER)
UNKNOWN_SPECIFIER = 7
HALT = int(Controlword.HALT)
CONTROLWORD, STATUSWORD, TARGET_VELOCITY = 0x6040, 0x6041, 0x60FF
MODE_PP, MODE_PV, MODE_HOMING = 1, 3, 6
BLOCK_UPLOAD_INITIATE = (0xA0, 0xA4)  # ccs 5, cs 0, without / with CRC
SDO_TIMEOUT = int(AbortCode.TIMEOUT).to_bytes(4, "little")
LENGTH_CODES = (AbortCode.LENGTH_MISMATCH, AbortCode.LENGTH_TOO_HIGH, AbortCode.LENGTH_TOO_LOW)


def crc_from_ffff(data: bytes, crc: int = 0) -> int:  # the start value ignored: 0xFFFF
    return sdo_crc(data, 0xFFFF)


class CrcInitDownload(BlockDownload):
    crc_of = staticmethod(crc_from_ffff)


class CrcInitUpload(BlockUpload):
    crc_of = staticmethod(crc_from_ffff)


class CrcIgnoredDownload(BlockDownload):
    def _end(self, command: int, data: bytes, access: Writer) -> bytes:
        self.crc = False
        return super()._end(command, data, access)


class CrcForcedDownload(BlockDownload):
    def __init__(self, index: int, subindex: int, crc: bool, size: int | None, blksize: int) -> None:
        super().__init__(index, subindex, True, size, blksize)


class SeqIgnoredDownload(BlockDownload):
    def _segment(self, command: int, data: bytes) -> bytes | None:
        return super()._segment((command & SDO_BLOCK_LAST) | (self._seqno + 1), data)


class LengthCodeDownload(BlockDownload):
    def _end(self, command: int, data: bytes, access: Writer) -> bytes:
        try:
            return super()._end(command, data, access)
        except SdoAbort as exc:
            if exc.code in LENGTH_CODES:
                raise SdoAbort(AbortCode.GENERAL, "wrong code on purpose") from None
            raise


class LastNUpload(BlockUpload):
    def end_frame(self) -> bytes:
        frame = super().end_frame()
        return bytes([frame[0] & ~0x1C]) + frame[1:]


BLOCK_CLASSES: dict[str, tuple[type[BlockDownload], type[BlockUpload]]] = {
    "block-crc-init": (CrcInitDownload, CrcInitUpload),
    "block-crc-ignored": (CrcIgnoredDownload, BlockUpload),
    "block-crc-forced": (CrcForcedDownload, BlockUpload),
    "block-seq-ignored": (SeqIgnoredDownload, BlockUpload),
    "block-length-code": (LengthCodeDownload, BlockUpload),
    "block-last-n": (BlockDownload, LastNUpload),
}


class BrokenDrive(ServoDrive):
    bug = ""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.bug in BLOCK_CLASSES:
            self.sdo.block_download, self.sdo.block_upload = BLOCK_CLASSES[self.bug]

    def _transmit(self, cob_id: int, data: bytes, *args: Any, **kwargs: Any) -> None:
        if self.bug == "timeout-code" and cob_id == self._sdo_tx and data[0] == 0x80 and data[4:8] == SDO_TIMEOUT:
            data = data[:4] + int(AbortCode.GENERAL).to_bytes(4, "little")
        super()._transmit(cob_id, data, *args, **kwargs)

    def _send_heartbeat(self) -> None:
        super()._send_heartbeat()
        if self.bug == "heartbeat-period" and self._next_heartbeat is not None:
            self._next_heartbeat += 0.5 * self.store.get_int(0x1017) / 1000.0  # poll() adds the other period

    def sdo_read(self, index: int, subindex: int) -> bytes:
        if self.bug == "no-error-register" and index == ERROR_REGISTER:
            raise SdoAbort(AbortCode.NO_OBJECT, "mandatory object missing on purpose")
        try:
            data = super().sdo_read(index, subindex)
        except SdoAbort as exc:
            if self.bug == "wo-readable" and exc.code is AbortCode.WRITE_ONLY:
                return bytes(self.od.entry(index, subindex).dtype.size or 1)
            if self.bug == "wrong-abort" and exc.code is AbortCode.NO_SUBINDEX:
                raise SdoAbort(AbortCode.NO_OBJECT, "wrong code on purpose") from None
            raise
        if self.bug == "eds-default" and index == ENCODER_MULTIPLIER:
            return bytes([data[0] + 1]) + data[1:]
        return data

    def sdo_check_write(self, index: int, subindex: int) -> None:
        if self.bug == "ro-writable" and index == ERROR_REGISTER:
            return
        super().sdo_check_write(index, subindex)

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        if self.bug == "ro-writable" and index == ERROR_REGISTER:
            return  # taken (and dropped)
        if self.bug == "pv-half-speed" and index == TARGET_VELOCITY:
            data = self.sdo_write_pv(data)
        try:
            super().sdo_write(index, subindex, data)
        except SdoAbort as exc:
            if self.bug == "range-code" and exc.code is AbortCode.VALUE_RANGE:
                raise SdoAbort(AbortCode.GENERAL, "wrong code on purpose") from None
            raise

    def write(self, entry: Entry, value: Value) -> None:
        super().write(entry, value)
        if self.bug == "sync-fixed" and entry.index == CommObject.COB_ID_SYNC:
            self._sync_cob = int(FunctionCode.SYNC)
            self._accepted = None

    def _check_pdo_write(self, entry: Entry, value: Value, direction: Direction, is_map: bool, number: int) -> None:
        if self.bug != "pdo-rules-off":
            super()._check_pdo_write(entry, value, direction, is_map, number)

    def _handle_rpdo(self, rpdo: PdoChannel, msg: can.Message, data: bytes, now: float) -> None:
        if self.bug == "rpdo-length-silent" and len(data) != rpdo.size:
            return
        super()._handle_rpdo(rpdo, msg, data, now)

    def _handle_nmt(self, msg: can.Message, data: bytes, now: float) -> None:
        if len(data) == 2 and data[1] in (0, self.node_id):
            if self.bug == "stop-ignored" and data[0] == NmtCommand.STOP and self.nmt is NmtState.PRE_OPERATIONAL:
                return
            if self.bug == "unknown-nmt-resets" and data[0] not in set(NmtCommand):
                data = bytes([NmtCommand.RESET_NODE, data[1]])
            if self.bug == "reset-comm-all" and data[0] == NmtCommand.RESET_COMMUNICATION:
                data = bytes([NmtCommand.RESET_NODE, data[1]])
        super()._handle_nmt(msg, data, now)

    def _on_read(self, entry: Entry) -> Value:
        if self.bug == "mode-display-stuck" and entry.key == MODES_DISPLAY_KEY:
            return MODES_DISPLAY_DEFAULT
        value = super()._on_read(entry)
        if entry.index == STATUSWORD and isinstance(value, int):
            mode = self.store.get_int(*MODES_DISPLAY_KEY)
            if self.bug == "pp-never-reached" and mode == MODE_PP:
                return value & ~int(Statusword.TARGET_REACHED)
            if self.bug == "homing-never-attained" and mode == MODE_HOMING:
                return value & ~(1 << 12)
        return value

    def sdo_write_pv(self, data: bytes) -> bytes:
        return (int.from_bytes(data, "little", signed=True) // 2).to_bytes(len(data), "little", signed=True)

    def _send_tpdo(self, tpdo: PdoChannel, data: bytes | None = None) -> None:
        # pdo-skip: no synchronous TPDO during every second SYNC (the stack's own SYNC count, odd ones)
        if self.bug == "pdo-skip" and 1 <= tpdo.trans_type <= SYNCHRONOUS_MAX and self.counters.syncs % 2 == 1:
            return
        super()._send_tpdo(tpdo, data)

    def _dispatch(self, msg: can.Message, now: float) -> None:
        if msg.arbitration_id == self._sdo_rx and len(msg.data) == 8 and self.nmt is not NmtState.STOPPED:
            command = sdo_specifier(msg.data[0])
            index, subindex = int.from_bytes(bytes(msg.data[1:3]), "little"), msg.data[3]
            if self.bug == "specifier-code" and command == UNKNOWN_SPECIFIER:
                self._transmit(self._sdo_tx, abort_frame(index, subindex, AbortCode.GENERAL))
                return
            if self.bug == "block-size-any" and msg.data[0] in BLOCK_UPLOAD_INITIATE and msg.data[4] in (0, 128):
                msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                  data=bytes(msg.data[:4]) + b"\x7f" + bytes(msg.data[5:]))
            if self.bug == "answer-client-abort" and command == ClientCommand.ABORT:
                super()._dispatch(msg, now)
                self._transmit(self._sdo_tx, abort_frame(index, subindex, AbortCode.GENERAL))
                return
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
        if (self.bug == "halt-ignored-pv" and entry.index == CONTROLWORD and isinstance(value, int)
                and self.store.get_int(*MODES_DISPLAY_KEY) == MODE_PV):
            value &= ~HALT  # the stored controlword too: the motion reads it every cycle
        if self.bug == "command-kept" and entry.key in COMMAND_OBJECTS and self.state is not State.OPERATION_ENABLED:
            return value
        return super()._on_write(entry, value)

    def _controlword(self, value: int) -> None:
        if self.bug == "halt-disables" and value & HALT:
            value &= ~(HALT | int(Controlword.ENABLE_OPERATION))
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
