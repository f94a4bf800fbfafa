"""The card's end of the download handshake through the global memory (docs/card.md, "Download").

The host writes ``download.request`` (a doorbell record: the write wakes waiters) and the staging
buffer; the addressed card answers in ``download.status``. Every request carries a new ``tag``
that the answer echoes, so the host knows which request an answer is for. The requests:

* ``BEGIN`` (card, length, image_crc, chunk_count): start a transfer (a transfer in progress is
  abandoned). Refused with ``error_code = OVERSIZED`` (``transfer_error = LENGTH``) when the
  announced length exceeds the 16 KiB image limit. Answer: ``BUSY`` (receiving), ``received = 0``.
* ``CHUNK`` (chunk_index, chunk_length, chunk_crc): the chunk is in the staging buffer from offset
  0; the card copies it out and checks its CRC-32. Answer ``CHUNK_OK`` with ``chunk_index`` and
  ``received``; refused with ``transfer_error`` NOT_BEGUN, SEQUENCE (index out of order), LENGTH
  (more bytes than announced or than the staging buffer) or CHUNK_CRC.
* ``COMMIT``: the whole image must have arrived (LENGTH) with the announced CRC (CHUNK_CRC); then
  the card's firmware slot validates it. Answer ``ACCEPTED`` (the image is switched in at the
  next sample boundary) or ``REFUSED`` with the image's :class:`ImageErrorCode`.
* ``ABORT``: forget the transfer. Answer ``IDLE`` with ``transfer_error = ABORTED``.

Any refusal ends the transfer; the running model is never touched by the transfer. The service
runs in a thread of the card process, sleeping in the kernel on the request record, so it answers
within the doorbell latency whatever the card's main loop is doing (also while a lock-step clock is
held); only the switch waits for the sample boundary.
"""

from __future__ import annotations

import logging
import threading
import zlib
from collections.abc import Callable

from firmware_models.errors import ImageErrorCode
from hil.joint_card.image import MAX_IMAGE_SIZE
from hil.memory import DownloadRequest, DownloadStatus, GlobalMemory, HandshakeCode

log = logging.getLogger("hil.card.download")

STAGING_BYTES = 2 * 0x2000
WAIT_SLICE = 0.1  # s: the service re-checks its stop flag this often while no request comes

Offer = Callable[[bytes], ImageErrorCode]


