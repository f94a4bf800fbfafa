"""Extract the uncompressed ELF kernel from a bzImage (``vmlinuz``): ``extract_vmlinux.py VMLINUZ OUT``.

QEMU can boot the ELF through its PVH entry point (kernels with ``CONFIG_PVH=y``), which skips the
decompressor that costs about 2 s per boot under software emulation. Exits 1 if no ELF is found.
"""

import lzma
import sys
import zlib


def candidates(image: bytes):  # type: ignore[no-untyped-def]
    for magic, decompress in (
        (b"\xfd7zXZ\x00", lambda d: lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(d)),
        (b"\x1f\x8b\x08", lambda d: zlib.decompressobj(31).decompress(d)),
    ):
        offset = image.find(magic)
        while offset >= 0:
            try:
                yield decompress(image[offset:])
            except (lzma.LZMAError, zlib.error, EOFError):
                pass
            offset = image.find(magic, offset + 1)


def main() -> int:
    source, target = sys.argv[1:3]
    with open(source, "rb") as f:
        image = f.read()
    for out in candidates(image):
        if out[:4] == b"\x7fELF":
            with open(target, "wb") as f:
                f.write(out)
            return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
