"""Image textures at a surface point: UsdUVTexture's reading of an image into a material's inputs.

`scene/texture_bindings.py` lays out what feeds which input; `KernelTextures` packs a scene's textures for the
kernel, with, per material, a bit mask of its textured inputs (0: none, which the kernel checks before anything
else).

Texture coordinates are interpolated with the hit's barycentrics. The mip level is chosen from the width of the
camera ray's cone at the hit (a quarter of the pixel's angle, see the kernel, times the path's length so far; a
bounce does not widen it, which reads a finer level than a ray differential would after a diffuse bounce: sharper,
never blurrier than Cycles, which filters no mip levels on the CPU), converted to st units by the triangle's
st-to-world scale. The footprint is isotropic, so a grazing view reads the
level of the footprint's short axis.

Normal maps (UsdPreviewSurface `normal`, tangent space, +Y up as in OpenGL and Blender): the tangent is each
triangle's direction of increasing s, its bitangent the direction of increasing t (with the sign of the uv map's
handedness), both orthogonalised against the interpolated shading normal, as MikkTSpace does per vertex; on a flat
or finely tessellated surface the two agree.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..scene.shading_program import PROGRAM_WIDTH, REGISTERS
from ..scene.texture_bindings import (BASE_COLOR, BINDING, CHANNELS, EMISSION, IMAGE, METALLIC, NO_IMAGE, NORMAL,
                                      OPACITY, OUTPUT, PRIMVAR, PROGRAM, PROGRAM_START, ROUGHNESS, SCALE, BIAS, ST,
                                      WRAP_S, WRAP_T)
from . import bump, program, texture
from .bsdfs import surface
from .corners import corner_value1, hit_st1
from .jit import leaf

# Columns of `texture_frames`: each triangle's tangent (unit, world space), the sign of its bitangent, and the
# scale from world lengths to st lengths on it.
TANGENT, HANDEDNESS, ST_PER_WORLD = 0, 3, 4
FRAME = 5
OTHER_BITS, PROGRAM_BITS = CHANNELS, 2 * CHANNELS  # see texture_masks
PROGRAMS = 1 + REGISTERS  # the first row of KernelTextures.row that holds a program


class KernelTextures(NamedTuple):
    """What the kernel reads of a scene's textures, as one argument; empty arrays (of the same types) when the
    scene has none, so that every scene calls the same compiled kernel."""

    corners: np.ndarray  # (T, 3, 2 or 5) float64 per triangle corner, or (0, 3, 2): see corners.py
    frames: np.ndarray  # (T, FRAME) float64, or (0, FRAME)
    masks: np.ndarray  # (M,) int64
    cutout: np.ndarray  # (M,) float64: opacityThreshold, 0 where a material is no cut-out
    bindings: np.ndarray  # (M, CHANNELS, BINDING) float64, or (0, CHANNELS, BINDING)
    texels: np.ndarray  # (N, 4) float32
    table: np.ndarray  # (I, 1 + 3 K) int64
    # (PROGRAMS + P, surface.ROW) float64, the kernel's scratch and more: row 0 the textured copy of a hit's
    # material, then the shading programs' REGISTERS, then the scene's P rows of shading programs (program.py) in
    # their first PROGRAM_WIDTH columns. Not a field of their own: one more array here slowed McUsd by 5 %.
    row: np.ndarray


def kernel_textures(scene, triangles: np.ndarray, material_count: int) -> KernelTextures:
    bindings = getattr(scene, "material_textures", None)
    texcoords = getattr(scene, "texcoords", None)
    texels, table = getattr(scene, "texture_texels", None), getattr(scene, "texture_table", None)
    threshold = getattr(scene, "opacity_threshold", None)
    cutout = np.zeros(material_count) if threshold is None else np.asarray(threshold, np.float64).copy()
    return KernelTextures(
        corners=kernel_corners(texcoords, getattr(scene, "corner_values", None)),
        frames=texture_frames(triangles, texcoords, edges=bindings is not None and bool(
            (bindings[:, NORMAL, IMAGE] == PROGRAM).any())),
        masks=texture_masks(bindings, material_count),
        cutout=cutout,
        bindings=np.ascontiguousarray(np.zeros((0, CHANNELS, BINDING)) if bindings is None else bindings,
                                      np.float64),
        texels=np.ascontiguousarray(np.zeros((0, 4)) if texels is None else texels, np.float32),
        table=np.ascontiguousarray(np.zeros((0, 4)) if table is None else table, np.int64),
        row=scratch_row(getattr(scene, "shading_programs", None)))


def scratch_row(programs: np.ndarray | None) -> np.ndarray:
    """`KernelTextures.row`: the scratch rows, then the scene's programs."""
    count = 0 if programs is None else len(programs)
    row = np.zeros((PROGRAMS + count, surface.ROW))
    if count:
        row[PROGRAMS:, :PROGRAM_WIDTH] = programs
    return row


