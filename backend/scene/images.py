"""Image textures: files read with OpenImageIO into linear float RGBA, mip-mapped, and packed for the kernels.

Conventions a caller relies on (UsdUVTexture's, from the UsdPreviewSurface specification, "Texture Reader"):

* An image is (H, W, 4) float32, row 0 the top row of the file as viewed on a monitor. 8- and 16-bit integer
  channels are scaled to [0, 1]; float channels keep their values. One channel is grey: r = g = b, a = 1; two are
  grey and alpha; three are RGB with a = 1; of more, the first four are RGBA.
* Alpha is read as the file stores it, not multiplied into the colour: an RGBA texture's rgb and a are independent
  outputs (a diffuse colour and an opacity), and the sRGB curve is defined on unassociated values.
* `colour_space` is `sourceColorSpace`: "sRGB" decodes the sRGB transfer function on RGB (never on alpha), "raw"
  keeps the values, and "auto" is sRGB for an 8-bit image of 3 or 4 channels and raw for anything else (16-bit,
  float, grey), the specification's rule for a file without colour metadata. The file's own metadata is not
  consulted: OpenImageIO reports a colour space for every PNG and JPEG whether or not the file names one, so it
  would say sRGB for a 16-bit normal map too.
* A mip level halves each axis, rounding down, to 1 x 1; each texel is the box average of the area of the level
  above that it covers, fractional texels included, so odd sizes are handled and every level keeps the mean.

`ImageTable` holds a scene's images once each. An image is named by a content digest, the sha256 of the file's
bytes and the colour space it is decoded in, so that the same file under two paths (or on two hosts) is one entry,
while one file read as sRGB and as raw is two. `pack` lays every level of every image into two arrays, the form a
numba kernel takes (see `render/texture.py`):

* `texels`: (T, 4) float32, every level of every image, each level row-major from its top row;
* `table`: (N, 1 + 3 K) int64, one row per image: its level count, then (offset into `texels`, width, height) for
  each of its levels, finest first, K being the most levels any image has (unused entries are 0).
"""
from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

COLOUR_SPACES = ("auto", "sRGB", "raw")


class ImageError(ValueError):
    """An image texture that cannot be opened or decoded; the message names the file and the material using it."""


