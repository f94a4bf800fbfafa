"""Host side of the verified download (SYSTEM.md §5; the card's side is hil.joint_card.transfer).

    from hil.host.transfer import download, DownloadRefused
    with GlobalMemory.open("lab") as mem:
        result = download(mem, axis=1, model_name="pid", params={"kp": 20, "kd": 6})
        print(result.model_name, hex(result.crc32), f"{result.elapsed * 1e3:.2f} ms")

:func:`download` builds the image (:func:`hil.joint_card.image.build_image`, which refuses bad
parameters on the host with the same typed error the card would give), writes it in chunks into
the staging buffer with the handshake, and waits for the card's answer. :func:`download_image`
sends bytes as they are (fault tests, images built elsewhere). A refusal raises
:class:`DownloadRefused` carrying the card's :class:`ImageErrorCode` (``code``) or handshake
:class:`HandshakeCode` (``transfer_error``) and a one-line message; no answer within ``timeout``
raises :class:`DownloadTimeout`.

Only one download runs at a time on a memory (the download area is shared by all cards): the
host takes an exclusive ``flock`` on the memory file for the duration. ``from hil.host import
download`` gives the function (this module is ``hil.host.transfer``, so no module shadows it).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from firmware_models import FirmwareError, model_names
from firmware_models.errors import ImageErrorCode
from hil.errors import HilError
from hil.joint_card.image import build_image, validate_image
from hil.memory import DownloadRequest, DownloadStatus, GlobalMemory, HandshakeCode
from hil.memory.layout import STAGING_BYTES

__all__ = [
    "DEFAULT_CHUNK",
    "DownloadError",
    "DownloadRefused",
    "DownloadResult",
    "DownloadTimeout",
    "download",
    "download_image",
    "resolve_model_name",
]

DEFAULT_CHUNK = 4096  # bytes per chunk; the staging buffer holds 16 KiB
DEFAULT_TIMEOUT = 2.0  # s for the whole download
SYSTEM_TIMEOUT = 10.0  # wall s for a download into a running system: generous, the machine may be loaded


class DownloadError(HilError):
    """A download did not complete (base of the two below)."""


class DownloadRefused(DownloadError):
    """The card refused the image or the transfer. ``code``: the image's check; ``transfer_error``: the handshake's."""

    def __init__(self, axis: int, code: ImageErrorCode, transfer_error: HandshakeCode, detail: str = "") -> None:
        self.axis = axis
        self.elapsed = 0.0  # s from BEGIN to the card's refusal (set by download_image)
        self.code = ImageErrorCode(code)
        self.transfer_error = HandshakeCode(transfer_error)
        if self.code != ImageErrorCode.OK:
            what = f"image refused: {self.code.name} ({int(self.code)})"
        else:
            what = f"transfer refused: {self.transfer_error.name} ({int(self.transfer_error)})"
        super().__init__(f"card {axis}: {what}" + (f": {detail}" if detail else ""))


class DownloadTimeout(DownloadError, TimeoutError):
    """The card did not answer in time (not running, or busy beyond the timeout)."""


@dataclass(frozen=True, slots=True)
class DownloadResult:
    axis: int
    model_name: str
    model_version: int
    crc32: int  # the image's CRC-32 (its last four bytes), as the card's status shows it
    length: int  # bytes
    chunks: int
    elapsed: float  # s, from BEGIN to the card's answer (to the switch with wait_active)
    active: bool  # the card's status showed the image running (wait_active)


def resolve_model_name(status_name: str) -> str:
    """The installed model whose name the 8-character status field shows (the field truncates)."""
    names = model_names()
    if not status_name or status_name in names:
        return status_name
    matches = [n for n in names if n.startswith(status_name)]
    return matches[0] if len(matches) == 1 else status_name


def download(
    mem: GlobalMemory,
    axis: int,
    model_name: str,
    params: Mapping[str, float],
    *,
    sample_period: float | None = None,
    timeout: float = DEFAULT_TIMEOUT,
    chunk_size: int = DEFAULT_CHUNK,
    wait_active: bool = True,
    check: bool = True,
) -> DownloadResult:
    """Build the image of ``model_name`` with ``params`` (physical units) and download it to ``axis``.

    ``sample_period`` defaults to the memory's. With ``wait_active`` (the default) the call also
    waits until the card's status shows the new image running (the switch at the next sample
    boundary; refused there with BUMPLESS_NOT_SUPPORTED if the servo came on meanwhile). A host
    that holds a lock-step clock (a timed bus client that does not wait) must pass
    ``wait_active=False``: the card answers the handshake at once, but switches only when its
    next sample comes.
    """
    period = mem.sample_period if sample_period is None else sample_period
    data = build_image(model_name, params, period, check=check)
    return download_image(mem, axis, data, timeout=timeout, chunk_size=chunk_size, wait_active=wait_active)


def download_image(
    mem: GlobalMemory,
    axis: int,
    data: bytes,
    *,
    timeout: float = DEFAULT_TIMEOUT,
    chunk_size: int = DEFAULT_CHUNK,
    wait_active: bool = True,
) -> DownloadResult:
    """Download raw image bytes to ``axis`` (1-based) through the handshake; see :func:`download`."""
    if not 1 <= axis <= mem.axes:
        raise DownloadError(f"no axis {axis}: memory {mem.name!r} has axes 1..{mem.axes}")
    if not 2 <= chunk_size <= STAGING_BYTES or chunk_size % 2:
        raise DownloadError(f"chunk size must be even, 2..{STAGING_BYTES} bytes, got {chunk_size}")
    data = bytes(data)
    card = axis - 1
    deadline = time.monotonic() + timeout
    area = mem.download
    chunks = [data[i : i + chunk_size] for i in range(0, len(data), chunk_size)] or [b""]
    with _exclusive(mem, deadline):
        t0 = time.perf_counter()
        tag = area.request.tag
        status_seq = area.status.seq

        answered = 0.0

        def ask(**fields: int) -> Any:
            nonlocal tag, status_seq, answered
            tag = (tag + 1) & 0xFFFF or 1
            area.request.write(card=card, tag=tag, **fields)
            answer, status_seq = _wait_answer(mem, card, tag, status_seq, deadline, axis)
            answered = time.perf_counter()
            return answer

        try:
            ans = ask(request=int(DownloadRequest.BEGIN), length=len(data), image_crc=zlib.crc32(data),
                      chunk_count=len(chunks), chunk_index=0, chunk_length=0, chunk_crc=0)
            _check(ans, axis, data, DownloadStatus.BUSY)
            for i, chunk in enumerate(chunks):
                area.staging.write(chunk.ljust(len(chunk) + len(chunk) % 2, b"\0"))
                ans = ask(request=int(DownloadRequest.CHUNK), chunk_index=i, chunk_length=len(chunk),
                          chunk_crc=zlib.crc32(chunk))
                _check(ans, axis, data, DownloadStatus.CHUNK_OK)
            ans = ask(request=int(DownloadRequest.COMMIT))
            _check(ans, axis, data, DownloadStatus.ACCEPTED)
            # counted from the acceptance: samples that passed while the card validated the image (a lock-step
            # clock runs on meanwhile) show the old model and the previous download's error
            before = mem.card(card).status.read()
        except DownloadRefused as exc:
            exc.elapsed = answered - t0 if answered else time.perf_counter() - t0
            raise
        except DownloadTimeout:
            with contextlib.suppress(Exception):
                tag = (tag + 1) & 0xFFFF or 1
                area.request.write(request=int(DownloadRequest.ABORT), card=card, tag=tag)
            raise
        elapsed = answered - t0
    crc = int.from_bytes(data[-4:], "little") if len(data) >= 4 else 0
    name, version = _identify(data)
    active = False
    if wait_active:
        _wait_switch(mem, card, axis, crc, before.sample_counter, deadline, data)
        active = True
        elapsed = time.perf_counter() - t0
    return DownloadResult(axis, name, version, crc, len(data), len(chunks), elapsed, active)


# -- helpers -------------------------------------------------------------------------------------


@contextlib.contextmanager
def _exclusive(mem: GlobalMemory, deadline: float) -> Iterator[None]:
    fd = os.open(mem.path, os.O_RDONLY)
    try:
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise DownloadTimeout(f"another download on memory {mem.name!r} did not finish in time") from None
                time.sleep(0.001)
        yield
    finally:
        os.close(fd)  # releases the lock


def _wait_answer(mem: GlobalMemory, card: int, tag: int, seq: int, deadline: float, axis: int) -> tuple[Any, int]:
    """The card's answer to request ``tag`` (a record of the download status block) and its seq."""
    status = mem.download.status
    while True:
        snap = status.read()
        if snap.seq != seq and snap.card == card and snap.tag == tag:
            return snap, snap.seq
        seq = snap.seq
        left = deadline - time.monotonic()
        if left <= 0:
            raise DownloadTimeout(f"card {axis}: no answer to the download handshake (is `hil card --axis {axis}` "
                                  "running on this memory?)")
        status.wait_change(seq, left)


