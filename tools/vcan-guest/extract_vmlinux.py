"""Extract the uncompressed ELF kernel from a bzImage (``vmlinuz``): ``extract_vmlinux.py VMLINUZ OUT``.

QEMU can boot the ELF through its PVH entry point (kernels with ``CONFIG_PVH=y``), which skips the
decompressor that costs about 2 s per boot under software emulation. Exits 1 if no ELF is found.
"""

import lzma
import sys
import zlib
from collections.abc import Callable, Iterator


def elf_images(image: bytes) -> Iterator[bytes]:
    """Every ELF that decompresses from an xz or gzip stream inside ``image``."""
    decompressors: list[tuple[bytes, Callable[[bytes], bytes]]] = [
        (b"\xfd7zXZ\x00", lambda d: lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(d)),
        (b"\x1f\x8b\x08", lambda d: zlib.decompressobj(31).decompress(d)),
    ]
    for magic, decompress in decompressors:
        offset = image.find(magic)
        while offset >= 0:
            try:
                out = decompress(image[offset:])
            except (lzma.LZMAError, zlib.error, EOFError):
                out = b""
            if out[:4] == b"\x7fELF":
                yield out
            offset = image.find(magic, offset + 1)


def main() -> int:
    source, target = sys.argv[1:3]
    with open(source, "rb") as f:
        image = f.read()
    for elf in elf_images(image):
        with open(target, "wb") as f:
            f.write(elf)
        return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
