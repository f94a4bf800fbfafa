"""Downloads through a real global memory to a running card loop (in-process, python-can virtual bus).

Every installed model is downloaded and shown in the card's status; corrupted images and broken
transfers are refused with their codes while the running model keeps running; the bumpless rule
holds while the servo is on; a card that does not answer times the host out.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Callable

import pytest
from card_helpers import Rig, wait_for

from firmware_models import FixedFormat, ImageErrorCode, get_model, model_names
from hil.host import axes
from hil.host.transfer import DownloadRefused, DownloadTimeout, download, download_image, resolve_model_name
from hil.joint_card.card import status_name
from hil.joint_card.image import RawParam, build_image, encode_image
from hil.memory import CardState, DownloadRequest, DownloadStatus, GlobalMemory, HandshakeCode

T = 1e-3
PID = {"kp": 80.0, "kd": 12.0, "ki": 2.0, "i_limit": 0.5, "u_max": 10.0}


def one_card(make_rig: Callable[..., Rig], *, drive: bool = True) -> Rig:
    rig = make_rig(axes=1)
    if drive:
        rig.add_drive(1)
    rig.add_card(1, sync_producer=True)
    wait_for(lambda: axes.read_status(rig.host, 1).sample_counter > 5, 5.0, "the card does not run")
    return rig


def params_of(name: str) -> dict[str, float]:
    return get_model(name).example_params(T)


@pytest.mark.parametrize("name", model_names())
def test_card_download_every_model_shows_it_in_status(make_rig: Callable[..., Rig], name: str) -> None:
    rig = one_card(make_rig, drive=False)
    result = download(rig.host, 1, name, params_of(name), timeout=3.0)
    image = build_image(name, params_of(name), T)
    assert result.active and result.model_name == name and result.length == len(image)
    assert result.crc32 == int.from_bytes(image[-4:], "little")
    status = axes.read_status(rig.host, 1)
    assert status.model_name == name  # resolved from the truncated 8-character field
    assert rig.host.card(0).status.read().algorithm_name.rstrip(b"\0").decode() == status_name(name)
    assert (status.model_version, status.model_crc) == (get_model(name).version, result.crc32)
    assert status.download_error == ImageErrorCode.OK
    assert status.card_state == CardState.READY  # loaded, servo off
    active = rig.cards[1].slot.active
    assert active is not None and active.model_name == name and active.crc32 == result.crc32


def _flip(data: bytes, offset: int) -> bytes:
    bad = bytearray(data)
    bad[offset] ^= 0x5A
    return bytes(bad)


def _longer_last_word() -> bytes:
    """A pid image whose last entry (u_max, Q8.8: a 2-byte word) claims Q16.16 (4 bytes), with its CRC fixed:
    the entries then run past the declared length (issue 12: the card raised ``struct.error`` and never answered)."""
    bad = bytearray(build_image("pid", PID, T))
    fmt = len(bad) - 4 - 2 - 2  # before the CRC: the 2-byte word, the reserved byte, the format code
    assert bad[fmt] == FixedFormat.Q8_8
    bad[fmt] = FixedFormat.Q16_16
    bad[-4:] = zlib.crc32(bytes(bad[:-4])).to_bytes(4, "little")
    return bytes(bad)


CORRUPTIONS: dict[str, tuple[ImageErrorCode, Callable[[], bytes]]] = {
    "bad_crc": (ImageErrorCode.BAD_CRC, lambda: _flip(build_image("pd_sched", params_of("pd_sched"), T), 40)),
    "truncated": (ImageErrorCode.TRUNCATED, lambda: build_image("pd_sched", params_of("pd_sched"), T)[:-6]),
    "wrong_version": (ImageErrorCode.BAD_FORMAT_VERSION, lambda: encode_image("pid", 1, T, [], format_version=2)),
    "unknown_model": (ImageErrorCode.UNKNOWN_MODEL, lambda: encode_image("nonesuch", 1, T, [])),
    "out_of_range": (ImageErrorCode.OUT_OF_RANGE,
                     lambda: build_image("pid", PID | {"kp": 20000.0}, T, check=False)),
    "oversized": (ImageErrorCode.OVERSIZED,
                  lambda: encode_image("pid", 1, T, [RawParam(f"p{i}", FixedFormat.Q15, 0) for i in range(900)])),
    "sample_rate": (ImageErrorCode.UNSUPPORTED_SAMPLE_RATE, lambda: build_image("pid", PID, 2e-3)),
    "model_version": (ImageErrorCode.MODEL_VERSION_MISMATCH, lambda: encode_image("pid", 7, T, [])),
    "entry_format": (ImageErrorCode.MALFORMED, _longer_last_word),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_card_refuses_a_corrupted_image_and_keeps_running_the_old_model(
    make_rig: Callable[..., Rig], case: str
) -> None:
    code, make = CORRUPTIONS[case]
    rig = one_card(make_rig, drive=False)
    good = download(rig.host, 1, "pid", PID)
    card = rig.cards[1]
    active_before = card.slot.active
    with pytest.raises(DownloadRefused) as info:
        download_image(rig.host, 1, make())
    assert info.value.code == code, str(info.value)
    assert "\n" not in str(info.value) and f"({int(code)})" in str(info.value)
    before = axes.read_status(rig.host, 1).sample_counter
    status = axes.wait_until(rig.host, 1, lambda s: s.sample_counter > before + 3, 10.0)
    assert (status.model_name, status.model_crc) == ("pid", good.crc32)  # the old model still runs
    assert card.slot.active is active_before
    assert status.download_error == code  # the refusal stays visible in status


def test_card_logs_a_refused_image_in_one_line(make_rig: Callable[..., Rig], caplog: pytest.LogCaptureFixture) -> None:
    rig = one_card(make_rig, drive=False)
    with caplog.at_level(logging.INFO, logger="hil"), pytest.raises(DownloadRefused) as info:
        download_image(rig.host, 1, _longer_last_word())
    assert info.value.code == ImageErrorCode.MALFORMED
    lines = [r for r in caplog.records if r.name.startswith("hil.card") or r.name.startswith("hil.joint_card")]
    assert any("refused" in r.getMessage() and "MALFORMED" in r.getMessage() for r in lines), lines
    assert not any(r.exc_info for r in caplog.records), "a refused image is no internal error: no traceback"


def _raw_request(mem: GlobalMemory, tag: int, **fields: int) -> tuple[int, int, int]:
    """Write one handshake request by hand; (status, error_code, transfer_error) of the card's answer."""
    st = mem.download.status
    seq = st.seq
    mem.download.request.write(card=0, tag=tag, **fields)
    wait_for(lambda: st.seq != seq and st.read().tag == tag, 2.0, f"no answer to tag {tag}")
    snap = st.read()
    return snap.status, snap.error_code, snap.transfer_error