def kernel_corners(texcoords: np.ndarray | None, corner_values: np.ndarray | None) -> np.ndarray:
    """`KernelTextures.corners`: each triangle corner's st, and the primvar's value where a UsdPrimvarReader reads
    one (a scene without pays no memory for it)."""
    if texcoords is None:
        texcoords = np.zeros((0 if corner_values is None else len(corner_values), 3, 2))
    if corner_values is None:
        return np.ascontiguousarray(texcoords, np.float64)
    return np.ascontiguousarray(np.concatenate([texcoords, corner_values], axis=2), np.float64)


def texture_masks(material_textures: np.ndarray | None, count: int) -> np.ndarray:
    """(M,) int64: bit c set where input c of the material is read from anything (an image, a primvar or a
    program), bit OTHER_BITS + c where not from an image, and bit PROGRAM_BITS + c where from a program."""
    masks = np.zeros(count, np.int64)
    if material_textures is not None:
        for channel in range(CHANNELS):
            image = material_textures[:, channel, IMAGE]
            masks |= (image != NO_IMAGE).astype(np.int64) << channel
            masks |= ((image == PRIMVAR) | (image == PROGRAM)).astype(np.int64) << (OTHER_BITS + channel)
            masks |= (image == PROGRAM).astype(np.int64) << (PROGRAM_BITS + channel)
    return masks