def _error(path, used_by: str, reason: str) -> ImageError:
    user = f" (used by {used_by})" if used_by else ""
    return ImageError(f"{path}{user}: cannot be read as an image: {reason.strip() or 'unknown error'}")


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse (IEC 61966-2-1), encoded values to linear ones."""
    x = np.asarray(encoded, dtype=np.float64)
    return np.where(x <= 0.04045, x / 12.92, np.power((np.maximum(x, 0.04045) + 0.055) / 1.055, 2.4))


@contextlib.contextmanager
def _opened(path, used_by: str):
    config = oiio.ImageSpec()
    # Without this OpenImageIO multiplies the colour of a file that stores unassociated alpha (PNG) by alpha.
    config.attribute("oiio:UnassociatedAlpha", 1)
    source = oiio.ImageInput.open(str(path), config)
    if source is None:
        raise _error(path, used_by, oiio.geterror())
    try:
        yield source
    finally:
        source.close()


def _resolve(spec: oiio.ImageSpec, colour_space: str) -> str:
    if colour_space not in COLOUR_SPACES:
        raise ValueError(f"colour space {colour_space!r} is none of {', '.join(COLOUR_SPACES)}")
    if colour_space != "auto":
        return colour_space
    return "sRGB" if spec.format.basetype == oiio.UINT8 and spec.nchannels in (3, 4) else "raw"


def _decode(source: oiio.ImageInput, path, colour_space: str, used_by: str) -> np.ndarray:
    pixels = source.read_image(format="float")
    # A truncated JPEG still yields pixels (grey below the break) but leaves an error behind.
    if pixels is None or source.has_error:
        raise _error(path, used_by, source.geterror())
    height, width = source.spec().height, source.spec().width
    pixels = np.asarray(pixels, dtype=np.float32).reshape(height, width, -1)
    channels = pixels.shape[2]
    image = np.ones((height, width, 4), np.float32)
    if channels <= 2:
        image[..., :3] = pixels[..., :1]
        if channels == 2:
            image[..., 3] = pixels[..., 1]
    else:
        image[..., :min(channels, 4)] = pixels[..., :4]
    if colour_space == "sRGB":
        image[..., :3] = srgb_decode(image[..., :3])
    return image


def read_image(path: str | Path, colour_space: str = "auto", used_by: str = "") -> np.ndarray:
    """An image file as (H, W, 4) float32 linear RGBA; raises `ImageError` naming the file and `used_by` (the
    material, say) when it cannot be opened or decoded."""
    with _opened(path, used_by) as source:
        return _decode(source, path, _resolve(source.spec(), colour_space), used_by)


def _shrink_axis(image: np.ndarray, axis: int, size: int) -> np.ndarray:
    """Box-average `image` along `axis` into `size` equal intervals: with the running sum S of the texels, the
    average over [a, b) is (S(b) − S(a)) / (b − a), S being linear within a texel."""
    n = image.shape[axis]
    values = np.moveaxis(image, axis, 0).astype(np.float64)
    running = np.concatenate([np.zeros_like(values[:1]), np.cumsum(values, axis=0)])
    edges = np.arange(size + 1) * (n / size)
    whole = np.minimum(edges.astype(np.int64), n - 1)
    fraction = (edges - whole).reshape(-1, *([1] * (values.ndim - 1)))
    at_edges = running[whole] + fraction * values[whole]
    averages = (at_edges[1:] - at_edges[:-1]) / (n / size)
    return np.moveaxis(averages, 0, axis)


def mip_pyramid(image: np.ndarray) -> list[np.ndarray]:
    """The image and its box-filtered reductions, each axis halved (rounding down) per level, down to 1 x 1."""
    levels = [np.asarray(image, dtype=np.float32)]
    while levels[-1].shape[:2] != (1, 1):
        height, width = levels[-1].shape[:2]
        finer = _shrink_axis(levels[-1], 0, max(1, height // 2))
        levels.append(_shrink_axis(finer, 1, max(1, width // 2)).astype(np.float32))
    return levels


class ImageTable:
    """A scene's image textures, each stored once by content digest, with their mip pyramids."""

    def __init__(self):
        self._digests: list[str] = []
        self._pyramids: list[list[np.ndarray]] = []
        self._index: dict[str, int] = {}

    def __len__(self) -> int:
        return len(self._digests)

    def add(self, path: str | Path, colour_space: str = "auto", used_by: str = "") -> int:
        """The index of the image in `path` decoded in `colour_space`, read now unless the same content is already
        here; raises `ImageError` naming the file and `used_by` when it cannot be read."""
        try:
            content = Path(path).read_bytes()
        except OSError as exc:
            raise _error(path, used_by, exc.strerror or str(exc)) from exc
        with _opened(path, used_by) as source:
            resolved = _resolve(source.spec(), colour_space)
            digest = hashlib.sha256(content + b"\0" + resolved.encode()).hexdigest()
            return self._held(digest, lambda: _decode(source, path, resolved, used_by))

    def add_colour(self, rgba) -> int:
        """The index of a 1 x 1 image of one linear RGBA colour (what stands in for an image that cannot be read)."""
        texel = np.asarray(rgba, np.float32).reshape(1, 1, 4)
        return self._held(hashlib.sha256(b"colour\0" + texel.tobytes()).hexdigest(), lambda: texel)

    def _held(self, digest: str, image) -> int:
        """The index of the image named `digest`, `image()` decoded and mip-mapped only when it is new."""
        if digest not in self._index:
            self._pyramids.append(mip_pyramid(image()))
            self._index[digest] = len(self._digests)
            self._digests.append(digest)
        return self._index[digest]

    def digest(self, index: int) -> str:
        return self._digests[index]

    def pyramid(self, index: int) -> list[np.ndarray]:
        return self._pyramids[index]

    def pack(self) -> tuple[np.ndarray, np.ndarray]:
        """(texels, table) as the module docstring lays them out."""
        most_levels = max((len(p) for p in self._pyramids), default=0)
        table = np.zeros((len(self._pyramids), 1 + 3 * most_levels), np.int64)
        chunks, offset = [], 0
        for row, pyramid in enumerate(self._pyramids):
            table[row, 0] = len(pyramid)
            for level, texels in enumerate(pyramid):
                height, width = texels.shape[:2]
                table[row, 1 + 3 * level:4 + 3 * level] = offset, width, height
                chunks.append(texels.reshape(-1, 4))
                offset += width * height
        texels = np.concatenate(chunks) if chunks else np.zeros((0, 4), np.float32)
        return np.ascontiguousarray(texels, dtype=np.float32), table