def test_card_refuses_broken_transfers_with_handshake_codes(make_rig: Callable[..., Rig]) -> None:
    rig = one_card(make_rig, drive=False)
    mem = rig.host
    good = download(mem, 1, "pid", PID)
    tag = mem.download.request.tag + 10
    chunk = b"\x01\x02" * 8
    refused = int(DownloadStatus.REFUSED)
    # a chunk without BEGIN
    assert _raw_request(mem, tag + 1, request=int(DownloadRequest.CHUNK), chunk_index=0, chunk_length=0,
                        chunk_crc=0) == (refused, 0, int(HandshakeCode.NOT_BEGUN))
    # a chunk out of order
    assert _raw_request(mem, tag + 2, request=int(DownloadRequest.BEGIN), length=32, image_crc=0,
                        chunk_count=2)[0] == int(DownloadStatus.BUSY)
    mem.download.staging.write(chunk)
    assert _raw_request(mem, tag + 3, request=int(DownloadRequest.CHUNK), chunk_index=1, chunk_length=16,
                        chunk_crc=zlib.crc32(chunk)) == (refused, 0, int(HandshakeCode.SEQUENCE))
    # a chunk whose bytes do not match its CRC
    _raw_request(mem, tag + 4, request=int(DownloadRequest.BEGIN), length=32, image_crc=0, chunk_count=2)
    assert _raw_request(mem, tag + 5, request=int(DownloadRequest.CHUNK), chunk_index=0, chunk_length=16,
                        chunk_crc=zlib.crc32(chunk) ^ 1) == (refused, 0, int(HandshakeCode.CHUNK_CRC))
    # more bytes than announced, then a commit of an incomplete image
    _raw_request(mem, tag + 6, request=int(DownloadRequest.BEGIN), length=8, image_crc=0, chunk_count=1)
    assert _raw_request(mem, tag + 7, request=int(DownloadRequest.CHUNK), chunk_index=0, chunk_length=16,
                        chunk_crc=zlib.crc32(chunk)) == (refused, 0, int(HandshakeCode.LENGTH))
    _raw_request(mem, tag + 8, request=int(DownloadRequest.BEGIN), length=32, image_crc=0, chunk_count=2)
    assert _raw_request(mem, tag + 9, request=int(DownloadRequest.COMMIT)) == (refused, 0, int(HandshakeCode.LENGTH))
    # a whole-image CRC that does not match the chunks
    _raw_request(mem, tag + 10, request=int(DownloadRequest.BEGIN), length=16, image_crc=1, chunk_count=1)
    _raw_request(mem, tag + 11, request=int(DownloadRequest.CHUNK), chunk_index=0, chunk_length=16,
                 chunk_crc=zlib.crc32(chunk))
    assert _raw_request(mem, tag + 12, request=int(DownloadRequest.COMMIT)) == (refused, 0,
                                                                                 int(HandshakeCode.CHUNK_CRC))
    # abort
    _raw_request(mem, tag + 13, request=int(DownloadRequest.BEGIN), length=16, image_crc=0, chunk_count=1)
    assert _raw_request(mem, tag + 14, request=int(DownloadRequest.ABORT)) == (
        int(DownloadStatus.IDLE), 0, int(HandshakeCode.ABORTED))
    status = axes.read_status(mem, 1)
    assert (status.model_name, status.model_crc, status.download_error) == ("pid", good.crc32, ImageErrorCode.OK)
    # and a normal download still works afterwards, in 16-byte chunks
    again = download(mem, 1, "pd_sched", params_of("pd_sched"), chunk_size=16)
    assert again.chunks > 1 and axes.read_status(mem, 1).model_name == "pd_sched"


