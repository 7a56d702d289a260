"""What every light shares: its row in the scene's light table, and what a sample of it returns.

A light is one row of float64 numbers (the columns below), so that the kernel reaches any light through one
table, and each light module's scalar functions read only its own row.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE  # noqa: F401  (the kinds, re-exported)
from ...scene.scene_data import SEEN_BY_ALL

MESH = 5  # the emissive triangles, one entry of the light set
# Columns of a light row. AXIS is the emitting normal of a rect or disk (its local −Z), a sphere light's cone axis
# (−Z) and the direction a distant light is seen along (+Z); SIZE_A/SIZE_B are the rect's half width and height,
# the disk's or sphere's radius, or the distant light's cos of its half angle. VISIBILITY holds the SEEN_BY_* bits
# of the rays that see the light where they pass through it (scene_data).
KIND, CENTER, AXIS_X, AXIS_Y, AXIS, RADIANCE = 0, 1, 4, 7, 10, 13
SIZE_A, SIZE_B, AREA, COS_CONE, SOFTNESS, PMF, CDF_BELOW, DELTA, VISIBILITY = 16, 17, 18, 19, 20, 21, 22, 23, 24
ROW = 25


@dataclass
class LightSample:
    wi: np.ndarray  # (N, 3) unit direction from the shading point to the light
    distance: np.ndarray  # (N,) to the sampled point; inf for lights at infinity
    radiance: np.ndarray  # (N, 3) arriving radiance; for delta lights the arriving irradiance-per-cosine
    pdf: np.ndarray  # (N,) solid-angle density of wi; 1 for delta lights; 0 marks an invalid sample


def frame_of(to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Origin and unit axes of a light's transform (sizes are already in world units)."""
    m = np.asarray(to_world, dtype=np.float64)
    axes = [m[:3, i] / (np.linalg.norm(m[:3, i]) or 1.0) for i in range(3)]
    return m[:3, 3].copy(), axes[0], axes[1], axes[2]


def new_row(kind: int, to_world: np.ndarray, radiance: np.ndarray) -> np.ndarray:
    """A row with the kind, the transform's frame and the radiance filled in, and no cone."""
    row = np.zeros(ROW)
    center, x, y, z = frame_of(to_world)
    row[KIND] = kind
    row[CENTER:CENTER + 3], row[AXIS_X:AXIS_X + 3], row[AXIS_Y:AXIS_Y + 3] = center, x, y
    row[AXIS:AXIS + 3] = -z
    row[RADIANCE:RADIANCE + 3] = radiance
    row[COS_CONE] = -1.0
    row[VISIBILITY] = SEEN_BY_ALL
    return row


def luminance(rgb) -> float:
    return float(np.dot(np.asarray(rgb, np.float64), [0.2126, 0.7152, 0.0722]))
