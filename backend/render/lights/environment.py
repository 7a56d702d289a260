"""An environment light from a lat-long (equirectangular) HDR image, importance-sampled texel by texel.

A UsdLux DomeLight with a `texture:file`, or a Blender world with an Environment Texture, is an image of the whole
sky. Sampling the sphere uniformly, as the constant `dome` does, spends nearly every shadow ray away from the sun
of such an image, where almost all its light is. Here the image is a piecewise-constant density over its texels:
each texel is chosen in proportion to its luminance times its solid angle, so a texel's share of the samples is its
share of the light, and radiance over density stays near constant.

Image coordinates. `image[row, column]` has row 0 at the top of the picture (the file's first scanline, as image
readers return it). (u, v) ∈ [0, 1]² is u = column / width from the left edge and v = row / height from the top
edge. In both conventions below v = θ / π, θ the angle from the map's up pole, so a row is a band of latitude and
the solid angle is dω = sin θ dθ dφ = 2π² sin θ du dv. A texel of probability p therefore has the solid-angle
density p · width · height / (2π² sin θ).

The two conventions map a direction in the map's own frame to (u, v) and back:

`USD_LATLONG`: UsdLuxDomeLight with `texture:format` "latlong". The DomeLight schema (PixarAnimationStudios/OpenUSD,
pxr/usd/usdLux/schema.usda; also the DomeLight page of openusd.org's schema guide) adopts the OpenEXR lat-long map:
longitude runs from +π at the image's left edge to −π at its right edge, latitude from +π/2 at the top to −π/2 at
the bottom; latitude ±π/2 is ±Y; latitude 0, longitude 0 is +Z; latitude 0, longitude π/2 is +X. So the image centre
looks along +Z, the top row is +Y, u = ¼ is +X and u = ¾ is −X: u = ½ − atan2(x, z) / 2π, v = acos(y) / π.
(OpenEXR puts the centres of the outermost pixels on the poles and the seam; here, as in a renderer that filters
the map as a texture, the image's edges are there instead, half a texel further out.)

`CYCLES_EQUIRECTANGULAR`: Blender's World > Environment Texture, equirectangular projection. Cycles'
`direction_to_equirectangular` (blender/blender, intern/cycles/kernel/camera/projection.h) gives
u = ½ − atan2(y, x) / 2π and, measured up from the image's bottom edge, 1 − acos(z) / π: Cycles stores images bottom
row first (intern/cycles/scene/image_oiio.cpp reads scanlines with a negative stride). So Z is up, the image centre
looks along +X and u = ¼ along +Y: u = ½ − atan2(y, x) / 2π, v = acos(z) / π here. Cycles' frame is USD's with its
axes relabelled in a cycle: Cycles' X, Y, Z are USD's Z, X, Y.

Radiance is looked up per texel, not interpolated bilinearly: then radiance and density come from the same texel,
positive together, so light sampling never misses light that BSDF sampling finds (a bilinear lookup would leak a
sun's radiance into dark neighbours of zero probability, a bias), and radiance / density is bounded.

Power, for choosing among lights: π r² ∫ luminance dω, the flux from every direction through the scene's
cross-section of radius r, which for a constant colour is `dome`'s 4π² r² luminance.

The kernel's functions take one flat float64 `table` (see `EnvironmentMap` for its layout).
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from ..sampling import luminance

USD_LATLONG, CYCLES_EQUIRECTANGULAR = 0, 1
# The table's header; WORLD_FROM_MAP is a 3×3 rotation, row-major, taking map-frame directions to world ones.
HEIGHT, WIDTH, CONVENTION, WORLD_FROM_MAP, HEADER = 0, 1, 2, 3, 12
TWO_PI_SQUARED = 2.0 * np.pi ** 2
# The largest float below 1: a position within a texel stays inside it.
BELOW_ONE = 1.0 - 2.0 ** -53


# --- the two conventions -----------------------------------------------------------------------------------------
@leaf
def usd_direction_to_uv(x, y, z):
    length = np.sqrt(x * x + y * y + z * z)
    return 0.5 - np.arctan2(x, z) / (2.0 * np.pi), np.arccos(min(max(y / length, -1.0), 1.0)) / np.pi


@leaf
def usd_uv_to_direction(u, v):
    longitude, theta = np.pi * (1.0 - 2.0 * u), np.pi * v
    sin_theta = np.sin(theta)
    return sin_theta * np.sin(longitude), np.cos(theta), sin_theta * np.cos(longitude)


# Cycles' frame is USD's with the axes cycled: its (x, y, z) are USD's (z, x, y).
@leaf
def cycles_direction_to_uv(x, y, z):
    return usd_direction_to_uv(y, z, x)


@leaf
def cycles_uv_to_direction(u, v):
    x, y, z = usd_uv_to_direction(u, v)
    return z, x, y


@leaf(inline=False)
def direction_to_uv1(convention, x, y, z):
    if convention == CYCLES_EQUIRECTANGULAR:
        return cycles_direction_to_uv(x, y, z)
    return usd_direction_to_uv(x, y, z)


@leaf(inline=False)
def uv_to_direction1(convention, u, v):
    if convention == CYCLES_EQUIRECTANGULAR:
        return cycles_uv_to_direction(u, v)
    return usd_uv_to_direction(u, v)


# --- the table ---------------------------------------------------------------------------------------------------
@leaf(inline=False)
def section_offsets(height, width):
    """Where the conditional CDFs, the texel probabilities and the radiance start (the marginal CDF is at HEADER),
    and the table's length."""
    conditional = HEADER + height + 1
    texel_pmf = conditional + height * (width + 1)
    radiance = texel_pmf + height * width
    return conditional, texel_pmf, radiance, radiance + 3 * height * width


