"""Download images: the layout as byte tables, round trips for every model, every corruption refused."""

from __future__ import annotations

import random
import struct
import zlib
from typing import Any

import construct as cs
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_models import FirmwareError, FixedFormat, ImageErrorCode, get_model, model_names
from firmware_models.state_space import StateSpaceModel, design_state_space
from hil.errors import HilError
from hil.joint_card.image import (
    ENTRY_FIXED_SIZE,
    FORMAT_VERSION,
    HEADER_SIZE,
    MAGIC,
    MAX_IMAGE_SIZE,
    NAME_SIZE,
    PARAM_VALUE,
    Body,
    Image,
    ImageError,
    ParamEntry,
    Preamble,
    RawParam,
    ValidatedImage,
    build_image,
    encode_image,
    image_length,
    load_image,
    parse_image,
    validate_image,
)

PREAMBLE_BYTES = 12  # magic, format version, reserved, total length: kept so the CRC and length checks pass
MODELS = ["pid", "pd_sched", "state_space", "adaptive_ct", "current_pi"]


def common(fmt: cs.Construct[Any, Any], data: bytes, obj: Any, size: int | None = None) -> None:
    """construct's declarativeunittest helper: parse, build and size agree with the table."""
    assert fmt.parse(data) == obj
    assert fmt.build(obj) == data
    if size is not None:
        assert fmt.sizeof() == size


def as_value(body: cs.Container[Any]) -> dict[str, Any]:
    """A parsed body as the value to build a whole image from (RawCopy then re-encodes it, CRC included)."""
    return {"body": {"value": body}}


def expect(data: bytes, code: ImageErrorCode) -> FirmwareError:
    result = validate_image(data)
    assert isinstance(result, FirmwareError), f"accepted an image that should fail with {code.name}"
    assert result.code == code, str(result)
    assert isinstance(result, HilError)
    return result


# --- the layout as byte tables ----------------------------------------------------------------------


def test_preamble_bytes() -> None:
    common(
        Preamble,
        b"HILF" + b"\x01\x00" + b"\x00\x00" + b"\x92\x00\x00\x00",
        cs.Container(magic=b"HILF", format_version=1, total_length=146),
        12,
    )


@pytest.mark.parametrize(
    ("fmt", "raw", "value_bytes"),
    [
        (FixedFormat.Q15, -2, b"\xfe\xff"),
        (FixedFormat.Q8_8, 0x0180, b"\x80\x01"),
        (FixedFormat.INT16, 3, b"\x03\x00"),
        (FixedFormat.UINT16, 0xFFFF, b"\xff\xff"),
        (FixedFormat.Q16_16, 0x00280000, b"\x00\x00\x28\x00"),
        (FixedFormat.Q8_24, -1, b"\xff\xff\xff\xff"),
        (FixedFormat.INT32, 0x12345678, b"\x78\x56\x34\x12"),
    ],
)
def test_param_entry_bytes(fmt: FixedFormat, raw: int, value_bytes: bytes) -> None:
    data = b"kp" + b"\x00" * 14 + bytes([int(fmt), 0]) + value_bytes
    common(ParamEntry, data, cs.Container(name="kp", fmt=int(fmt), raw=raw))


def test_pid_image_byte_table() -> None:
    data = build_image("pid", {"kp": 40.0, "kd": 1.5, "ki": 20.0, "i_limit": 2.0, "u_max": 10.0}, 1e-3)
    q16 = lambda v: struct.pack("<BBi", FixedFormat.Q16_16, 0, round(v * 65536))  # noqa: E731
    q8 = lambda v: struct.pack("<BBh", FixedFormat.Q8_8, 0, round(v * 256))  # noqa: E731
    name = lambda s: s.encode().ljust(16, b"\x00")  # noqa: E731
    body = (
        b"HILF\x01\x00\x00\x00"
        + struct.pack("<I", 146)
        + struct.pack("<I", 1_000_000)
        + name("pid")
        + struct.pack("<HH", 1, 5)
        + name("kp") + q16(40.0)
        + name("kd") + q16(1.5)
        + name("ki") + q16(20.0)
        + name("i_limit") + q8(2.0)
        + name("u_max") + q8(10.0)
    )
    assert data == body + struct.pack("<I", zlib.crc32(body))
    assert len(data) == 146 and len(data) % 2 == 0  # whole 16-bit words