def texture_frames(triangles: np.ndarray, texcoords: np.ndarray | None, edges: bool = False) -> np.ndarray:
    """(T, FRAME) float64 per triangle: tangent, handedness and st-per-world scale (see the module docstring),
    then, with `edges` (a scene with a Bump), its two edges (bump.EDGE1, EDGE2); (0, FRAME) without texture
    coordinates."""
    if texcoords is None:
        return np.zeros((0, FRAME))
    p = triangles.astype(np.float64)
    st = texcoords.astype(np.float64)
    dp1, dp2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = st[:, 1] - st[:, 0], st[:, 2] - st[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    safe = np.where(np.abs(det) > 1e-20, det, 1.0)
    tangent = (dp1 * d2[:, 1:2] - dp2 * d1[:, 1:2]) / safe[:, None]
    bitangent = (dp2 * d1[:, 0:1] - dp1 * d2[:, 0:1]) / safe[:, None]
    normal = np.cross(dp1, dp2)
    world_area = np.linalg.norm(normal, axis=1)
    length = np.linalg.norm(tangent, axis=1)
    # A triangle whose st are degenerate gets any tangent in its plane.
    fallback = dp1 / np.maximum(np.linalg.norm(dp1, axis=1), 1e-30)[:, None]
    usable = (np.abs(det) > 1e-20) & (length > 0)
    tangent = np.where(usable[:, None], tangent / np.where(length > 0, length, 1.0)[:, None], fallback)
    handedness = np.where(np.einsum("ij,ij->i", np.cross(normal, tangent), bitangent) < 0.0, -1.0, 1.0)
    st_per_world = np.sqrt(np.abs(det) / np.maximum(world_area, 1e-30))
    columns = [tangent, handedness[:, None], st_per_world[:, None]] + ([dp1, dp2] if edges else [])
    return np.ascontiguousarray(np.concatenate(columns, axis=1))


@leaf
def value1(textures, m, channel, s, t, footprint):
    """Input `channel` of material m from its texture at the mesh's (s, t): (r, g, b) of the chosen output,
    scaled and biased; a single-channel output in all three. `textures`: the scene's KernelTextures."""
    b = textures.bindings[m, channel]
    u = b[ST] * s + b[ST + 1] * t + b[ST + 2]
    v = b[ST + 3] * s + b[ST + 4] * t + b[ST + 5]
    # The st map scales the footprint by its larger axis.
    stretch = max(np.sqrt(b[ST] * b[ST] + b[ST + 3] * b[ST + 3]),
                  np.sqrt(b[ST + 1] * b[ST + 1] + b[ST + 4] * b[ST + 4]))
    r, g, bl, a = texture.lookup1(textures.texels, textures.table, np.int64(b[IMAGE]), u, v, footprint * stretch,
                                  np.int64(b[WRAP_S]), np.int64(b[WRAP_T]))
    output = b[OUTPUT]
    if output == 0:
        return (r * b[SCALE] + b[BIAS], g * b[SCALE + 1] + b[BIAS + 1], bl * b[SCALE + 2] + b[BIAS + 2])
    x = r
    k = 0
    if output == 2:
        x, k = g, 1
    elif output == 3:
        x, k = bl, 2
    elif output == 4:
        x, k = a, 3
    x = x * b[SCALE + k] + b[BIAS + k]
    return x, x, x


@leaf
def set_input1(textures, m, channel, r, g, b):
    """textures.row[0]'s input `channel` (base colour, roughness, metallic or opacity) as (r, g, b) read there."""
    row = textures.row
    r, g, b = min(max(r, 0.0), 1.0), min(max(g, 0.0), 1.0), min(max(b, 0.0), 1.0)
    if channel == BASE_COLOR:
        row[0, surface.BASE], row[0, surface.BASE + 1], row[0, surface.BASE + 2] = r, g, b
    elif channel == ROUGHNESS:
        row[0, surface.ROUGHNESS] = r
    elif channel == METALLIC:
        row[0, surface.METALLIC] = r
    elif textures.cutout[m] <= 0.0:
        row[0, surface.GLASS] = 1.0 - r


@leaf(inline=False)  # off the path of image textures: inside their loop, its branch slowed McUsd by 6 %
def other_inputs1(textures, m, prim, bu, bv, s, t, footprint):
    """The inputs of material m read from the mesh's primvar or computed by a program (OTHER_BITS of its mask), set
    in textures.row[0]."""
    mask = textures.masks[m]
    for channel in range(OPACITY + 1):
        if mask & (1 << (OTHER_BITS + channel)):
            r, g, b = input_value1(textures, m, channel, prim, bu, bv, s, t, footprint)
            set_input1(textures, m, channel, r, g, b)


@leaf
def input_value1(textures, m, channel, prim, bu, bv, s, t, footprint):
    """Input `channel` of material m where it is not read from an image: its program's result, or the primvar."""
    if textures.masks[m] & (1 << (PROGRAM_BITS + channel)):
        return program.run(textures, textures.bindings[m, channel, PROGRAM_START], prim, bu, bv, s, t, footprint)
    return corner_value1(textures.corners, prim, bu, bv)


@leaf
def textured_row1(materials, m, textures, prim, bu, bv, s, t, footprint):
    """Fill textures.row[0] with material m as its textures and primvars make it at the hit: its base colour,
    roughness and metallic, and, for a glass (no cut-out threshold), its transmission from opacity. The caller then
    shades with (textures.row, 0)."""
    mask = textures.masks[m]
    row = textures.row
    for c in range(surface.ROW):
        row[0, c] = materials[m, c]
    for channel in range(OPACITY + 1):  # one lookup site, not one per input: a smaller, faster kernel
        if channel == EMISSION or not mask & (1 << channel) or mask & (1 << (OTHER_BITS + channel)):
            continue
        r, g, b = value1(textures, m, channel, s, t, footprint)
        set_input1(textures, m, channel, r, g, b)
    if mask >> OTHER_BITS:
        other_inputs1(textures, m, prim, bu, bv, s, t, footprint)
    surface.derive1(row, 0)


@leaf(inline=False)
def emission1(textures, m, prim, bu, bv, footprint):
    s, t = hit_st1(textures.corners, prim, bu, bv)
    r, g, b = value1(textures, m, EMISSION, s, t, footprint)
    return max(r, 0.0), max(g, 0.0), max(b, 0.0)


@leaf(inline=False)
def opacity1(textures, m, prim, bu, bv, footprint):
    s, t = hit_st1(textures.corners, prim, bu, bv)
    if textures.masks[m] & (1 << (OTHER_BITS + OPACITY)):
        return input_value1(textures, m, OPACITY, prim, bu, bv, s, t, footprint)[0]
    return value1(textures, m, OPACITY, s, t, footprint)[0]


@leaf
def normal_mapped1(textures, m, prim, bu, bv, s, t, footprint, nx, ny, nz):
    """The shading normal (nx, ny, nz) bent by the material's tangent-space normal map at the hit."""
    frames = textures.frames
    mx, my, mz = value1(textures, m, NORMAL, s, t, footprint)
    tx, ty, tz = frames[prim, TANGENT], frames[prim, TANGENT + 1], frames[prim, TANGENT + 2]
    along = tx * nx + ty * ny + tz * nz
    tx, ty, tz = tx - along * nx, ty - along * ny, tz - along * nz
    length = np.sqrt(tx * tx + ty * ty + tz * tz)
    if length <= 1e-12:
        return nx, ny, nz
    tx, ty, tz = tx / length, ty / length, tz / length
    sign = frames[prim, HANDEDNESS]
    bx, by, bz = sign * (ny * tz - nz * ty), sign * (nz * tx - nx * tz), sign * (nx * ty - ny * tx)
    px = mx * tx + my * bx + mz * nx
    py = mx * ty + my * by + mz * ny
    pz = mx * tz + my * bz + mz * nz
    length = np.sqrt(px * px + py * py + pz * pz)
    if not length > 1e-12:
        return nx, ny, nz
    return px / length, py / length, pz / length


@leaf
def shade_textured1(materials, m, textures, prim, bu, bv, reach, nx, ny, nz):
    """Material m as its textures make it at the hit (in textures.row[0]) and the shading normal (nx, ny, nz) bent
    by its normal map or bump, if it has one; `reach` is the ray's footprint in world units. Not inlined: scenes
    without textures keep a small kernel loop."""
    footprint = reach * textures.frames[prim, ST_PER_WORLD]
    s, t = hit_st1(textures.corners, prim, bu, bv)
    textured_row1(materials, m, textures, prim, bu, bv, s, t, footprint)
    if textures.masks[m] & (1 << NORMAL):
        if textures.masks[m] & (1 << (PROGRAM_BITS + NORMAL)):
            return bump.bump1(textures, m, prim, bu, bv, reach, footprint, nx, ny, nz)
        return normal_mapped1(textures, m, prim, bu, bv, s, t, footprint, nx, ny, nz)
    return nx, ny, nz
