"""Switching firmware models at sample boundaries: refusals keep the old model, bumpless rules."""

from __future__ import annotations

import pytest

from firmware_models import FixedFormat, ImageErrorCode, SampleInputs, get_model
from hil.joint_card.firmware_slot import FirmwareSlot
from hil.joint_card.image import RawParam, build_image, encode_image

T = 1e-3


def image(name: str, **overrides: float) -> bytes:
    return build_image(name, get_model(name).example_params() | overrides, get_model(name).default_sample_period)


def sample(k: int) -> SampleInputs:
    return SampleInputs(k, T, setpoint_position=0.1, position=0.05, velocity=0.3)


def test_switch_happens_at_the_next_sample_boundary() -> None:
    slot = FirmwareSlot(card_period=T)
    assert slot.step(sample(0)).command_volts == 0.0  # nothing loaded: 0 V
    assert slot.offer(image("pid")) == ImageErrorCode.OK
    st = slot.status()
    assert st.pending and st.model_name == ""
    out = slot.step(sample(1))
    pid = get_model("pid")(get_model("pid").example_params())
    assert out.command_volts == pid.step(sample(1)).command_volts
    st = slot.status()
    assert (st.model_name, st.model_version, st.pending, st.samples) == ("pid", 1, False, 1)
    assert st.crc32 == int.from_bytes(image("pid")[-4:], "little")


def _flip(data: bytes, offset: int) -> bytes:
    bad = bytearray(data)
    bad[offset] ^= 0xFF
    return bytes(bad)


CORRUPTIONS = {
    ImageErrorCode.BAD_CRC: lambda: _flip(image("pd_sched"), 20),
    ImageErrorCode.TRUNCATED: lambda: image("pd_sched")[:-2],
    ImageErrorCode.BAD_FORMAT_VERSION: lambda: encode_image("pid", 1, T, [], format_version=2),
    ImageErrorCode.UNKNOWN_MODEL: lambda: encode_image("nonesuch", 1, T, []),
    ImageErrorCode.OUT_OF_RANGE: lambda: build_image("pd_sched", get_model("pd_sched").example_params()
                                                     | {"u_max": 11.0}, T, check=False),
    ImageErrorCode.OVERSIZED: lambda: encode_image("pid", 1, T, [RawParam(f"p{i}", FixedFormat.Q15, 0)
                                                                 for i in range(900)]),
}


@pytest.mark.parametrize("code", list(CORRUPTIONS))
def test_refused_image_keeps_the_running_model(code: ImageErrorCode) -> None:
    slot = FirmwareSlot(card_period=T)
    slot.offer(image("pid"))
    reference = get_model("pid")(get_model("pid").example_params())
    for k in range(5):
        assert slot.step(sample(k)).command_volts == reference.step(sample(k)).command_volts
    before = slot.status()
    assert slot.offer(CORRUPTIONS[code]()) == code
    out = slot.step(sample(5))
    assert out.command_volts == reference.step(sample(5)).command_volts  # the same model, state intact
    after = slot.status()
    assert after.model_name == "pid" and after.crc32 == before.crc32 and not after.pending
    assert after.last_error == code
    assert after.samples == before.samples + 1


def test_card_period_must_match() -> None:
    slot = FirmwareSlot(card_period=T)
    assert slot.offer(image("current_pi")) == ImageErrorCode.UNSUPPORTED_SAMPLE_RATE  # an 8 kHz image
    assert slot.status().pending is False


def test_servo_on_switch_needs_bumpless_transfer() -> None:
    slot = FirmwareSlot(card_period=T)
    slot.offer(image("pid"))
    for k in range(10):
        last = slot.step(sample(k), servo_on=True).command_volts
    # PD has no bumpless transfer: refused at the boundary, PID keeps running
    assert slot.offer(image("pd_sched")) == ImageErrorCode.OK
    slot.step(sample(10), servo_on=True)
    assert slot.status().model_name == "pid"
    assert slot.status().last_error == ImageErrorCode.BUMPLESS_NOT_SUPPORTED
    assert slot.offer(image("pd_sched"), servo_on=True) == ImageErrorCode.BUMPLESS_NOT_SUPPORTED  # refused at once
    assert not slot.status().pending
    # a PID with other gains does: its first output continues the old one
    last = slot.step(sample(11), servo_on=True).command_volts
    slot.offer(image("pid", kp=10.0, kd=0.2, ki=5.0))
    out = slot.step(sample(11), servo_on=True)
    assert slot.status().model_name == "pid" and slot.switches == 2
    assert out.command_volts == pytest.approx(last, abs=1e-9)


def test_servo_off_switch_to_any_model() -> None:
    slot = FirmwareSlot(card_period=T)
    slot.offer(image("pid"))
    slot.step(sample(0), servo_on=True)
    assert slot.offer(image("pd_sched")) == ImageErrorCode.OK
    slot.step(sample(1), servo_on=False)
    assert slot.status().model_name == "pd_sched"
    assert slot.status().last_error == ImageErrorCode.OK