# --- round trips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODELS)
def test_round_trip_every_model(name: str) -> None:
    cls = get_model(name)
    params = cls.example_params()
    data = build_image(name, params)
    assert len(data) % 2 == 0
    assert image_length(data[:12]) == len(data)
    result = validate_image(data)
    assert isinstance(result, ValidatedImage), str(result)
    assert result.model_name == name and result.model_version == cls.version
    assert type(result.model) is cls
    assert result.sample_period == cls.default_sample_period
    assert result.crc32 == zlib.crc32(data[:-4])
    host = cls(params)
    assert result.model.params.raw() == host.params.raw()  # the card sees the host's quantised values
    # the layout round trip, re-encoding from the parsed value
    parsed = parse_image(data)
    assert Image.build(as_value(parsed)) == data
    assert Body.build(parsed) == data[:-4]
    assert Image.parse(data).body.value == parsed  # the interpreted and compiled parsers agree


@pytest.mark.parametrize("period", [1e-3, 2e-3, 5e-4])
def test_sample_period_travels(period: float) -> None:
    params = design_state_space([1.0, 2.0], [1.0, 10.0], period)
    result = load_image(build_image("state_space", params, period))
    assert result.sample_period == pytest.approx(period)
    assert result.model.sample_period == pytest.approx(period)


def param_values(name: str) -> st.SearchStrategy[dict[str, float]]:
    cls = get_model(name)
    return st.fixed_dictionaries(
        {s.name: st.floats(min_value=s.minimum, max_value=s.maximum, allow_nan=False) for s in cls.parameters}
    )


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(MODELS).flatmap(lambda n: st.tuples(st.just(n), param_values(n))))
def test_property_build_parse_build(case: tuple[str, dict[str, float]]) -> None:
    name, params = case
    cls = get_model(name)
    data = build_image(name, params, check=False)
    parsed = parse_image(data)
    assert Image.build(as_value(parsed)) == data
    raw = {e.name: e.raw for e in parsed.params}
    for spec in cls.parameters:
        assert raw[spec.name] == spec.fmt.to_raw(params[spec.name])


raw_entries = st.lists(
    st.sampled_from(list(FixedFormat)).flatmap(
        lambda f: st.builds(
            RawParam,
            st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=16),
            st.just(int(f)),
            st.integers(min_value=f.raw_min, max_value=f.raw_max),
        )
    ),
    max_size=30,
)


@settings(max_examples=60, deadline=None)
@given(
    st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=16),
    st.integers(min_value=0, max_value=0xFFFF),
    st.integers(min_value=1, max_value=0xFFFF_FFFF),
    raw_entries,
)
def test_property_any_layout_round_trips(model: str, version: int, period_ns: int, entries: list[RawParam]) -> None:
    data = encode_image(model, version, period_ns / 1e9, entries)
    parsed = parse_image(data)
    assert Image.build(as_value(parsed)) == data
    assert [(e.name, e.fmt, e.raw) for e in parsed.params] == [(e.name, e.fmt, e.raw) for e in entries]


# --- corruptions ----------------------------------------------------------------------------------


@pytest.fixture
def pid_image() -> bytes:
    return build_image("pid", get_model("pid").example_params())


def with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def test_bad_crc(pid_image: bytes) -> None:
    for offset in (12, 20, 40, len(pid_image) - 5, len(pid_image) - 1):
        bad = bytearray(pid_image)
        bad[offset] ^= 0x01
        expect(bytes(bad), ImageErrorCode.BAD_CRC)


def test_truncated(pid_image: bytes) -> None:
    for n in (0, 3, 11, 12, 36, len(pid_image) - 1):
        expect(pid_image[:n], ImageErrorCode.TRUNCATED)


def test_extra_bytes_are_a_length_mismatch(pid_image: bytes) -> None:
    expect(pid_image + b"\x00\x00", ImageErrorCode.LENGTH_MISMATCH)


def test_bad_magic(pid_image: bytes) -> None:
    expect(with_crc(b"HILG" + pid_image[4:-4]), ImageErrorCode.BAD_MAGIC)


def test_wrong_format_version() -> None:
    params = get_model("pid").example_params()
    entries = [RawParam(s.name, s.fmt, s.fmt.to_raw(params[s.name])) for s in get_model("pid").parameters]
    data = encode_image("pid", 1, 1e-3, entries, format_version=FORMAT_VERSION + 1)
    err = expect(data, ImageErrorCode.BAD_FORMAT_VERSION)
    assert "format version" in str(err)


def test_unknown_model() -> None:
    expect(encode_image("no_such_law", 1, 1e-3, []), ImageErrorCode.UNKNOWN_MODEL)


