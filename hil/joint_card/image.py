"""The download image: declared once with construct, built on the host, validated on the card.

An image carries data only (SYSTEM.md §5): which installed firmware model to run, at which sample
period, with which parameter values in the card's fixed point. Little-endian throughout (the
global memory's words are little-endian); every field and entry has an even size, so an image is a
whole number of 16-bit words.

==========  ======  =================================================================
offset      size    field
==========  ======  =================================================================
0           4       magic ``b"HILF"``
4           2       format version (1)
6           2       reserved, zero
8           4       total length in bytes, CRC included (<= 16384)
12          4       sample period [ns]
16          16      model name, ASCII, NUL-padded
32          2       model version
34          2       parameter count N
36          20/22   N entries: name (16, ASCII NUL-padded), format code (1, FixedFormat),
                    reserved (1), raw value (2 bytes for 16-bit formats, 4 for 32-bit), signed
                    little-endian except UINT16
36+sum      4       CRC-32 (``zlib.crc32``) of every preceding byte
==========  ======  =================================================================

The card checks, in this order, and refuses with the first failing :class:`ImageErrorCode`:
size (> 16 KiB: OVERSIZED), preamble present (TRUNCATED), magic (BAD_MAGIC), format version
(BAD_FORMAT_VERSION), the declared length (> 16 KiB: OVERSIZED; more than the bytes given:
TRUNCATED; fewer: LENGTH_MISMATCH), CRC (BAD_CRC), structure (MALFORMED), model name
(UNKNOWN_MODEL), model version (MODEL_VERSION_MISMATCH), each parameter (DUPLICATE_PARAMETER,
UNKNOWN_PARAMETER, PARAMETER_FORMAT_MISMATCH, MISSING_PARAMETER, OUT_OF_RANGE), the sample period
(UNSUPPORTED_SAMPLE_RATE) and the model's stability check (UNSTABLE_DESIGN).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import construct as cs

from firmware_models import FirmwareModel, get_model
from firmware_models.errors import (
    FirmwareError,
    ImageError,
    ImageErrorCode,
    ModelVersionError,
    ParameterError,
    SampleRateError,
)
from firmware_models.fixedpoint import FixedFormat

__all__ = [
    "FORMAT_VERSION",
    "MAGIC",
    "MAX_IMAGE_SIZE",
    "ImageError",
    "ImageErrorCode",
    "ParamEntry",
    "ValidatedImage",
    "build_image",
    "encode_image",
    "image_length",
    "load_image",
    "parse_image",
    "validate_image",
]

MAGIC = b"HILF"
FORMAT_VERSION = 1
MAX_IMAGE_SIZE = 16 * 1024
NAME_SIZE = 16
NS_PER_S = 1_000_000_000

# The raw word of each format, as stored in an entry.
_WORDS: dict[FixedFormat, cs.Construct[int, int]] = {
    FixedFormat.Q15: cs.Int16sl,
    FixedFormat.Q8_8: cs.Int16sl,
    FixedFormat.INT16: cs.Int16sl,
    FixedFormat.UINT16: cs.Int16ul,
    FixedFormat.Q16_16: cs.Int32sl,
    FixedFormat.Q8_24: cs.Int32sl,
    FixedFormat.INT32: cs.Int32sl,
}
PARAM_VALUE: dict[int, cs.Construct[int, int]] = {int(k): v for k, v in _WORDS.items()}  # plain ints: compilable

Preamble = cs.Struct(
    "magic" / cs.Const(MAGIC),
    "format_version" / cs.Int16ul,
    cs.Padding(2),
    "total_length" / cs.Int32ul,  # bytes, CRC included
)
PREAMBLE_SIZE = Preamble.sizeof()  # 12

ParamEntry = cs.Struct(
    "name" / cs.PaddedString(NAME_SIZE, "ascii"),
    "fmt" / cs.Int8ul,  # a FixedFormat code
    cs.Padding(1),
    "raw" / cs.Switch(cs.this.fmt, PARAM_VALUE, default=cs.Error),
)

Body = cs.Struct(
    "preamble" / Preamble,
    "sample_period_ns" / cs.Int32ul,
    "model_name" / cs.PaddedString(NAME_SIZE, "ascii"),
    "model_version" / cs.Int16ul,
    "param_count" / cs.Int16ul,
    "params" / cs.Array(cs.this.param_count, ParamEntry),
)
HEADER_SIZE = PREAMBLE_SIZE + 4 + NAME_SIZE + 2 + 2  # 36: the body before the entries

Image = cs.Struct(
    "body" / cs.RawCopy(Body),
    "crc32" / cs.Checksum(cs.Int32ul, lambda data: zlib.crc32(data), cs.this.body.data),
)
CRC_SIZE = 4

# The card parses with construct's compiled form of the same declaration (about 3x faster: a
# 16 KiB image parses in ~3 ms instead of ~9); the CRC is checked with zlib beforehand.
_BODY_COMPILED = Body.compile()
ENTRY_FIXED_SIZE = NAME_SIZE + 2  # name, format code, reserved; then the raw word


@dataclass(frozen=True, slots=True)
class RawParam:
    """One entry as it travels: name, format code, raw word."""

    name: str
    fmt: int
    raw: int


@dataclass(frozen=True, slots=True)
class ValidatedImage:
    """An accepted image and the model instance it configures (ready to run)."""

    model: FirmwareModel
    model_name: str
    model_version: int
    sample_period: float  # s
    crc32: int
    length: int  # bytes
    params: tuple[RawParam, ...]


def _period_ns(sample_period: float) -> int:
    ns = round(sample_period * NS_PER_S)
    if not 0 < ns <= 0xFFFF_FFFF:
        raise SampleRateError(f"sample period {sample_period!r} s cannot be encoded in nanoseconds")
    return ns


def encode_image(
    model_name: str,
    model_version: int,
    sample_period: float,
    params: Sequence[RawParam],
    *,
    format_version: int = FORMAT_VERSION,
) -> bytes:
    """Lay out an image from raw entries, without checking them against any model.

    This is the layout alone (the builder of :func:`build_image`, and of deliberately bad images in
    tests). Raises ImageError if a field does not fit its declared size.
    """
    body: dict[str, Any] = {
        "preamble": {"format_version": format_version, "total_length": 0},
        "sample_period_ns": _period_ns(sample_period),
        "model_name": model_name,
        "model_version": model_version,
        "param_count": len(params),
        "params": [{"name": p.name, "fmt": int(p.fmt), "raw": p.raw} for p in params],
    }
    try:
        length = len(Body.build(body)) + CRC_SIZE
        body["preamble"]["total_length"] = length
        return Image.build({"body": {"value": body}})
    except (cs.ConstructError, UnicodeError, OverflowError) as exc:
        raise ImageError(f"cannot lay out the image: {exc}", ImageErrorCode.MALFORMED) from exc


def build_image(
    model_name: str, params: Mapping[str, float], sample_period: float | None = None, *, check: bool = True
) -> bytes:
    """Host side: the image that makes a card run ``model_name`` with ``params`` (physical units).

    Parameters are quantised to their declared formats (round to nearest, ties up). With ``check``
    (the default) the model is instantiated first, so a host never sends an image the card would
    refuse for its parameters, sample rate or stability; the typed error says why. ``check=False``
    only requires each value to fit its format (for fault tests). Omitted parameters with a default
    are written with their default value; unknown names are refused.
    """
    cls = get_model(model_name)
    period = cls.default_sample_period if sample_period is None else float(sample_period)
    if check:
        model = cls(params, period)
        raw = model.params.raw()
    else:
        raw = {}
        for key in params:
            if key not in {s.name for s in cls.parameters}:
                raise ParameterError(f"{model_name}: unknown parameter {key!r}", ImageErrorCode.UNKNOWN_PARAMETER)
        for spec in cls.parameters:
            value = params.get(spec.name, spec.default)
            if value is None:
                raise ParameterError(f"{model_name}: missing parameter {spec.name!r}", ImageErrorCode.MISSING_PARAMETER)
            try:
                raw[spec.name] = spec.fmt.to_raw(float(value))
            except ValueError as exc:
                raise ParameterError(f"{model_name}: {spec.name}: {exc}", ImageErrorCode.OUT_OF_RANGE) from exc
    entries = [RawParam(s.name, s.fmt, raw[s.name]) for s in cls.parameters]
    data = encode_image(cls.name, cls.version, period, entries)
    if len(data) > MAX_IMAGE_SIZE:
        raise ImageError(f"image of {len(data)} bytes exceeds {MAX_IMAGE_SIZE}", ImageErrorCode.OVERSIZED)
    return data


def image_length(prefix: bytes) -> int:
    """The total length an image declares, from its first 12 bytes (for the transfer's reader)."""
    if len(prefix) < PREAMBLE_SIZE:
        raise ImageError(f"need {PREAMBLE_SIZE} bytes, got {len(prefix)}", ImageErrorCode.TRUNCATED)
    try:
        pre = Preamble.parse(prefix[:PREAMBLE_SIZE])
    except cs.ConstError as exc:
        raise ImageError("bad magic", ImageErrorCode.BAD_MAGIC) from exc
    return int(pre.total_length)


def parse_image(data: bytes) -> cs.Container[Any]:
    """Check the bytes (size, magic, version, length, CRC, structure) and return the parsed ``Body``.

    Raises :class:`ImageError` with the code of the first failing check, and nothing else whatever
    the bytes; no model is consulted.
    """
    if not isinstance(data, bytes | bytearray | memoryview):  # bytes(5) would be five zero bytes
        raise ImageError(f"an image is bytes, not {type(data).__name__}", ImageErrorCode.MALFORMED)
    data = bytes(data)
    if len(data) > MAX_IMAGE_SIZE:
        raise ImageError(f"{len(data)} bytes exceed the {MAX_IMAGE_SIZE}-byte limit", ImageErrorCode.OVERSIZED)
    total = image_length(data)
    pre = Preamble.parse(data[:PREAMBLE_SIZE])
    if pre.format_version != FORMAT_VERSION:
        raise ImageError(
            f"format version {pre.format_version}, this card reads {FORMAT_VERSION}", ImageErrorCode.BAD_FORMAT_VERSION
        )
    if total > MAX_IMAGE_SIZE:
        raise ImageError(f"declared length {total} exceeds {MAX_IMAGE_SIZE}", ImageErrorCode.OVERSIZED)
    if len(data) < total:
        raise ImageError(f"{len(data)} bytes of a {total}-byte image", ImageErrorCode.TRUNCATED)
    if len(data) > total:
        raise ImageError(f"{len(data)} bytes given for a {total}-byte image", ImageErrorCode.LENGTH_MISMATCH)
    if total < HEADER_SIZE + CRC_SIZE:
        raise ImageError(f"declared length {total} is shorter than a header", ImageErrorCode.MALFORMED)
    crc = int.from_bytes(data[-CRC_SIZE:], "little")
    if zlib.crc32(data[:-CRC_SIZE]) != crc:
        raise ImageError(f"CRC-32 0x{crc:08X} does not match the contents", ImageErrorCode.BAD_CRC)
    try:
        body = _BODY_COMPILED.parse(data[:-CRC_SIZE])
    except (cs.StreamError, struct.error) as exc:  # the compiled parser reads short words with struct
        raise ImageError(f"entries run past the declared length: {exc}", ImageErrorCode.MALFORMED) from exc
    except (cs.ConstructError, UnicodeError) as exc:
        raise ImageError(f"malformed image: {exc}", ImageErrorCode.MALFORMED) from exc
    used = HEADER_SIZE + sum(ENTRY_FIXED_SIZE + PARAM_VALUE[e.fmt].sizeof() for e in body.params)
    if used + CRC_SIZE != total:
        raise ImageError(f"entries fill {used} of the {total - CRC_SIZE} body bytes", ImageErrorCode.MALFORMED)
    return body


def load_image(data: bytes) -> ValidatedImage:
    """Card side: validate an image completely and instantiate its model; raises a FirmwareError."""
    body = parse_image(data)
    cls = get_model(body.model_name)  # UnknownModelError
    if body.model_version != cls.version:
        raise ModelVersionError(f"image is for {cls.name} v{body.model_version}; installed is v{cls.version}")
    raw: dict[str, int] = {}
    entries: list[RawParam] = []
    names = {s.name for s in cls.parameters}
    for entry in body.params:
        name = str(entry.name)
        if name in raw:
            raise ParameterError(f"{cls.name}: parameter {name!r} twice", ImageErrorCode.DUPLICATE_PARAMETER)
        if name not in names:
            raise ParameterError(f"{cls.name}: unknown parameter {name!r}", ImageErrorCode.UNKNOWN_PARAMETER)
        spec = cls.param_spec(name)
        if entry.fmt != spec.fmt:
            raise ParameterError(
                f"{cls.name}: {name} is stored as format {entry.fmt}, declared {spec.fmt.name}={int(spec.fmt)}",
                ImageErrorCode.PARAMETER_FORMAT_MISMATCH,
            )
        raw[name] = int(entry.raw)
        entries.append(RawParam(name, int(entry.fmt), int(entry.raw)))
    period = body.sample_period_ns / NS_PER_S
    try:  # MISSING_PARAMETER, OUT_OF_RANGE, UNSUPPORTED_SAMPLE_RATE, UNSTABLE_DESIGN
        model = cls.from_raw(raw, period)
    except FirmwareError:
        raise
    except Exception as exc:  # a (third-party) model's setup failed: refuse, never crash the card
        raise FirmwareError(f"{cls.name}: setup failed: {exc!r}", ImageErrorCode.MODEL_SETUP_FAILED) from exc
    return ValidatedImage(
        model=model,
        model_name=cls.name,
        model_version=cls.version,
        sample_period=period,
        crc32=int.from_bytes(data[-CRC_SIZE:], "little"),
        length=len(data),
        params=tuple(entries),
    )


def validate_image(data: bytes) -> ValidatedImage | FirmwareError:
    """Card side, never raising on bad input: the accepted image, or the error (with ``.code``)."""
    try:
        return load_image(data)
    except FirmwareError as exc:
        return exc
