"""The Lambertian lobe: f = albedo / π, sampled proportionally to the cosine."""
from __future__ import annotations

import numpy as np

from ..sampling import INV_PI, square_to_cosine_hemisphere


def eval_cos(albedo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """f · cosθi for local directions wi (+z is the normal); zero below the surface."""
    return albedo * pdf(wi)[:, None]


def pdf(wi: np.ndarray) -> np.ndarray:
    cos_theta = np.maximum(wi[:, 2], 0.0)
    cos_theta *= INV_PI
    return cos_theta


def sample(u: np.ndarray, dtype=np.float64) -> np.ndarray:
    """Directions of precision `dtype` from uniform numbers u (N, 2)."""
    return square_to_cosine_hemisphere(u, dtype)