def _cdf_rows(weight: np.ndarray) -> np.ndarray:
    """Each row's CDF with a leading 0. Dividing by the row's own running total makes its last entry, and every
    entry after its last positive weight, exactly 1, so that a number below 1 never lands on a weightless bin."""
    running = np.concatenate([np.zeros((len(weight), 1)), np.cumsum(weight, axis=1)], axis=1)
    total = running[:, -1:]
    even = np.broadcast_to(np.linspace(0.0, 1.0, weight.shape[1] + 1), running.shape)
    return np.divide(running, total, out=even.copy(), where=total > 0)


class EnvironmentMap:
    """A lat-long image prepared for sampling, with its convention and its rotation into the world.

    `table` (float64), for the kernel, with H = height and W = width:
        [HEIGHT] H, [WIDTH] W, [CONVENTION] USD_LATLONG or CYCLES_EQUIRECTANGULAR,
        [WORLD_FROM_MAP : +9] the rotation, row-major,
        [HEADER : +H+1] the marginal CDF over rows (0 first, 1 last),
        [conditional : +H·(W+1)] per row, the CDF over its columns (0 first, 1 last),
        [texel_pmf : +H·W] each texel's probability, row-major,
        [radiance : +3·H·W] each texel's linear RGB, row-major,
    where `section_offsets(H, W)` gives the offsets. A map with no light at all is sampled in proportion to solid
    angle, so that its density stays finite, and has power 0.
    """

    def __init__(self, image: np.ndarray, world_from_map: np.ndarray | None = None, convention: int = USD_LATLONG):
        image = np.asarray(image, dtype=np.float64)
        rotation = np.eye(3) if world_from_map is None else np.asarray(world_from_map, dtype=np.float64)
        if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
            raise ValueError(f"an environment map is an (H, W, 3) RGB image, not {image.shape}")
        if not np.isfinite(image).all():
            raise ValueError("an environment map's texels must be finite")
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise ValueError("world_from_map must be a 3×3 orthonormal matrix")
        if convention not in (USD_LATLONG, CYCLES_EQUIRECTANGULAR):
            raise ValueError(f"unknown lat-long convention {convention}")
        self.height, self.width = image.shape[:2]
        # Light is never negative; a negative texel (from a filtered or differenced HDRI) would be seen by BSDF
        # rays but never chosen by light sampling.
        radiance = np.maximum(image, 0.0)
        theta_edges = np.pi * np.arange(self.height + 1) / self.height
        self.row_solid_angle = (2.0 * np.pi / self.width) * (np.cos(theta_edges[:-1]) - np.cos(theta_edges[1:]))
        weight = luminance(radiance) * self.row_solid_angle[:, None]
        self.luminance_integral = float(weight.sum())
        if self.luminance_integral <= 0.0:
            weight = np.broadcast_to(self.row_solid_angle[:, None], (self.height, self.width))
        self.texel_pmf = weight / weight.sum()

        conditional, texel_pmf, radiance_at, length = section_offsets.py_func(self.height, self.width)  # no compile
        table = np.zeros(length)
        table[HEIGHT], table[WIDTH], table[CONVENTION] = self.height, self.width, convention
        table[WORLD_FROM_MAP:HEADER] = rotation.ravel()
        table[HEADER:conditional] = _cdf_rows(weight.sum(axis=1)[None, :])[0]
        table[conditional:texel_pmf] = _cdf_rows(weight).ravel()
        table[texel_pmf:radiance_at] = self.texel_pmf.ravel()
        table[radiance_at:] = radiance.ravel()
        self.table = table

    def power(self, scene_radius: float) -> float:
        return np.pi * scene_radius ** 2 * self.luminance_integral

    # The array forms, for tests: loops over the kernel's own functions.
    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Directions (N, 3), their radiance (N, 3) and solid-angle density (N,) from (N, 2) uniform numbers."""
        out = _sample_all(self.table, np.ascontiguousarray(u, np.float64))
        return out[:, 0:3], out[:, 3:6], out[:, 6]

    def pdf(self, directions: np.ndarray) -> np.ndarray:
        return _pdf_all(self.table, np.ascontiguousarray(directions, np.float64))

    def radiance(self, directions: np.ndarray) -> np.ndarray:
        return _radiance_all(self.table, np.ascontiguousarray(directions, np.float64))


# --- the kernel's functions --------------------------------------------------------------------------------------
@leaf
def _rotate(table, x, y, z, row, column):
    """The stored world_from_map (row-major) times (x, y, z); with row and column strides swapped, its transpose
    (its inverse: the map from the world)."""
    r = WORLD_FROM_MAP
    return (table[r] * x + table[r + column] * y + table[r + 2 * column] * z,
            table[r + row] * x + table[r + row + column] * y + table[r + row + 2 * column] * z,
            table[r + 2 * row] * x + table[r + 2 * row + column] * y + table[r + 2 * row + 2 * column] * z)


@leaf
def _to_map(table, x, y, z):
    return _rotate(table, x, y, z, 1, 3)


@leaf
def _to_world(table, x, y, z):
    return _rotate(table, x, y, z, 3, 1)


@leaf
def _bin(table, start, count, u):
    """The bin of a CDF (count + 1 entries from `start`, 0 first) that u falls in, and u's place within it."""
    index = min(max(np.searchsorted(table[start:start + count + 1], u, side="right") - 1, 0), count - 1)
    low, high = table[start + index], table[start + index + 1]
    within = (u - low) / (high - low) if high > low else 0.5
    return index, min(max(within, 0.0), BELOW_ONE)


