"""A material that is a sum of weighted BSDFs (Blender's Mix Shader and Add Shader, troupe:MixShader and
troupe:AddShader in a stage): which one a hit scatters as.

Such a material's closures are rows of the material table, each with an RGB weight (a Mix Shader's Fac and
1 − Fac, 1 for each side of an Add Shader, multiplied down the tree) times a factor of the viewing angle,
offset + slope × g(cosθ), where g is what a Mix Shader's Fac reads at the hit: nothing (a constant Fac: the factor
is the offset, 1), Blender's Fresnel node (the dielectric reflectance of IOR `param` at the angle the surface is
seen at) or its Layer Weight node (Fresnel: the reflectance of IOR 1 / (1 − Blend); Facing: 1 − cosθ^(2 Blend or
0.5 / (1 − Blend))), each as Cycles computes it from the shading normal facing the viewer. A Mix of such a Fac
gives its first side (1, −1) and its second (0, 1). At each hit the kernel picks one closure with
probability ∝ the sum of its weight's channels and scales the path's throughput by weight / probability, so the
estimate's expectation is exactly Σ weight × (that closure's light-sampled and BSDF-sampled contributions): the
mixture is exact, not an average of parameters, and only the chosen closure is evaluated. A material's emission
is its own row's (the weighted sum of its emission closures), so the pick changes what it scatters, not what it
emits. Closures with no BSDF (an Emission alone) are left out of the list: their weight scatters nothing.

    spans     (M, 2) int64: each material's first closure and count (0: a plain material, its own row)
    closures  (C, WIDTH) float64: [row, weight r, g, b, angle kind, its parameter, offset, slope]
"""
from __future__ import annotations

import numpy as np

from ..scene.scene_data import FAC_CONSTANT as CONSTANT, FAC_FRESNEL as FRESNEL, \
    FAC_LAYER_FACING as LAYER_FACING, FAC_LAYER_FRESNEL as LAYER_FRESNEL
from .bsdfs import dielectric
from .jit import leaf, njit

ROW, WEIGHT, KIND, PARAM, OFFSET, SLOPE = 0, 1, 4, 5, 6, 7
WIDTH = 8


def tables(closures: np.ndarray | None, material_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(spans, closures) for the kernel from SceneData.closures ((C, 1 + WIDTH): the material, then the kernel's
    columns; grouped by material); a scene without mixtures has every count 0 and no closures."""
    spans = np.zeros((material_count, 2), np.int64)
    if closures is None or len(closures) == 0:
        return spans, np.zeros((0, WIDTH))
    closures = np.asarray(closures, np.float64)
    materials = closures[:, 0].astype(np.int64)
    if np.any(np.diff(materials) < 0):
        raise ValueError("SceneData.closures must be grouped by material")
    for m in np.unique(materials):
        at = np.flatnonzero(materials == m)
        spans[m] = at[0], len(at)
    return spans, np.ascontiguousarray(closures[:, 1:])


@leaf(inline=False)
def angle_factor1(kind, param, cos_o, backfacing):
    """g(cosθ) of a closure's factor: what Blender's Fresnel or Layer Weight node gives a Mix Shader's Fac for a
    surface seen at |cosθ| = `cos_o` from its front (or its back)."""
    if kind == FRESNEL:
        eta = max(param, 1e-5)
        return dielectric.fresnel1(cos_o, 1.0 / eta if backfacing else eta)[0]
    if kind == LAYER_FRESNEL:
        eta = max(1.0 - param, 1e-5)
        return dielectric.fresnel1(cos_o, eta if backfacing else 1.0 / eta)[0]
    if kind == LAYER_FACING:
        facing = cos_o
        if param != 0.5:
            blend = min(max(param, 0.0), 1.0 - 1e-5)
            facing = facing ** (2.0 * blend if blend < 0.5 else 0.5 / (1.0 - blend))
        return 1.0 - facing
    return 0.0


@leaf
def factor1(closures, c, cos_o, backfacing):
    """Closure c's factor at this hit (its offset where it reads no angle)."""
    if closures[c, KIND] == CONSTANT:
        return closures[c, OFFSET]
    g = angle_factor1(np.int64(closures[c, KIND]), closures[c, PARAM], cos_o, backfacing)
    return min(max(closures[c, OFFSET] + closures[c, SLOPE] * g, 0.0), 1.0)


@leaf
def pick1(spans, closures, m, u, cos_o, backfacing):
    """(row, scale r, g, b) of the closure of material `m` that `u` in [0, 1) picks at a hit seen at |cosθ| =
    `cos_o`, the scale being its weight over its probability; row −1 where every weight is 0 (the material scatters
    nothing)."""
    first, count = spans[m, 0], spans[m, 1]
    total = 0.0
    for c in range(first, first + count):
        total += (closures[c, WEIGHT] + closures[c, WEIGHT + 1] + closures[c, WEIGHT + 2]) * factor1(
            closures, c, cos_o, backfacing)
    if not total > 0.0:
        return -1, 0.0, 0.0, 0.0
    target = u * total
    below = 0.0
    chosen = first
    for c in range(first, first + count):
        w = (closures[c, WEIGHT] + closures[c, WEIGHT + 1] + closures[c, WEIGHT + 2]) * factor1(
            closures, c, cos_o, backfacing)
        if w > 0.0:
            chosen = c
            if target < below + w:
                break
            below += w
    # weight × factor over its probability, (weight channels' sum × factor) / total: the factor cancels.
    scale = total / (closures[chosen, WEIGHT] + closures[chosen, WEIGHT + 1] + closures[chosen, WEIGHT + 2])
    return (np.int64(closures[chosen, ROW]), closures[chosen, WEIGHT] * scale, closures[chosen, WEIGHT + 1] * scale,
            closures[chosen, WEIGHT + 2] * scale)


@njit
def pick_array(spans, closures, m, u, cos_o, backfacing):
    """`pick1` over arrays of u and cos_o: rows (n,) and scales (n, 3), for the tests."""
    rows = np.empty(len(u), np.int64)
    scales = np.empty((len(u), 3))
    for i in range(len(u)):
        rows[i], scales[i, 0], scales[i, 1], scales[i, 2] = pick1(spans, closures, m, u[i], cos_o[i], backfacing)
    return rows, scales


@njit
def angle_factor_array(kind, param, cos_o, backfacing):
    out = np.empty(len(cos_o))
    for i in range(len(cos_o)):
        out[i] = angle_factor1(kind, param, cos_o[i], backfacing)
    return out
