"""Bus timing: frame length in bits with exact bit stuffing, arbitration order, bus load.

Classical frames (ISO 11898-1): the stuffed region runs from SOF to the end of the CRC sequence;
after five equal bits a complementary bit is inserted. The unstuffed tail is CRC delimiter, ACK
slot, ACK delimiter, 7 EOF bits and the 3-bit interframe space, so an 11-bit-ID frame with 8 data
bytes is 1+11+1+1+1+4+64+15 + 1+1+1+7+3 = 111 bits before stuffing.

CAN FD frames (ISO 11898-1:2015): dynamic stuffing up to the end of the data field, then the
stuff count (3 bits Gray-coded + parity) and the CRC (17 or 21 bits) with a fixed stuff bit before
them and after every 4 bits. Bits between the BRS bit and the CRC delimiter go at the data bit rate
when BRS is set.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_GRAY = (0b000, 0b001, 0b011, 0b010, 0b110, 0b111, 0b101, 0b100)


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def _crc(bits: list[int], poly: int, width: int, init: int = 0) -> int:
    crc = init
    top = 1 << (width - 1)
    mask = (1 << width) - 1
    for bit in bits:
        feedback = bit ^ (1 if crc & top else 0)
        crc = (crc << 1) & mask
        if feedback:
            crc ^= poly
    return crc


def stuff_count(bits: list[int]) -> int:
    """How many stuff bits the transmitter inserts into ``bits`` (after 5 equal bits)."""
    count = 0
    run = 0
    previous = -1
    for bit in bits:
        if bit == previous:
            run += 1
        else:
            previous, run = bit, 1
        if run == 5:
            count += 1
            previous, run = 1 - bit, 1  # the stuff bit starts a new run
    return count


def _dlc_code(length: int) -> int:
    if length <= 8:
        return length
    return FD_LENGTHS.index(length)


def classic_bits_unstuffed(arbitration_id: int, extended: bool, remote: bool, dlc: int, data: bytes) -> list[int]:
    """SOF .. CRC sequence of a classical frame (the stuffed region), CRC computed."""
    if extended:
        head = [0, *_bits(arbitration_id >> 18, 11), 1, 1, *_bits(arbitration_id & 0x3FFFF, 18), int(remote), 0, 0]
    else:
        head = [0, *_bits(arbitration_id, 11), int(remote), 0, 0]
    body = head + _bits(dlc, 4)
    if not remote:
        for byte in data:
            body += _bits(byte, 8)
    return body + _bits(_crc(body, 0x4599, 15), 15)


TAIL_BITS = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, interframe space


@dataclass(frozen=True)
class FrameLength:
    """Bits of one frame on the wire, split by bit rate phase."""

    nominal: int  # bits at the nominal (arbitration) bit rate, stuff bits included
    data: int  # bits at the data bit rate (FD with BRS), stuff bits included
    stuff: int  # stuff bits among them
    unstuffed: int  # total before stuffing

    @property
    def total(self) -> int:
        return self.nominal + self.data

    def duration(self, bitrate: float, data_bitrate: float | None = None) -> float:
        return self.nominal / bitrate + self.data / (data_bitrate or bitrate)


def frame_length(msg: can.Message) -> FrameLength:
    data = bytes(msg.data or b"")
    if msg.is_error_frame:
        # 6-bit error flag, up to 6 echo bits, 8-bit delimiter, interframe space.
        return FrameLength(nominal=6 + 6 + 8 + 3, data=0, stuff=0, unstuffed=23)
    if not msg.is_fd:
        dlc = msg.dlc if msg.is_remote_frame else len(data)
        region = classic_bits_unstuffed(msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, dlc, data)
        stuff = stuff_count(region)
        return FrameLength(len(region) + stuff + TAIL_BITS, 0, stuff, len(region) + TAIL_BITS)
    return _fd_length(msg.arbitration_id, msg.is_extended_id, bool(msg.bitrate_switch), bool(msg.error_state_indicator),
                      data)


def _fd_length(arbitration_id: int, extended: bool, brs: bool, esi: bool, data: bytes) -> FrameLength:
    if len(data) not in FD_LENGTHS:
        raise ValueError(f"CAN FD data length {len(data)} is not one of {FD_LENGTHS}")
    if extended:  # SOF, base ID, SRR, IDE, extension, RRS
        arb = [0, *_bits(arbitration_id >> 18, 11), 1, 1, *_bits(arbitration_id & 0x3FFFF, 18), 0]
    else:  # SOF, ID, RRS, IDE
        arb = [0, *_bits(arbitration_id, 11), 0, 0]
    ctrl_nominal = [1, 0]  # FDF, res
    brs_bit = [int(brs)]
    after_brs = [int(esi), *_bits(_dlc_code(len(data)), 4)]
    for byte in data:
        after_brs += _bits(byte, 8)
    dynamic = arb + ctrl_nominal + brs_bit + after_brs
    dyn_stuff = stuff_count(dynamic)
    crc_width, poly = (17, 0x1685B) if len(data) <= 16 else (21, 0x102899)
    crc = _crc(dynamic, poly, crc_width, init=1 << (crc_width - 1))
    parity_count = dyn_stuff % 8
    gray = _GRAY[parity_count]
    stuff_field = [*_bits(gray, 3), bin(gray).count("1") & 1]
    fixed_region = stuff_field + _bits(crc, crc_width)
    fixed_stuff = 1 + (len(fixed_region) - 1) // 4  # one before the stuff count, then one every 4 bits
    nominal_dynamic = len(arb) + len(ctrl_nominal) + 1  # up to and including BRS
    stuff_nominal = stuff_count(dynamic[:nominal_dynamic])
    data_bits = (len(dynamic) - nominal_dynamic) + (dyn_stuff - stuff_nominal) + len(fixed_region) + fixed_stuff
    nominal_bits = nominal_dynamic + stuff_nominal + TAIL_BITS
    if not brs:
        nominal_bits, data_bits = nominal_bits + data_bits, 0
    unstuffed = len(dynamic) + len(fixed_region) + TAIL_BITS
    return FrameLength(nominal_bits, data_bits, dyn_stuff + fixed_stuff, unstuffed)


def priority(arbitration_id: int, extended: bool, remote: bool) -> tuple[int, int, int, int]:
    """Arbitration order: lower wins. Base ID first; a standard frame beats an extended one of the
    same base ID (its RTR/IDE bits are dominant where the extended frame's SRR/IDE are recessive)."""
    if extended:
        return (arbitration_id >> 18, 1, arbitration_id & 0x3FFFF, int(remote))
    return (arbitration_id, 0, int(remote), 0)


@dataclass
class TimingModel:
    """A bus's bit timing; ``bitrate`` None means instantaneous delivery (the default)."""

    bitrate: float | None = None
    data_bitrate: float | None = None

    @property
    def enabled(self) -> bool:
        return self.bitrate is not None

    def duration_ns(self, msg: can.Message) -> int:
        if self.bitrate is None:
            return 0
        length = frame_length(msg)
        return round(length.duration(self.bitrate, self.data_bitrate) * 1e9)