@leaf
def _density(table, texel_pmf, texel, height, width, v):
    sin_theta = np.sin(np.pi * v)
    if sin_theta <= 0.0:  # the poles themselves: a set of no solid angle
        return 0.0
    return table[texel_pmf + texel] * (width * height) / (TWO_PI_SQUARED * sin_theta)


@leaf
def _texel_of(table, x, y, z):
    """The texel a world direction sees, and its v."""
    height, width = int(table[HEIGHT]), int(table[WIDTH])
    mx, my, mz = _to_map(table, x, y, z)
    u, v = direction_to_uv1(int(table[CONVENTION]), mx, my, mz)
    column, row = min(int(u * width), width - 1), min(int(v * height), height - 1)
    return row * width + column, v


@leaf(inline=False)
def sample_direction1(table, u1, u2):
    """u1 chooses the row and where in it, u2 the column and where in it: world direction, radiance, density."""
    height, width = int(table[HEIGHT]), int(table[WIDTH])
    conditional, texel_pmf, radiance, _ = section_offsets(height, width)
    row, v_within = _bin(table, HEADER, height, u1)
    column, u_within = _bin(table, conditional + row * (width + 1), width, u2)
    u, v = (column + u_within) / width, (row + v_within) / height
    mx, my, mz = uv_to_direction1(int(table[CONVENTION]), u, v)
    x, y, z = _to_world(table, mx, my, mz)
    texel = row * width + column
    at = radiance + 3 * texel
    return x, y, z, table[at], table[at + 1], table[at + 2], _density(table, texel_pmf, texel, height, width, v)