def test_model_version_mismatch(pid_image: bytes) -> None:
    body = bytearray(pid_image[:-4])
    body[32:34] = struct.pack("<H", 99)
    expect(with_crc(bytes(body)), ImageErrorCode.MODEL_VERSION_MISMATCH)


def test_out_of_range_parameter() -> None:
    params = get_model("pid").example_params() | {"u_max": 12.0}  # fits Q8.8, outside 0..10 V
    with pytest.raises(FirmwareError) as info:
        build_image("pid", params)  # the host refuses it ...
    assert info.value.code == ImageErrorCode.OUT_OF_RANGE
    err = expect(build_image("pid", params, check=False), ImageErrorCode.OUT_OF_RANGE)  # ... and so does the card
    assert "u_max" in str(err)


def test_oversized() -> None:
    many = [RawParam(f"p{i}", FixedFormat.INT16, 0) for i in range(900)]  # 900 x 20 bytes
    data = encode_image("pid", 1, 1e-3, many)
    assert len(data) > MAX_IMAGE_SIZE
    expect(data, ImageErrorCode.OVERSIZED)
    # a header that only claims to be bigger than 16 KiB
    head = bytearray(build_image("pid", get_model("pid").example_params()))
    head[8:12] = struct.pack("<I", MAX_IMAGE_SIZE + 2)
    expect(bytes(head), ImageErrorCode.OVERSIZED)


def test_missing_unknown_duplicate_and_misformatted_parameters() -> None:
    cls = get_model("pid")
    params = cls.example_params()
    good = [RawParam(s.name, s.fmt, s.fmt.to_raw(params[s.name])) for s in cls.parameters]
    expect(encode_image("pid", 1, 1e-3, good[1:]), ImageErrorCode.MISSING_PARAMETER)
    extra = [*good, RawParam("zeta", FixedFormat.Q15, 1)]
    expect(encode_image("pid", 1, 1e-3, extra), ImageErrorCode.UNKNOWN_PARAMETER)
    expect(encode_image("pid", 1, 1e-3, [*good, good[0]]), ImageErrorCode.DUPLICATE_PARAMETER)
    wrong = [RawParam("kp", FixedFormat.INT32, 40), *good[1:]]
    expect(encode_image("pid", 1, 1e-3, wrong), ImageErrorCode.PARAMETER_FORMAT_MISMATCH)


def test_unknown_format_code_is_malformed(pid_image: bytes) -> None:
    body = bytearray(pid_image[:-4])
    body[36 + 16] = 0x7E  # the first entry's format code
    expect(with_crc(bytes(body)), ImageErrorCode.MALFORMED)


def test_a_longer_word_in_the_last_entry_is_malformed(pid_image: bytes) -> None:
    """Issue 12: a format code of a 32-bit word in place of a 16-bit one, the CRC fixed: the entries
    run past the body (the compiled parser's short read raised ``struct.error``)."""
    body = bytearray(pid_image[:-4])
    fmt = len(body) - 2 - 2  # the last entry: format code, reserved byte, its 2-byte word
    assert body[fmt] == FixedFormat.Q8_8
    body[fmt] = FixedFormat.Q16_16
    err = expect(with_crc(bytes(body)), ImageErrorCode.MALFORMED)
    assert isinstance(err, ImageError) and "run past" in str(err)
    with pytest.raises(ImageError):
        parse_image(with_crc(bytes(body)))


@pytest.mark.parametrize("wrong", [None, 146, "HILF", [0x48, 0x49], 1.5])
def test_what_is_not_bytes_is_a_typed_error(wrong: Any) -> None:
    err = expect(wrong, ImageErrorCode.MALFORMED)
    assert isinstance(err, ImageError) and "bytes" in str(err)


def test_parameter_count_beyond_the_data_is_malformed(pid_image: bytes) -> None:
    body = bytearray(pid_image[:-4])
    body[34:36] = struct.pack("<H", 6)
    expect(with_crc(bytes(body)), ImageErrorCode.MALFORMED)


def test_unsupported_sample_rate() -> None:
    cls = get_model("pid")
    params = cls.example_params()
    entries = [RawParam(s.name, s.fmt, s.fmt.to_raw(params[s.name])) for s in cls.parameters]
    expect(encode_image("pid", 1, 1e-6, entries), ImageErrorCode.UNSUPPORTED_SAMPLE_RATE)
    with pytest.raises(FirmwareError) as info:
        build_image("current_pi", get_model("current_pi").example_params(), 5e-3)
    assert info.value.code == ImageErrorCode.UNSUPPORTED_SAMPLE_RATE