class DownloadService:
    """Serve the download handshake for card ``card`` (0-based) of ``mem``; ``offer`` validates images."""

    def __init__(
        self, mem: GlobalMemory, card: int, offer: Offer, note_error: Callable[[ImageErrorCode], None] | None = None
    ) -> None:
        self.mem = mem
        self.card = card
        self.offer = offer
        self.note_error = note_error  # told of image codes refused by the transfer itself (OVERSIZED)
        area = mem.download
        self.request = area.request
        self.status = area.status
        self.staging = area.staging
        self._seen_seq = self.request.seq  # requests written before the card started are not answered
        self._buf = bytearray()
        self._length = 0
        self._crc = 0
        self._next_chunk = 0
        self.active = False  # a transfer is in progress
        self.answered = 0
        self.accepted = 0
        self.refused = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the thread ------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self.serve, name=f"card{self.card}-download", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def serve(self) -> None:
        while not self._stop.is_set():
            self.request.wait_change(self._seen_seq, WAIT_SLICE)
            try:
                self.poll()
            except Exception:  # a broken request must never kill the card
                log.exception("card %d: download request failed", self.card)
                self._reset()

    # -- one request -----------------------------------------------------------------------------
    def poll(self) -> bool:
        """Answer the current request if it is new and addressed to this card; True if answered."""
        snap = self.request.read()
        if snap.seq == self._seen_seq:
            return False
        self._seen_seq = snap.seq
        if snap.card != self.card:
            if self.active:  # another card's transfer overwrote the staging buffer
                log.info("card %d: transfer abandoned (a request for card %d)", self.card, snap.card)
                self._reset()
            return False
        req = snap.request
        if req == DownloadRequest.BEGIN:
            self._begin(snap.tag, snap.length, snap.image_crc)
        elif req == DownloadRequest.CHUNK:
            self._chunk(snap.tag, snap.chunk_index, snap.chunk_length, snap.chunk_crc)
        elif req == DownloadRequest.COMMIT:
            self._commit(snap.tag)
        elif req == DownloadRequest.ABORT:
            self._reset()
            self._answer(snap.tag, DownloadStatus.IDLE, transfer_error=HandshakeCode.ABORTED)
        else:
            return False
        self.answered += 1
        return True

    def _begin(self, tag: int, length: int, crc: int) -> None:
        self._reset()
        if length > MAX_IMAGE_SIZE:
            self._refuse(tag, HandshakeCode.LENGTH, ImageErrorCode.OVERSIZED)
            if self.note_error is not None:
                self.note_error(ImageErrorCode.OVERSIZED)
            return
        self.active = True
        self._length = length
        self._crc = crc
        self._answer(tag, DownloadStatus.BUSY)

    def _chunk(self, tag: int, index: int, length: int, crc: int) -> None:
        if not self.active:
            self._refuse(tag, HandshakeCode.NOT_BEGUN)
            return
        if index != self._next_chunk:
            self._refuse(tag, HandshakeCode.SEQUENCE)
            return
        if length > STAGING_BYTES or len(self._buf) + length > self._length:
            self._refuse(tag, HandshakeCode.LENGTH)
            return
        data = self.staging.read(length)
        if zlib.crc32(data) != crc:
            self._refuse(tag, HandshakeCode.CHUNK_CRC)
            return
        self._buf += data
        self._next_chunk += 1
        self._answer(tag, DownloadStatus.CHUNK_OK, chunk_index=index)

    def _commit(self, tag: int) -> None:
        if not self.active:
            self._refuse(tag, HandshakeCode.NOT_BEGUN)
            return
        if len(self._buf) != self._length:
            self._refuse(tag, HandshakeCode.LENGTH)
            return
        data = bytes(self._buf)
        if zlib.crc32(data) != self._crc:
            self._refuse(tag, HandshakeCode.CHUNK_CRC)
            return
        try:
            code = self.offer(data)
        except Exception:  # a bug in a check: the host still gets an answer, the log the traceback
            log.exception("card %d: checking an image of %d bytes failed; refused as MALFORMED", self.card, len(data))
            code = ImageErrorCode.MALFORMED
        received = len(data)
        self._reset()
        if code == ImageErrorCode.OK:
            self.accepted += 1
            self._answer(tag, DownloadStatus.ACCEPTED, received=received)
        else:
            self.refused += 1
            self._answer(tag, DownloadStatus.REFUSED, error_code=code, received=received)

    # -- helpers ---------------------------------------------------------------------------------
    def _reset(self) -> None:
        self.active = False
        self._buf = bytearray()
        self._length = 0
        self._crc = 0
        self._next_chunk = 0

    def _refuse(self, tag: int, why: HandshakeCode, code: ImageErrorCode = ImageErrorCode.OK) -> None:
        received = len(self._buf)
        self._reset()
        self.refused += 1
        self._answer(tag, DownloadStatus.REFUSED, error_code=code, transfer_error=why, received=received)

    def _answer(
        self,
        tag: int,
        status: DownloadStatus,
        *,
        error_code: ImageErrorCode = ImageErrorCode.OK,
        transfer_error: HandshakeCode = HandshakeCode.NONE,
        chunk_index: int = 0,
        received: int | None = None,
    ) -> None:
        self.status.overwrite(
            status=int(status),
            error_code=int(error_code),
            tag=tag,
            card=self.card,
            chunk_index=chunk_index,
            transfer_error=int(transfer_error),
            received=len(self._buf) if received is None else received,
        )

