"""The card's active firmware model and the rules for switching it (SYSTEM.md §5, issue 5 item 4).

Pure logic, no I/O: the card process hands it the bytes of a downloaded image and calls
:meth:`FirmwareSlot.step` once per sample. The rules:

* an image is validated when offered (:func:`hil.joint_card.image.validate_image`); a refusal
  leaves its :class:`ImageErrorCode` in :attr:`FirmwareSlot.last_error` and the running model
  untouched;
* an accepted image becomes *pending* and is switched in at the next sample boundary, i.e. at the
  start of the next :meth:`step`, before that sample is computed;
* if the servo is on at that boundary, the new model must support bumpless transfer (it is then
  initialised from the last command so the output does not jump); otherwise the switch is refused
  with ``BUMPLESS_NOT_SUPPORTED`` and the old model keeps running;
* if the card runs at a fixed period (``card_period``), an image for another period is refused
  with ``UNSUPPORTED_SAMPLE_RATE``.

:meth:`status` gives what the card shows in its status block: the active model's name, version and
image CRC, the last error code, the sample and overrun counts.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_models import SampleInputs, SampleOutputs
from firmware_models.errors import FirmwareError, ImageErrorCode
from hil.joint_card.image import ValidatedImage, validate_image

PERIOD_TOLERANCE = 1e-9  # s: periods travel in whole nanoseconds


@dataclass(frozen=True, slots=True)
class SlotStatus:
    model_name: str  # "" when no model is active
    model_version: int
    crc32: int
    last_error: ImageErrorCode
    pending: bool  # an accepted image waits for the next sample boundary
    samples: int  # samples run by the active model
    overruns: int  # samples whose declared cycle cost exceeded the budget


class FirmwareSlot:
    """Holds the running model of one card; switches only at sample boundaries."""

    def __init__(self, card_period: float | None = None) -> None:
        self.card_period = card_period
        self.active: ValidatedImage | None = None
        self.pending: ValidatedImage | None = None
        self.last_error = ImageErrorCode.OK
        self.last_command = 0.0  # the last command (V for D/A models, applied V for PWM models)
        self.switches = 0

    def offer(self, data: bytes, *, servo_on: bool = False) -> ImageErrorCode:
        """Validate a downloaded image; OK means it will be switched in at the next sample boundary.

        ``servo_on`` refuses a model without bumpless transfer at once (the rule is checked again at
        the boundary, where the servo state may have changed since).
        """
        return self.accept(validate_image(data), servo_on=servo_on)

    def accept(self, result: ValidatedImage | FirmwareError, *, servo_on: bool = False) -> ImageErrorCode:
        """:meth:`offer` for an image already validated (a card validates outside its sample loop's lock)."""
        if not isinstance(result, ValidatedImage):
            self.last_error = result.code
            return result.code
        if servo_on and not result.model.supports_bumpless:
            self.last_error = ImageErrorCode.BUMPLESS_NOT_SUPPORTED
            return self.last_error
        if self.card_period is not None and abs(result.sample_period - self.card_period) > PERIOD_TOLERANCE:
            self.last_error = ImageErrorCode.UNSUPPORTED_SAMPLE_RATE
            return self.last_error
        self.pending = result
        self.last_error = ImageErrorCode.OK
        return ImageErrorCode.OK

    def boundary(self, inputs: SampleInputs, *, servo_on: bool = False) -> bool:
        """The sample boundary alone: switch a pending model in (or refuse it); True if one was switched.

        For a card that does not run its model this sample (servo off, idle mode): the switch still
        happens at the boundary, so the status shows the new model at once.
        """
        if self.pending is None:
            return False
        before = self.switches
        self._switch(inputs, servo_on)
        return self.switches != before

    def step(self, inputs: SampleInputs, *, servo_on: bool = False) -> SampleOutputs:
        """One sample: switch a pending model in (sample boundary), then run the active model."""
        if self.pending is not None:
            self._switch(inputs, servo_on)
        return self.run(inputs)

    def run(self, inputs: SampleInputs) -> SampleOutputs:
        """The active model's sample, the boundary already passed (:meth:`boundary`, or :meth:`step`)."""
        active = self.active
        if active is None:
            return SampleOutputs()  # no algorithm loaded: 0 V to the drive
        model = active.model
        out = model.step(inputs)
        self.last_command = out.command_volts if model.uses_dac else out.command
        return out

    def _switch(self, inputs: SampleInputs, servo_on: bool) -> None:
        new = self.pending
        assert new is not None
        self.pending = None
        if servo_on:  # also for the first model: the drive is enabled and sees 0 V until now
            if not new.model.supports_bumpless:
                self.last_error = ImageErrorCode.BUMPLESS_NOT_SUPPORTED
                return
            new.model.transfer(inputs, self.last_command)
        self.active = new
        self.switches += 1

    def status(self) -> SlotStatus:
        a = self.active
        return SlotStatus(
            model_name=a.model_name if a else "",
            model_version=a.model_version if a else 0,
            crc32=a.crc32 if a else 0,
            last_error=self.last_error,
            pending=self.pending is not None,
            samples=a.model.samples if a else 0,
            overruns=a.model.overruns if a else 0,
        )