@leaf(inline=False)
def pdf_direction1(table, x, y, z):
    """The solid-angle density with which `sample_direction1` returns the world direction (x, y, z)."""
    height, width = int(table[HEIGHT]), int(table[WIDTH])
    _, texel_pmf, _, _ = section_offsets(height, width)
    texel, v = _texel_of(table, x, y, z)
    return _density(table, texel_pmf, texel, height, width, v)


@leaf(inline=False)
def radiance1(table, x, y, z):
    """The radiance arriving from the world direction (x, y, z): that of the texel it sees."""
    _, _, radiance, _ = section_offsets(int(table[HEIGHT]), int(table[WIDTH]))
    texel, _ = _texel_of(table, x, y, z)
    at = radiance + 3 * texel
    return table[at], table[at + 1], table[at + 2]


# --- array forms -------------------------------------------------------------------------------------------------
@njit
def _sample_all(table, u):
    out = np.empty((len(u), 7))
    for k in range(len(u)):
        (out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4], out[k, 5],
         out[k, 6]) = sample_direction1(table, u[k, 0], u[k, 1])
    return out


@njit
def _pdf_all(table, d):
    return np.array([pdf_direction1(table, d[k, 0], d[k, 1], d[k, 2]) for k in range(len(d))])


@njit
def _radiance_all(table, d):
    out = np.empty((len(d), 3))
    for k in range(len(d)):
        out[k, 0], out[k, 1], out[k, 2] = radiance1(table, d[k, 0], d[k, 1], d[k, 2])
    return out


@njit
def _directions_to_uv_all(convention, d):
    out = np.empty((len(d), 2))
    for k in range(len(d)):
        out[k, 0], out[k, 1] = direction_to_uv1(convention, d[k, 0], d[k, 1], d[k, 2])
    return out


@njit
def _uv_to_directions_all(convention, uv):
    out = np.empty((len(uv), 3))
    for k in range(len(uv)):
        out[k, 0], out[k, 1], out[k, 2] = uv_to_direction1(convention, uv[k, 0], uv[k, 1])
    return out


def directions_to_uv(convention: int, directions: np.ndarray) -> np.ndarray:
    """(N, 3) directions in the map's frame to (N, 2) image coordinates (u, v) of `convention`."""
    return _directions_to_uv_all(convention, np.ascontiguousarray(directions, np.float64))


def uv_to_directions(convention: int, uv: np.ndarray) -> np.ndarray:
    """(N, 2) image coordinates (u, v) to (N, 3) unit directions in the map's frame under `convention`."""
    return _uv_to_directions_all(convention, np.ascontiguousarray(uv, np.float64))
