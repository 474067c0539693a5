"""Image files the visual server is given (marker pictures, recorded frames, a goal photo),
refused by their size before any pixel is decoded.

A compressed image says nothing about its decoded size until its header is read: a PNG of a
few hundred bytes can declare 30000 x 30000 px, which ``cv2.imread`` then allocates (2.5 GB
for one grey channel, more as BGR) and SIFT multiplies. So every image the twin reads from a
user is first checked by its file size, then by the width and height its own header declares
(the PNG IHDR chunk, the JPEG SOFn segment, the BMP info header, the TIFF IFD, the PNM
header; :func:`declared_size`), and only then decoded. A file whose header is none of these
is refused: its decoded size cannot be known before decoding it. OpenCV's own cap
(``OPENCV_IO_MAX_IMAGE_PIXELS``, 2**30 px by default) is far above what the twin can handle.

The bounds (measured with ``cv2.SIFT_create().detect`` on a textured grey image, peak RSS of
the process with /usr/bin/time: 1024 px square 0.30 GB and 1.0 s, 2048 px 1.0 GB and 3.3 s,
4096 px 3.9 GB and 18 s):

* :data:`MAX_MARKER_PIXELS`: a marker is a 12 cm plate the 640 x 480 overhead camera sees
  about 41 px wide; the database views are 96 px square. 2048 x 2048 px is 50 times that
  width, room for a cropped phone photo, and SIFT on it stays near 1 GB.
* :data:`MAX_FRAME_PIXELS`: a recorded frame or goal photo is a camera's frame; the thesis's
  webcam is 640 x 480, and a 4K UHD frame (3840 x 2160, the largest webcam on sale) still fits.
* :data:`MAX_IMAGE_BYTES`: above a raw 4K RGBA frame (33 MB, a BMP or an incompressible PNG
  of it), so no image within the pixel bounds is refused by its bytes.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rain_twin.core.errors import UserError

MAX_MARKER_PIXELS = 2048 * 2048
MAX_FRAME_PIXELS = 3840 * 2160
MAX_IMAGE_BYTES = 64 * 1024 * 1024
FORMATS = "PNG, JPEG, BMP, TIFF or PNM (PPM/PGM/PBM)"

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers: C0..CF except DHT (C4), JPG (C8) and DAC (CC) (ITU-T T.81, Table B.1)
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _png(data: bytes) -> tuple[int, int] | None:
    # signature, then the IHDR chunk first (PNG spec 5.2, 11.2.2): length, "IHDR", width, height
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", data[16:24])


def _jpeg(data: bytes) -> tuple[int, int] | None:
    # segments after SOI: FF <marker> <2-byte length incl. itself> ...; SOFn: P, Y (height), X (width)
    k = 2
    while k + 4 <= len(data):
        if data[k] != 0xFF:
            return None
        marker = data[k + 1]
        if marker == 0xFF:                 # fill byte
            k += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):   # TEM, RSTn: no length
            k += 2
            continue
        if marker in (0xD9, 0xDA):          # EOI or SOS before any frame header
            return None
        (length,) = struct.unpack(">H", data[k + 2:k + 4])
        if marker in _JPEG_SOF:
            if k + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[k + 5:k + 9])
            return (width, height) if height else None   # height 0: set later by a DNL segment
        k += 2 + length
    return None


def _bmp(data: bytes) -> tuple[int, int] | None:
    if len(data) < 26:
        return None
    (header,) = struct.unpack("<I", data[14:18])
    if header == 12:                        # BITMAPCOREHEADER: 16-bit sizes
        return struct.unpack("<HH", data[18:22])
    width, height = struct.unpack("<ii", data[18:26])
    return abs(width), abs(height)          # a negative height is a top-down bitmap


def _tiff(data: bytes) -> tuple[int, int] | None:
    # TIFF 6.0 section 2: byte order, 42, offset of the first IFD; ImageWidth 256, ImageLength 257
    end = "<" if data[:2] == b"II" else ">"
    if len(data) < 8 or struct.unpack(end + "H", data[2:4])[0] != 42:
        return None                         # BigTIFF (43) and anything else: not read
    (ifd,) = struct.unpack(end + "I", data[4:8])
    if ifd + 2 > len(data):
        return None
    (n,) = struct.unpack(end + "H", data[ifd:ifd + 2])
    found: dict[int, int] = {}
    for e in range(n):
        entry = data[ifd + 2 + 12 * e:ifd + 14 + 12 * e]
        if len(entry) < 12:
            return None
        tag, kind = struct.unpack(end + "HH", entry[:4])
        if tag in (256, 257):
            if kind == 3:                   # SHORT
                (found[tag],) = struct.unpack(end + "H", entry[8:10])
            elif kind == 4:                 # LONG
                (found[tag],) = struct.unpack(end + "I", entry[8:12])
    if 256 in found and 257 in found:
        return found[256], found[257]
    return None


def _pnm(data: bytes) -> tuple[int, int] | None:
    # Netpbm: "P1".."P6", then width and height as ASCII decimals, '#' comments to the line's end
    numbers: list[int] = []
    k = 2
    while len(numbers) < 2 and k < min(len(data), 4096):
        c = data[k:k + 1]
        if c == b"#":
            nl = data.find(b"\n", k)
            k = len(data) if nl < 0 else nl + 1
        elif c.isspace():
            k += 1
        elif c.isdigit():
            j = k
            while j < len(data) and j - k < 12 and data[j:j + 1].isdigit():
                j += 1
            numbers.append(int(data[k:j]))
            k = j
        else:
            return None
    return (numbers[0], numbers[1]) if len(numbers) == 2 else None


def declared_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) an image's header declares, read from its first bytes only; None when the
    bytes are not a PNG, JPEG, BMP, TIFF or PNM image or their header is cut short."""
    if data.startswith(_PNG_SIGNATURE):
        return _png(data)
    if data.startswith(b"\xff\xd8"):
        return _jpeg(data)
    if data.startswith(b"BM"):
        return _bmp(data)
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff(data)
    if len(data) > 2 and data[:1] == b"P" and data[1:2] in b"123456":
        return _pnm(data)
    return None


