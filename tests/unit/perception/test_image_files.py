"""Camera images on the wire: JPEG and PNG only, their size checked from the header before
any pixel is decoded (a decompression bomb costs nothing), EXIF orientation ignored."""

from __future__ import annotations

import struct
import zlib
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from pgg.errors import InvalidInput
from pgg.geo import camera_rig
from pgg.perception.image_files import HeaderError, image_header
from pgg.perception.stage import decode_image, perceive_window
from pgg.schemas import Window, parse_window


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def _png_declaring(width: int, height: int) -> bytes:
    """A few hundred bytes that declare ``width`` x ``height`` RGB pixels (the first rows)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * (1 + 3 * width) * 4, 9)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(
        b"IEND", b"")


def _encode(ext: str, image: npt.NDArray[Any]) -> bytes:
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


def _with_exif_orientation(jpeg: bytes, orientation: int) -> bytes:
    """``jpeg`` with an APP1 EXIF segment whose one IFD entry is Orientation (0x0112)."""
    tiff = (b"MM\x00\x2a" + struct.pack(">IH", 8, 1)
            + struct.pack(">HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack(">I", 0))
    app1 = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + jpeg[2:]


def _window(frames: list[dict[str, Any]], width: int = 64, height: int = 48) -> Window:
    for i, frame in enumerate(frames):
        frame.setdefault("t_s", 0.1 * i)
        frame.setdefault("pose", {"lat_deg": 47.14, "lon_deg": 9.52})
    camera = {"width_px": width, "height_px": height, "fx_px": 100.0, "fy_px": 100.0,
              "cx_px": width / 2, "cy_px": height / 2}
    return parse_window({"robot_id": "r", "recording_id": "rec", "window_id": "rec/0",
                         "seq": 0, "t_start_s": 0.0, "t_end_s": 3.0, "camera": camera,
                         "frames": frames, "description": None})


@pytest.mark.parametrize(("ext", "fmt", "channels"), [(".png", "png", 3), (".jpg", "jpeg", 3)])
def test_the_header_gives_format_and_size(ext: str, fmt: str, channels: int) -> None:
    header = image_header(_encode(ext, np.zeros((48, 64, 3), np.uint8)))
    assert (header.format, header.width_px, header.height_px) == (fmt, 64, 48)
    assert (header.bit_depth, header.channels) == (8, channels)


def test_a_16_bit_grey_png_header() -> None:
    header = image_header(_encode(".png", np.zeros((5, 7), np.uint16)))
    assert (header.width_px, header.height_px, header.bit_depth, header.channels) == (7, 5, 16, 1)


@pytest.mark.parametrize("data", [b"", b"GIF89a", b"\x89PNG\r\n\x1a\n\0\0", b"\xff\xd8\xff",
                                  b"\xff\xd8\xff\xda\0\x02", b"\xff\xd8\xff\xe0\0\x01xx"])
def test_headers_that_are_no_png_or_jpeg_are_refused(data: bytes) -> None:
    with pytest.raises(HeaderError):
        image_header(data)


@pytest.mark.parametrize("where", ["left", "right", "depth"])
def test_a_decompression_bomb_is_refused_before_it_is_decoded(
        where: str, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_decoding(*args: object) -> None:
        raise AssertionError("cv2.imdecode was called on an image of the wrong size")

    monkeypatch.setattr(cv2, "imdecode", no_decoding)
    bomb = _png_declaring(30000, 30000)  # 2.7 GB of BGR once decoded
    image: dict[str, Any] = {"data": bomb}
    if where == "depth":
        image["encoding"] = "png_uint16_mm"
    needs_depth = [{"label": "bench", "bbox_xyxy_px": [0, 0, 10, 10]}]
    window = _window([{"images": {where: image}, "detections": needs_depth}])
    with pytest.raises(InvalidInput) as err:
        perceive_window(window)
    assert err.value.field == f"frames[0].images.{where}"
    assert "30000x30000 px but camera says 64x48" in err.value.reason


@pytest.mark.parametrize("ext", [".bmp", ".tiff", ".webp", ".ppm"])
def test_formats_other_than_jpeg_and_png_are_refused(ext: str) -> None:
    data = _encode(ext, np.full((48, 64, 3), 128, np.uint8))
    with pytest.raises(InvalidInput) as err:
        perceive_window(_window([{"images": {"left": {"data": data}}}]))
    assert err.value.field == "frames[0].images.left"
    assert "not a decodable JPEG or PNG image" in err.value.reason


def test_exif_orientation_is_ignored() -> None:
    """Pixel coordinates are the sensor's: a JPEG tagged Orientation=6 (rotate 90°) is read
    as stored, not turned into a 48x64 image that the camera's 64x48 refuses."""
    image = np.zeros((48, 64, 3), np.uint8)
    image[:, :32] = 255  # left half white
    jpeg = _with_exif_orientation(_encode(".jpg", image), 6)
    window = _window([{"images": {"left": {"data": jpeg}}}])
    camera, _ = camera_rig(window.camera)
    decoded = decode_image(jpeg, "frames[0].images.left", camera)
    assert decoded.shape == (48, 64, 3)
    assert decoded[:, :28].min() > 200 and decoded[:, 36:].max() < 50
    perceive_window(window)  # no error


def test_a_depth_png_that_is_not_16_bit_grey_is_refused_from_its_header(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def no_decoding(*args: object) -> None:
        raise AssertionError("decoded")

    data = _encode(".png", np.zeros((48, 64, 3), np.uint16))
    monkeypatch.setattr(cv2, "imdecode", no_decoding)
    depth = {"encoding": "png_uint16_mm", "data": data}
    with pytest.raises(InvalidInput) as err:
        perceive_window(_window([{"images": {"depth": depth},
                                  "detections": [{"label": "bench",
                                                  "bbox_xyxy_px": [0, 0, 10, 10]}]}]))
    assert err.value.field == "frames[0].images.depth"
    assert "single-channel uint16 PNG" in err.value.reason
