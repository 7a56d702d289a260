"""OpenEXR and PNG output."""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from troupe.backend.frame.image_io import read_exr, srgb_encode, write_exr, write_png

MITSUBA = Path(__file__).resolve().parents[2] / "shared" / "refs" / "cornell-mitsuba-16384spp.exr"


@pytest.mark.skipif(not MITSUBA.exists(), reason="the shared references are not on this machine")
def test_reads_the_mitsuba_reference():
    image, meta = read_exr(MITSUBA)
    assert image.shape == (256, 256, 3) and image.dtype == np.float32
    assert np.isfinite(image).all() and (image.mean(axis=(0, 1)) > 0).all()
    assert meta["generatedBy"].startswith("Mitsuba")


def test_exr_round_trip_keeps_every_bit_and_the_metadata(tmp_path):
    rng = np.random.default_rng(1)
    image = (rng.random((5, 7, 3)) * 10).astype(np.float32)
    write_exr(tmp_path / "a.exr", image, {"samples": 16, "renderSeconds": 1.25, "troupeVersion": "0.1.0"})
    back, meta = read_exr(tmp_path / "a.exr")
    assert np.array_equal(back, image)
    assert meta == {"samples": 16, "renderSeconds": 1.25, "troupeVersion": "0.1.0"}


def test_exr_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        write_exr(tmp_path / "a.exr", np.zeros((4, 4)))
    with pytest.raises(TypeError, match="metadata"):
        write_exr(tmp_path / "a.exr", np.zeros((4, 4, 3)), {"bad": [1, 2]})
    (tmp_path / "not.exr").write_bytes(b"hello")
    with pytest.raises(ValueError, match="not.exr"):
        read_exr(tmp_path / "not.exr")


def test_srgb_encoding():
    values = srgb_encode(np.array([0.0, 1.0, 2.0, -1.0, np.nan, 0.5, 0.002]))
    assert values.tolist() == [0, 255, 255, 0, 0, 188, 7]


def test_png_decodes_to_the_encoded_pixels(tmp_path):
    image = np.zeros((3, 4, 3), np.float32)
    image[1, 2] = [1.0, 0.5, 0.0]
    write_png(tmp_path / "a.png", image)
    data = (tmp_path / "a.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = {}, 8
    while at < len(data):
        length, kind = struct.unpack(">I4s", data[at:at + 8])
        body = data[at + 8:at + 8 + length]
        assert struct.unpack(">I", data[at + 8 + length:at + 12 + length])[0] == zlib.crc32(kind + body)
        chunks[kind] = body
        at += 12 + length
    assert struct.unpack(">IIBB", chunks[b"IHDR"][:10]) == (4, 3, 8, 2)
    rows = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), np.uint8).reshape(3, 1 + 12)
    assert (rows[:, 0] == 0).all()
    assert rows[1, 1 + 2 * 3:1 + 3 * 3].tolist() == [255, 188, 0] and rows[0, 1:].sum() == 0