def check_declared(data: bytes, where: str, max_pixels: int) -> tuple[int, int]:
    """The header's (width, height), or a UserError naming ``where`` when it is unreadable, empty
    or above ``max_pixels``."""
    size = declared_size(data)
    if size is None:
        raise UserError(f"{where}: not a {FORMATS} image with a readable header (its size must be known "
                        f"before it is decoded)")
    w, h = size
    if w < 1 or h < 1:
        raise UserError(f"{where}: the image declares {w}x{h} px, expected at least 1x1")
    if w * h > max_pixels:
        raise UserError(f"{where}: the image declares {w}x{h} px = {w * h / 1e6:.1f} megapixels, more than the "
                        f"{max_pixels / 1e6:.1f} megapixels allowed (refused before decoding it)")
    return w, h


def read_image_file(path: Path, what: str, max_pixels: int, flags: int | None = None) -> np.ndarray:
    """Decode the image file ``path`` with ``cv2.imdecode(..., flags)`` (default IMREAD_COLOR) after its
    bytes and its declared pixels are checked; ``what`` names it in the one-line errors (``--marker``)."""
    import cv2

    where = f"{what} {path}"
    if path.is_dir():
        raise UserError(f"{where}: is a folder, expected an image file")
    try:
        with open(path, "rb") as f:
            size = f.seek(0, 2)
            if size > MAX_IMAGE_BYTES:
                raise UserError(f"{where}: {size} bytes, more than the {MAX_IMAGE_BYTES // 2**20} MiB an image "
                                f"may have")
            f.seek(0)
            data = f.read()
    except FileNotFoundError:
        raise UserError(f"{where}: no such file") from None
    except OSError as exc:
        raise UserError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    if not data:
        raise UserError(f"{where}: the file is empty (0 bytes)")
    check_declared(data, where, max_pixels)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR if flags is None else flags)
    if img is None:
        raise UserError(f"{where}: not an image OpenCV can read (a damaged or cut-short file?)")
    return img
