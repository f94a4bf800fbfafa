"""Typed errors of the firmware models and of download images, each carrying an :class:`ImageErrorCode`.

    hil.errors.HilError
     +-- FirmwareError                  every error below; ``.code`` is an ImageErrorCode
          +-- ImageError                the image's bytes: magic, CRC, length, format version
          +-- UnknownModelError         no installed firmware model has that name (LookupError)
          +-- ModelVersionError         the image was built for another version of the model
          +-- ParameterError            missing, unknown, duplicate, badly formatted or out of range (ValueError)
          +-- SampleRateError           the model does not run at the image's sample period
          +-- UnstableDesignError       the parameters fail the model's stability check
          +-- DuplicateModelError       a second model registered under a name already taken
          +-- TransferError             switching models (bumpless transfer refused)

The codes are what a card writes into its status block when it refuses an image, so they are fixed
numbers: never renumber, only append.
"""

from __future__ import annotations

from enum import IntEnum

from hil.errors import HilError


class ImageErrorCode(IntEnum):
    """Why a card refused an image (0 = accepted). Stable numbers: append only."""

    OK = 0
    BAD_MAGIC = 1
    BAD_CRC = 2
    TRUNCATED = 3
    BAD_FORMAT_VERSION = 4
    UNKNOWN_MODEL = 5
    MODEL_VERSION_MISMATCH = 6
    MISSING_PARAMETER = 7
    UNKNOWN_PARAMETER = 8
    OUT_OF_RANGE = 9
    OVERSIZED = 10
    UNSUPPORTED_SAMPLE_RATE = 11
    UNSTABLE_DESIGN = 12
    LENGTH_MISMATCH = 13
    DUPLICATE_PARAMETER = 14
    PARAMETER_FORMAT_MISMATCH = 15
    MALFORMED = 16
    DUPLICATE_MODEL = 17
    BUMPLESS_NOT_SUPPORTED = 18
    MODEL_SETUP_FAILED = 19


class FirmwareError(HilError):
    """Root of firmware-model and image errors; ``code`` says which rule was broken."""

    default_code: ImageErrorCode = ImageErrorCode.MALFORMED

    def __init__(self, message: str, code: ImageErrorCode | None = None) -> None:
        super().__init__(message)
        self.code: ImageErrorCode = self.default_code if code is None else code

    def __str__(self) -> str:
        return f"{super().__str__()} [{self.code.name}={int(self.code)}]"


class ImageError(FirmwareError):
    """The image's bytes are not a well-formed image of this format."""


class UnknownModelError(FirmwareError, LookupError):
    default_code = ImageErrorCode.UNKNOWN_MODEL


class ModelVersionError(FirmwareError):
    default_code = ImageErrorCode.MODEL_VERSION_MISMATCH


class ParameterError(FirmwareError, ValueError):
    default_code = ImageErrorCode.OUT_OF_RANGE


class SampleRateError(FirmwareError, ValueError):
    default_code = ImageErrorCode.UNSUPPORTED_SAMPLE_RATE


class UnstableDesignError(FirmwareError, ValueError):
    default_code = ImageErrorCode.UNSTABLE_DESIGN


class DuplicateModelError(FirmwareError):
    default_code = ImageErrorCode.DUPLICATE_MODEL


class TransferError(FirmwareError):
    default_code = ImageErrorCode.BUMPLESS_NOT_SUPPORTED
