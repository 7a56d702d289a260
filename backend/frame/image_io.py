"""Images on disk: OpenEXR float32 RGB(A) with metadata (the renderer's output), and an 8-bit sRGB PNG preview.

The PNG writer is zlib and struct only: a preview needs nothing a dependency would add.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import OpenEXR

# Header attributes every EXR has; the rest are the writer's metadata.
_STANDARD_ATTRIBUTES = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder", "pixelAspectRatio",
                        "screenWindowCenter", "screenWindowWidth", "type"}


def write_exr(path: str | Path, rgb: np.ndarray, metadata: dict[str, int | float | str] | None = None,
              layers: dict[str, tuple[str, np.ndarray]] | None = None, alpha: np.ndarray | None = None) -> None:
    """Write an (H, W, 3) image as float32 R, G, B channels (ZIP compression), with `metadata` as header
    attributes (int, float or str values). `layers` adds channel layers: {"normal": ("XYZ", array)} writes an
    (H, W, 3) array as channels normal.X, normal.Y, normal.Z. `alpha` (H, W) adds an A channel; the colour is
    then premultiplied by it, as OpenEXR's convention (and a transparent film's render) has it."""
    rgb = _as_rgb(rgb)
    if alpha is None:
        channels = {"RGB": np.ascontiguousarray(rgb, np.float32)}
    elif np.shape(alpha) != rgb.shape[:2]:
        raise ValueError(f"alpha must be the image's size {rgb.shape[:2]}, not {np.shape(alpha)}")
    else:
        channels = {"RGBA": np.ascontiguousarray(np.dstack([rgb, alpha]), np.float32)}
    for layer, (names, values) in (layers or {}).items():
        values = _as_rgb(values)
        if values.shape != rgb.shape or len(names) != 3:
            raise ValueError(f"layer {layer!r} must be three channels the image's size {rgb.shape[:2]}")
        channels.update({f"{layer}.{c}": np.ascontiguousarray(values[..., i], np.float32)
                         for i, c in enumerate(names)})
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (metadata or {}).items():
        if key in _STANDARD_ATTRIBUTES:
            raise ValueError(f"metadata key {key!r} is a standard EXR attribute")
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise TypeError(f"EXR metadata {key!r} must be int, float or str, not {type(value).__name__}")
        header[key] = value
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(path))


def read_exr(path: str | Path) -> tuple[np.ndarray, dict]:
    """An EXR's RGB as (H, W, 3) float32 and its non-standard header attributes. Raises ValueError naming the
    file when it is not a readable EXR with R, G and B channels."""
    path = Path(path)
    try:
        with OpenEXR.File(str(path)) as exr:
            header = dict(exr.header())  # the File clears its own dict when it closes
            channels = exr.channels()
            if "RGB" in channels or "RGBA" in channels:
                rgb = channels["RGB" if "RGB" in channels else "RGBA"].pixels
            elif all(c in channels for c in "RGB"):
                rgb = np.stack([channels[c].pixels for c in "RGB"], axis=-1)
            else:
                raise ValueError(f"{path}: no R, G, B channels (it has {', '.join(sorted(channels))})")
    except RuntimeError as err:
        raise ValueError(f"{path}: not a readable OpenEXR file: {err}") from None
    metadata = {k: v for k, v in header.items() if k not in _STANDARD_ATTRIBUTES}
    return np.asarray(rgb, np.float32)[..., :3], metadata


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear values to 8-bit sRGB, clamped to [0, 1]; NaN becomes 0."""
    x = np.clip(np.nan_to_num(linear.astype(np.float64), nan=0.0), 0.0, 1.0)
    encoded = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.round(encoded * 255.0).astype(np.uint8)


def write_png(path: str | Path, rgb: np.ndarray, alpha: np.ndarray | None = None) -> None:
    """Write an (H, W, 3) linear image as an 8-bit sRGB PNG; with `alpha` (H, W), the image premultiplied by it,
    as RGBA with straight alpha, as PNG stores it (where alpha is 0 the colour is 0)."""
    rgb = _as_rgb(rgb)
    if alpha is None:
        pixels = srgb_encode(rgb)
    else:
        a = np.clip(np.nan_to_num(np.asarray(alpha, np.float64)), 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            straight = np.where(a[..., None] > 0.0, rgb / a[..., None], 0.0)
        pixels = np.dstack([srgb_encode(straight), np.round(a * 255.0).astype(np.uint8)])
    height, width, depth = pixels.shape
    # Each scanline starts with its filter type; 0 (none) keeps the writer trivial and zlib does the rest.
    raw = np.concatenate([np.zeros((height, 1), np.uint8), pixels.reshape(height, width * depth)], axis=1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2 if depth == 3 else 6, 0, 0, 0)  # 8-bit RGB(A), no interlace
    srgb = struct.pack(">B", 0)  # sRGB chunk, perceptual intent: viewers need not guess the encoding
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"sRGB", srgb)
                           + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))


def _as_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError(f"an image is (H, W, 3), not {rgb.shape}")
    return rgb
