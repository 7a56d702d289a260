"""What a hit reads of its triangle's corners (`KernelTextures.corners`): the st, and a primvar's value,
interpolated with the hit's barycentrics."""
from __future__ import annotations

from .jit import leaf

# Columns of `KernelTextures.corners`: a corner's st, then, in a scene whose materials read a primvar, its value
# (r, g, b; a float primvar in all three). One array rather than two: the kernel passes KernelTextures whole to the
# functions it calls, and one more array there slowed a textured scene (McUsd) by several per cent.
CORNER_ST, CORNER_VALUE = 0, 2


@leaf
def hit_st1(corners, prim, bu, bv):
    b0 = 1.0 - bu - bv
    return (b0 * corners[prim, 0, CORNER_ST] + bu * corners[prim, 1, CORNER_ST] + bv * corners[prim, 2, CORNER_ST],
            b0 * corners[prim, 0, CORNER_ST + 1] + bu * corners[prim, 1, CORNER_ST + 1] +
            bv * corners[prim, 2, CORNER_ST + 1])


@leaf
def corner_value1(corners, prim, bu, bv):
    b0 = 1.0 - bu - bv
    k = CORNER_VALUE
    return (b0 * corners[prim, 0, k] + bu * corners[prim, 1, k] + bv * corners[prim, 2, k],
            b0 * corners[prim, 0, k + 1] + bu * corners[prim, 1, k + 1] + bv * corners[prim, 2, k + 1],
            b0 * corners[prim, 0, k + 2] + bu * corners[prim, 1, k + 2] + bv * corners[prim, 2, k + 2])
