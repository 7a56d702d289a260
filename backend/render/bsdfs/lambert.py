"""The Lambertian lobe: f = albedo / π, sampled proportionally to the cosine. Local directions: +z is the normal."""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from ..sampling import INV_PI, cosine_hemisphere, square_to_cosine_hemisphere


@leaf
def pdf1(wiz):
    return max(wiz, 0.0) * INV_PI


@leaf
def sample1(u1, u2):
    return cosine_hemisphere(u1, u2)


# f · cosθi is albedo · pdf1(wiz); the array forms below are for tests.
def eval_cos(albedo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """f · cosθi for local directions wi; zero below the surface."""
    return albedo * pdf(wi)[:, None]


def pdf(wi: np.ndarray) -> np.ndarray:
    return np.maximum(wi[:, 2], 0.0) * INV_PI


def sample(u: np.ndarray) -> np.ndarray:
    return square_to_cosine_hemisphere(u)