def test_unstable_design() -> None:
    params = design_state_space([1.0], [1.0, -5.0], 1e-3)
    with pytest.raises(FirmwareError) as info:
        build_image("state_space", params)
    assert info.value.code == ImageErrorCode.UNSTABLE_DESIGN
    expect(build_image("state_space", params, check=False), ImageErrorCode.UNSTABLE_DESIGN)
    assert isinstance(validate_image(build_image("state_space", StateSpaceModel.example_params())), ValidatedImage)


def test_load_image_raises_typed_errors(pid_image: bytes) -> None:
    with pytest.raises(ImageError) as info:
        load_image(pid_image[:-1])
    assert info.value.code == ImageErrorCode.TRUNCATED
    assert "TRUNCATED" in str(info.value)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash(data: bytes) -> None:
    result = validate_image(data)
    assert isinstance(result, FirmwareError)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MODELS), st.data())
def test_mutated_images_never_crash(name: str, data: st.DataObject) -> None:
    image = bytearray(build_image(name, get_model(name).example_params()))
    for _ in range(data.draw(st.integers(min_value=1, max_value=4))):
        i = data.draw(st.integers(min_value=0, max_value=len(image) - 1))
        image[i] = data.draw(st.integers(min_value=0, max_value=255))
    fix_crc = data.draw(st.booleans())
    blob = with_crc(bytes(image[:-4])) if fix_crc else bytes(image)
    result = validate_image(blob)  # must not raise, whatever the bytes
    assert isinstance(result, ValidatedImage | FirmwareError)


def format_offsets(image: bytes) -> list[int]:
    """Where each entry's format code sits in ``image``."""
    offsets, offset = [], HEADER_SIZE
    for entry in parse_image(image).params:
        offsets.append(offset + NAME_SIZE)
        offset += ENTRY_FIXED_SIZE + PARAM_VALUE[entry.fmt].sizeof()
    return offsets


@pytest.mark.slow
def test_seeded_fuzz_with_recomputed_crc_raises_only_image_errors() -> None:
    """A few thousand images past the CRC check: mutated bytes of every model's image (entry formats,
    counts, lengths, names) and random bodies behind a valid preamble; the parser raises ImageError only."""
    rng = random.Random(12)
    images = [build_image(name, get_model(name).example_params()) for name in MODELS]
    format_bytes = [format_offsets(image) for image in images]
    codes = [int(f) for f in FixedFormat]
    outcomes: dict[str, int] = {}
    for case in range(4000):
        which = rng.randrange(len(images))
        image = bytearray(images[which])
        if case % 4 == 3:  # a random body behind a valid preamble of the right length
            image[PREAMBLE_BYTES:-4] = rng.randbytes(len(image) - PREAMBLE_BYTES - 4)
        elif case % 4 == 2:  # entries declaring other (valid) formats: words of another size
            for offset in rng.sample(format_bytes[which], rng.randint(1, len(format_bytes[which]))):
                image[offset] = rng.choice(codes)
        else:
            for _ in range(rng.randint(1, 6)):
                image[rng.randrange(PREAMBLE_BYTES, len(image) - 4)] = rng.randrange(256)
        blob = with_crc(bytes(image[:-4]))
        try:
            parse_image(blob)
            outcome = "parsed"
        except ImageError as exc:
            outcome = exc.code.name
        result = validate_image(blob)
        assert isinstance(result, ValidatedImage | FirmwareError)
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
    assert outcomes.get("MALFORMED", 0) > 100 and outcomes.get("parsed", 0) > 100, outcomes


def test_every_code_is_stable() -> None:
    # the numbers cards write into their status: a renumbering would break hosts
    assert [(c.name, int(c)) for c in ImageErrorCode][:13] == [
        ("OK", 0), ("BAD_MAGIC", 1), ("BAD_CRC", 2), ("TRUNCATED", 3), ("BAD_FORMAT_VERSION", 4),
        ("UNKNOWN_MODEL", 5), ("MODEL_VERSION_MISMATCH", 6), ("MISSING_PARAMETER", 7), ("UNKNOWN_PARAMETER", 8),
        ("OUT_OF_RANGE", 9), ("OVERSIZED", 10), ("UNSUPPORTED_SAMPLE_RATE", 11), ("UNSTABLE_DESIGN", 12),
    ]
    assert MAGIC == b"HILF"
    assert set(MODELS) <= set(model_names())