def test_card_download_times_out_when_no_card_answers(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=2)
    rig.add_card(1, sync_producer=True)  # card 2 is not running
    with pytest.raises(DownloadTimeout, match="card 2"):
        download(rig.host, 2, "pid", PID, timeout=0.3)
    assert download(rig.host, 1, "pid", PID).active  # the area is usable afterwards


def test_card_switching_while_servo_on_needs_a_bumpless_model(make_rig: Callable[..., Rig]) -> None:
    rig = one_card(make_rig)
    mem = rig.host
    first = download(mem, 1, "pid", PID)
    axes.set_mode(mem, 1, "POSITION")
    axes.set_setpoint(mem, 1, 0.002)
    axes.servo_on(mem, 1)
    status = axes.wait_until(mem, 1, lambda s: s.servo_active and s.card_state == CardState.RUNNING, 10.0)
    assert status.model_name == "pid"
    with pytest.raises(DownloadRefused) as info:
        download(mem, 1, "pd_sched", params_of("pd_sched"))
    assert info.value.code == ImageErrorCode.BUMPLESS_NOT_SUPPORTED and "servo" in str(info.value)
    assert axes.read_status(mem, 1).model_crc == first.crc32
    # a bumpless model switches in while the servo stays on
    second = download(mem, 1, "pid", PID | {"kp": 60.0})
    status = axes.wait_until(mem, 1, lambda s: s.model_crc == second.crc32, 10.0)
    assert status.servo_active and status.card_state == CardState.RUNNING
    assert rig.cards[1].stats.switches == 2
    # with the servo off, the non-bumpless model is accepted
    axes.servo_off(mem, 1)
    axes.wait_until(mem, 1, lambda s: not s.servo_active, 10.0)
    assert download(mem, 1, "pd_sched", params_of("pd_sched")).active


def test_resolve_model_name_undoes_the_status_truncation() -> None:
    for name in model_names():
        assert resolve_model_name(status_name(name)) == name
    assert resolve_model_name("") == ""
    assert resolve_model_name("nonesuch") == "nonesuch"


@pytest.mark.parametrize("first", ["hil.host.transfer", "hil.host.axes", "hil.host"])
def test_hil_host_download_is_the_function_whatever_was_imported_first(first: str) -> None:
    import subprocess
    import sys

    code = (f"import {first}\nfrom hil.host import download, DownloadRefused\n"
            "import hil.host, inspect\nassert inspect.isfunction(download) and hil.host.download is download\n"
            "print(inspect.signature(download))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "model_name" in out.stdout
