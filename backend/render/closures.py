"""A material that is a sum of weighted BSDFs (Blender's Mix Shader and Add Shader, troupe:MixShader and
troupe:AddShader in a stage): which one a hit scatters as.

Such a material's closures are rows of the material table, each with an RGB weight (a Mix Shader's Fac and
1 − Fac, 1 for each side of an Add Shader, multiplied down the tree). At each hit the kernel picks one closure with
probability ∝ the sum of its weight's channels and scales the path's throughput by weight / probability, so the
estimate's expectation is exactly Σ weight × (that closure's light-sampled and BSDF-sampled contributions): the
mixture is exact, not an average of parameters, and only the chosen closure is evaluated. A material's emission
is its own row's (the weighted sum of its emission closures), so the pick changes what it scatters, not what it
emits. Closures with no BSDF (an Emission alone) are left out of the list: their weight scatters nothing.

    spans     (M, 2) int64: each material's first closure and count (0: a plain material, its own row)
    closures  (C, 4) float64: [row, weight r, g, b]
"""
from __future__ import annotations

import numpy as np

from .jit import leaf, njit


def tables(closures: np.ndarray | None, material_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(spans, closures) for the kernel from SceneData.closures ((C, 5): [material, row, r, g, b], grouped by
    material); a scene without mixtures has every count 0 and no closures."""
    spans = np.zeros((material_count, 2), np.int64)
    if closures is None or len(closures) == 0:
        return spans, np.zeros((0, 4))
    closures = np.asarray(closures, np.float64)
    materials = closures[:, 0].astype(np.int64)
    if np.any(np.diff(materials) < 0):
        raise ValueError("SceneData.closures must be grouped by material")
    for m in np.unique(materials):
        at = np.flatnonzero(materials == m)
        spans[m] = at[0], len(at)
    return spans, np.ascontiguousarray(closures[:, 1:])


@leaf
def pick1(spans, closures, m, u):
    """(row, scale r, g, b) of the closure of material `m` that `u` in [0, 1) picks, the scale being its weight
    over its probability; row −1 where every weight is 0 (the material scatters nothing)."""
    first, count = spans[m, 0], spans[m, 1]
    total = 0.0
    for c in range(first, first + count):
        total += closures[c, 1] + closures[c, 2] + closures[c, 3]
    if not total > 0.0:
        return -1, 0.0, 0.0, 0.0
    target = u * total
    below = 0.0
    chosen = first
    for c in range(first, first + count):
        w = closures[c, 1] + closures[c, 2] + closures[c, 3]
        if w > 0.0:
            chosen = c
            if target < below + w:
                break
            below += w
    w = closures[chosen, 1] + closures[chosen, 2] + closures[chosen, 3]
    p = w / total
    return np.int64(closures[chosen, 0]), closures[chosen, 1] / p, closures[chosen, 2] / p, closures[chosen, 3] / p


@njit
def pick_array(spans, closures, m, u):
    """`pick1` over an array of u: rows (n,) and scales (n, 3), for the tests."""
    rows = np.empty(len(u), np.int64)
    scales = np.empty((len(u), 3))
    for i in range(len(u)):
        rows[i], scales[i, 0], scales[i, 1], scales[i, 2] = pick1(spans, closures, m, u[i])
    return rows, scales