def _check(answer: Any, axis: int, data: bytes, expected: DownloadStatus) -> None:
    if answer.status == expected:
        return
    code = ImageErrorCode(answer.error_code)
    why = HandshakeCode(answer.transfer_error)
    raise DownloadRefused(axis, code, why, _explain(code, why, data))


def _explain(code: ImageErrorCode, why: HandshakeCode, data: bytes) -> str:
    """The host's own reading of the refusal: the same check run here gives the detailed reason."""
    if code == ImageErrorCode.OK:
        return {
            HandshakeCode.CHUNK_CRC: "a chunk or the whole image arrived with another CRC",
            HandshakeCode.SEQUENCE: "chunk out of order",
            HandshakeCode.LENGTH: "more or fewer bytes than announced",
            HandshakeCode.NOT_BEGUN: "the card had no transfer in progress",
        }.get(why, "")
    if code == ImageErrorCode.BUMPLESS_NOT_SUPPORTED:
        return "the servo is on and this model has no bumpless transfer; switch the servo off first"
    if code == ImageErrorCode.UNSUPPORTED_SAMPLE_RATE:
        local = validate_image(data)
        if not isinstance(local, FirmwareError):
            return f"the image runs at {local.sample_period * 1e3:g} ms, not at the card's period"
    local = validate_image(data)
    if isinstance(local, FirmwareError) and local.code == code:
        return str(local.args[0]) if local.args else ""
    return ""


def _identify(data: bytes) -> tuple[str, int]:
    """Model name and version as the image declares them (best effort: the bytes may be garbage)."""
    name = data[16:32].rstrip(b"\0").decode("ascii", errors="replace")
    version = int.from_bytes(data[32:34], "little") if len(data) >= 34 else 0
    return name, version


def _wait_switch(
    mem: GlobalMemory, card: int, axis: int, crc: int, counter0: int, deadline: float, data: bytes
) -> None:
    """Wait until the card has passed a sample boundary after accepting, then check what runs."""
    status = mem.card(card).status
    while True:
        snap = status.read()
        if (snap.sample_counter - counter0) & 0xFFFFFFFF >= 2:
            if snap.algorithm_crc == crc:
                return
            code = ImageErrorCode(snap.download_error)
            if code != ImageErrorCode.OK:
                raise DownloadRefused(axis, code, HandshakeCode.NONE, "at the sample boundary: " + _explain(
                    code, HandshakeCode.NONE, data))
        left = deadline - time.monotonic()
        if left <= 0:
            raise DownloadTimeout(f"card {axis}: accepted the image but did not switch to it in time "
                                  "(is its sample loop running?)")
        status.wait_change(snap.seq, min(left, 0.002))
