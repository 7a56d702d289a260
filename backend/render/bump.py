"""Blender's Bump node: the shading normal bent by the surface gradient of a height that a shading program computes
(program.py), by finite differences as Cycles takes them: the height at the hit and at two points a small step
along the triangle's edges, the gradient in the plane they span, and the normal tilted against it,

    N' = normalize(|det| N − distance · sign(det) · ((h_x − h) R_x + (h_y − h) R_y)),
    R_x = dP_y × N,  R_y = N × dP_x,

then blended with N by the strength (Cycles' svm_node_set_bump; for a small step it is N − distance · ∇h, whatever
the two directions). The step is a tenth of the pixel's width at the hit (Blender's default Filter Width, of its
ray differentials), and no less than a ten-thousandth of the triangle.
"""
from __future__ import annotations

import numpy as np

from ..scene.texture_bindings import NORMAL, PROGRAM_START, SCALE
from . import program
from .corners import hit_st1
from .jit import leaf

FILTER_WIDTH = 0.1
# The kernel's footprint is a quarter of the pixel's angle (shading.py): a pixel's width is four.
PIXEL_PER_FOOTPRINT = 4.0
# Columns of `KernelTextures.frames` after the texture frame's (shading.FRAME) in a scene with a bump: each
# triangle's edges p1 − p0 and p2 − p0, world space.
EDGE1, EDGE2 = 5, 8


@leaf
def _height(textures, start, prim, bu, bv, footprint):
    s, t = hit_st1(textures.corners, prim, bu, bv)
    return program.run(textures, start, prim, bu, bv, s, t, footprint)[0]


@leaf(inline=False)
def bump1(textures, m, prim, bu, bv, reach, footprint, nx, ny, nz):
    """The shading normal (nx, ny, nz) bent by material m's Bump at the hit; `reach` is the ray's footprint in world
    units, `footprint` in st units."""
    binding = textures.bindings[m, NORMAL]
    start = np.int64(binding[PROGRAM_START])
    strength, distance = binding[SCALE], binding[SCALE + 1]
    f = textures.frames
    ax, ay, az = f[prim, EDGE1], f[prim, EDGE1 + 1], f[prim, EDGE1 + 2]
    bx, by, bz = f[prim, EDGE2], f[prim, EDGE2 + 1], f[prim, EDGE2 + 2]
    length_a, length_b = np.sqrt(ax * ax + ay * ay + az * az), np.sqrt(bx * bx + by * by + bz * bz)
    if not (length_a > 0.0 and length_b > 0.0):
        return nx, ny, nz
    step = max(FILTER_WIDTH * PIXEL_PER_FOOTPRINT * reach, 1e-4 * max(length_a, length_b))
    du, dv = step / length_a, step / length_b
    h = _height(textures, start, prim, bu, bv, footprint)
    dh_x = _height(textures, start, prim, bu + du, bv, footprint) - h
    dh_y = _height(textures, start, prim, bu, bv + dv, footprint) - h
    px, py, pz = du * ax, du * ay, du * az  # dP_x
    qx, qy, qz = dv * bx, dv * by, dv * bz  # dP_y
    rxx, rxy, rxz = qy * nz - qz * ny, qz * nx - qx * nz, qx * ny - qy * nx  # R_x = dP_y × N
    ryx, ryy, ryz = ny * pz - nz * py, nz * px - nx * pz, nx * py - ny * px  # R_y = N × dP_x
    det = px * rxx + py * rxy + pz * rxz
    sign = 1.0 if det > 0.0 else (-1.0 if det < 0.0 else 0.0)
    gx, gy, gz = dh_x * rxx + dh_y * ryx, dh_x * rxy + dh_y * ryy, dh_x * rxz + dh_y * ryz
    ox = abs(det) * nx - distance * sign * gx
    oy = abs(det) * ny - distance * sign * gy
    oz = abs(det) * nz - distance * sign * gz
    length = np.sqrt(ox * ox + oy * oy + oz * oz)
    if not length > 0.0:
        return nx, ny, nz
    ox, oy, oz = strength * ox / length + (1.0 - strength) * nx, strength * oy / length + (1.0 - strength) * ny, \
        strength * oz / length + (1.0 - strength) * nz
    length = np.sqrt(ox * ox + oy * oy + oz * oz)
    if not length > 0.0:
        return nx, ny, nz
    return ox / length, oy / length, oz / length
