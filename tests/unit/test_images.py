"""Image files are refused by their bytes and by the size their header declares, before decoding."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from rain_twin.apps import vision_cli
from rain_twin.core.errors import UserError
from rain_twin.vision import images
from rain_twin.vision.images import MAX_MARKER_PIXELS, check_declared, declared_size, read_image_file


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bomb(width: int = 30000, height: int = 30000) -> bytes:
    """A valid PNG header declaring ``width`` x ``height`` grey px, with only two rows of zeros behind it:
    138 bytes that cv2.imread would allocate 900 MB for."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * (width + 1) * 2, 9)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tif", ".ppm", ".pgm"])
@pytest.mark.parametrize("shape", [(7, 13), (5, 9, 3)])
def test_the_header_gives_the_size_opencv_decodes(ext, shape):
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    if ext == ".ppm" and img.ndim == 2 or ext == ".pgm" and img.ndim == 3:
        pytest.skip("PPM holds colour, PGM grey")
    ok, buf = cv2.imencode(ext, img)
    assert ok
    assert declared_size(buf.tobytes()) == (shape[1], shape[0])


def test_a_jpeg_with_metadata_before_its_frame_header():
    ok, buf = cv2.imencode(".jpg", np.zeros((11, 17), np.uint8))
    data = buf.tobytes()
    app = b"\xff\xe1" + struct.pack(">H", 2 + 3000) + b"x" * 3000      # an APP1 segment (EXIF's)
    assert declared_size(data[:2] + app + data[2:]) == (17, 11)


@pytest.mark.parametrize("data", [b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"GIF89a....", b"RIFF....WEBP",
                                  b"II*\x00\xff\xff\xff\xff", b"P5 # only a comment", b"BM"])
def test_an_unreadable_header_is_refused(data):
    with pytest.raises(UserError, match="x.png: not a PNG, JPEG, BMP, TIFF or PNM"):
        check_declared(data, "x.png", MAX_MARKER_PIXELS)


def test_the_png_bomb_is_refused_without_decoding(tmp_path, monkeypatch, capsys):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(png_bomb())

    def no_decode(*args, **kwargs):
        raise AssertionError("the image was decoded")

    monkeypatch.setattr(cv2, "imdecode", no_decode)
    monkeypatch.setattr(cv2, "imread", no_decode)
    code = vision_cli.main(["robots", "add", "--db", str(tmp_path / "r.db"), "--id", "1", "--ip", "10.0.0.1",
                            "--marker", str(bomb), "--orientations", "0"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "bomb.png: the image declares 30000x30000 px = 900.0 megapixels, more than the 4.2" in err
    assert not (tmp_path / "r.db").exists() or (tmp_path / "r.db").stat().st_size == 0


def test_a_marker_just_above_the_bound_is_refused_and_one_at_it_accepted(tmp_path):
    side = int(MAX_MARKER_PIXELS ** 0.5)
    with pytest.raises(UserError, match="declares 2048x2049 px"):
        check_declared(png_bomb(side, side + 1), "m.png", MAX_MARKER_PIXELS)
    assert check_declared(png_bomb(side, side), "m.png", MAX_MARKER_PIXELS) == (side, side)


def test_file_size_folder_missing_and_empty(tmp_path, monkeypatch):
    big = tmp_path / "big.png"
    big.write_bytes(png_bomb(8, 8))
    monkeypatch.setattr(images, "MAX_IMAGE_BYTES", 50)
    with pytest.raises(UserError, match=r"big.png: \d+ bytes, more than the 0 MiB"):
        read_image_file(big, "--marker", MAX_MARKER_PIXELS)
    monkeypatch.undo()
    with pytest.raises(UserError, match="is a folder"):
        read_image_file(tmp_path, "--marker", MAX_MARKER_PIXELS)
    with pytest.raises(UserError, match="nope.png: no such file"):
        read_image_file(tmp_path / "nope.png", "--marker", MAX_MARKER_PIXELS)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(UserError, match="empty.png: the file is empty"):
        read_image_file(tmp_path / "empty.png", "--marker", MAX_MARKER_PIXELS)
    with pytest.raises(UserError, match="declares 0x8 px"):
        check_declared(png_bomb(0, 8), "z.png", MAX_MARKER_PIXELS)


def test_an_image_given_as_video_is_checked_before_ffmpeg_opens_it(tmp_path, monkeypatch, capsys):
    bomb = tmp_path / "frame.png"
    bomb.write_bytes(png_bomb(15000, 15000))      # FFmpeg would decode it whole (675 MB as BGR) just to open it
    monkeypatch.setattr(cv2, "VideoCapture", lambda *a: pytest.fail("opened"))
    code = vision_cli.main(["visual-server", "--video", str(bomb), "--calibration", "c.yaml", "--db", "r.db"])
    err = capsys.readouterr().err
    assert code == 2 and "frame.png: the image declares 15000x15000 px = 225.0 megapixels, more than the 8.3" in err


@pytest.mark.parametrize("angles", ["nan", "400", "-1", "0,inf"])
def test_marker_orientations_are_checked_before_any_image_is_read(tmp_path, capsys, angles):
    files = [a for _ in angles.split(",") for a in ("--marker", str(tmp_path / "m.png"))]
    code = vision_cli.main(["robots", "add", "--db", str(tmp_path / "r.db"), "--id", "1", "--ip", "10.0.0.1",
                            *files, "--orientations", angles])
    err = capsys.readouterr().err
    assert code == 2 and "deg: expected each angle in [0, 360)" in err, err
