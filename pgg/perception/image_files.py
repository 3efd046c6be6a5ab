"""JPEG and PNG file bytes: their format and size read from the header, and decoding.

A camera image arrives as file bytes from the LAN. Decoding allocates what the
header declares (a 1 MB PNG of zeros may declare 20000 x 20000 px: 1.2 GB of
BGR pixels and seconds of inflation), so the size is read from the header
first and checked against what the caller expects before any pixel is
decoded. Only the two formats the wire schema names are read: OpenCV's
``imdecode`` would also take BMP, TIFF, WebP, JPEG 2000, GIF, PFM, HDR, ...,
each another decoder on the attack surface and none documented.

EXIF orientation is ignored: a camera image's pixel coordinates are the
sensor's, which the intrinsics, detections and depth maps all refer to
(``cv2.IMREAD_COLOR`` alone would rotate a JPEG tagged Orientation=6 by 90°).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOI = b"\xff\xd8"
# SOF0-SOF15 carry the frame size, except DHT (C4), JPG (C8) and DAC (CC).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset(range(0xD0, 0xD9)) | {0x01}  # RSTn, SOI, EOI, TEM: no length
_JPEG_SOS = 0xDA  # entropy-coded data follows; a frame header must come before it

@dataclass(frozen=True)
class ImageHeader:
    """What a JPEG or PNG file declares, read without decoding it.

    Attributes:
        format: ``"png"`` or ``"jpeg"``.
        width_px, height_px: the declared size (stored orientation).
        bit_depth: bits per sample (PNG 1-16, JPEG 8 or 12).
        channels: samples per pixel (PNG by colour type; JPEG components).
    """

    format: Literal["png", "jpeg"]
    width_px: int
    height_px: int
    bit_depth: int
    channels: int


class HeaderError(ValueError):
    """Bytes that are not a PNG or JPEG whose size can be read; the message says why."""


_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # PNG colour type -> samples per pixel


def _png_header(data: bytes) -> ImageHeader:
    if len(data) < 33:
        raise HeaderError(f"PNG truncated in its header ({len(data)} bytes)")
    length, kind = struct.unpack(">I4s", data[8:16])
    if kind != b"IHDR" or length != 13:
        raise HeaderError("PNG does not start with an IHDR chunk")
    width, height, bit_depth, colour = struct.unpack(">IIBB", data[16:26])
    if colour not in _PNG_CHANNELS:
        raise HeaderError(f"PNG colour type {colour} is not one PNG defines")
    return ImageHeader("png", width, height, bit_depth, _PNG_CHANNELS[colour])


def _jpeg_header(data: bytes) -> ImageHeader:
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            raise HeaderError(f"JPEG marker expected at byte {pos}")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_STANDALONE:
            pos += 2
            continue
        if marker == _JPEG_SOS:
            break
        (length,) = struct.unpack(">H", data[pos + 2:pos + 4])
        if length < 2:
            raise HeaderError(f"JPEG segment of length {length} at byte {pos}")
        if marker in _JPEG_SOF:
            if pos + 10 > n or length < 8:
                raise HeaderError("JPEG frame header truncated")
            precision, height, width, components = struct.unpack(">BHHB", data[pos + 4:pos + 10])
            if height == 0:  # the height comes later, in a DNL segment libjpeg refuses
                raise HeaderError("JPEG frame header declares no height (DNL)")
            return ImageHeader("jpeg", width, height, precision, components)
        pos += 2 + length
    raise HeaderError("JPEG has no frame header (SOF) before its image data")


def image_header(data: bytes) -> ImageHeader:
    """The format and size a JPEG or PNG file declares; reads only its header.

    Raises:
        HeaderError: bytes that are neither a PNG nor a JPEG, or whose header is
            truncated or malformed.
    """
    if data.startswith(PNG_SIGNATURE):
        return _png_header(data)
    if data.startswith(_JPEG_SOI):
        return _jpeg_header(data)
    raise HeaderError("neither a PNG nor a JPEG file signature")


def decode_file(data: bytes, flags: int) -> npt.NDArray[Any] | None:
    """``cv2.imdecode`` with EXIF orientation ignored (None when it does not decode).

    Call :func:`image_header` first and check the size: this allocates what the
    header declares.
    """
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags | cv2.IMREAD_IGNORE_ORIENTATION)
    return None if image is None else np.asarray(image)
