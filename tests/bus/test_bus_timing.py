"""Frame lengths against hand-computed figures."""

from __future__ import annotations

import can
import pytest

from hil.bus.timing import FrameLength, frame_length, priority, stuff_count


def std(ident: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=ident, is_extended_id=False, data=data)


def test_eight_byte_standard_frame_is_111_bits_before_stuffing() -> None:
    # SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data 64, CRC 15, CRC del 1, ACK 1, ACK del 1, EOF 7, IFS 3
    assert frame_length(std(0x555, bytes([0x55] * 8))).unstuffed == 111


def test_all_zero_frame_stuffing_by_hand() -> None:
    # ID 0, DLC 0: SOF..CRC is 34 dominant bits (the CRC of all zeros is 0), so a stuff bit
    # follows every 5th: 6 stuff bits; 34 + 6 + 13 unstuffed tail bits = 53.
    length = frame_length(std(0, b""))
    assert (length.unstuffed, length.stuff, length.total) == (47, 6, 53)


def test_alternating_bits_need_no_stuffing() -> None:
    assert stuff_count([0, 1] * 40) == 0
    assert stuff_count([1] * 5) == 1
    assert stuff_count([1] * 9) == 1  # 11111 (0) 1111: the stuff bit starts a new run
    assert stuff_count([1] * 10) == 2  # 11111 (0) 11111 (0)


def test_extended_frame_length() -> None:
    msg = can.Message(arbitration_id=0x1555_5555 & 0x1FFFFFFF, is_extended_id=True, data=b"")
    # SOF 1, ID 11, SRR 1, IDE 1, ID 18, RTR 1, r1 r0 2, DLC 4, CRC 15, tail 13
    assert frame_length(msg).unstuffed == 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4 + 15 + 13


def test_fd_with_bitrate_switch_splits_phases() -> None:
    msg = can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(64))
    length = frame_length(msg)
    assert length.data > length.nominal > 0
    slow = FrameLength(length.total, 0, length.stuff, length.unstuffed).duration(500_000)
    assert length.duration(500_000, 2_000_000) < slow
    with pytest.raises(ValueError):
        frame_length(can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(9), check=False))


def test_priority_lowest_id_and_standard_before_extended() -> None:
    assert priority(0x100, False, False) < priority(0x200, False, False)
    assert priority(0x100, False, False) < priority(0x100 << 18, True, False)
    assert priority(0x100, False, False) < priority(0x100, False, True)  # data frame beats remote
