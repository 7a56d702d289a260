"""A thin sheet of glass: a window pane or the wall of a drinking glass, modelled as one surface (troupe:thinWalled).

Two parallel smooth interfaces lie so close that light leaves the sheet on the line it came in on: transmission
does not bend a path, and a shadow ray passes through the sheet too (`kernel.shadow_transmittance1`). Each
interface reflects the unpolarised Fresnel fraction r(θ) of the sheet's index (`dielectric.fresnel1`); inside, a
pass across the sheet keeps the fraction t of each colour: the tint t0 at normal incidence, over the longer path of
an oblique pass t = t0^(1 / cosθt), θt the refracted angle (Beer–Lambert). Light bounces back and forth between the
two faces, and the series sums to

    R = r + (1 − r)² r t² / (1 − r² t²),      T = (1 − r)² t / (1 − r² t²),

as Radiance's `glass` and Cycles' Thin Wall (Blender 5.3, measured against it: tests/test_blender_thin_wall.py)
sum it; pbrt-v4's ThinDielectric is its clear case, t = 1, where R = 2r / (1 + r) and R + T = 1. The sheet has air
on both sides, so it is the same from either side, and radiance needs no η² factor. Both lobes are deltas, so
sampling only chooses one: reflection with probability P = lum(R) / (lum(R) + lum(T)), the weight R / P or
T / (1 − P).
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from ..sampling import luminance
from . import dielectric

LUMINANCE = (0.2126, 0.7152, 0.0722)  # sampling.luminance's weights


@leaf
def split1(r, t):
    """The sheet's reflectance and transmittance of one colour, given an interface's reflectance r and the tint t."""
    if r >= 1.0:  # grazing: nothing enters
        return 1.0, 0.0
    bounce = 1.0 - r * r * t * t
    return r + (1.0 - r) * (1.0 - r) * r * t * t / bounce, (1.0 - r) * (1.0 - r) * t / bounce


@leaf
def oblique1(tint, length):
    """What a pass keeps of the tint at normal incidence when it is `length` times as long."""
    if tint >= 1.0 or tint <= 0.0:
        return tint
    return tint ** length


@leaf
def reflectance_transmittance1(tint_r, tint_g, tint_b, eta, cos_o):
    """(R r, g, b, T r, g, b) at the (signed) cosine `cos_o` between the direction and the sheet's normal."""
    r, cos_t = dielectric.fresnel1(abs(cos_o), eta)
    if r >= 1.0:
        return 1.0, 1.0, 1.0, 0.0, 0.0, 0.0
    length = 1.0 / abs(cos_t)
    rr, tr = split1(r, oblique1(tint_r, length))
    rg, tg = split1(r, oblique1(tint_g, length))
    rb, tb = split1(r, oblique1(tint_b, length))
    return rr, rg, rb, tr, tg, tb


@leaf
def transmittance1(tint_r, tint_g, tint_b, eta, cos_o):
    """T of each colour: what a shadow ray keeps crossing the sheet."""
    _, _, _, tr, tg, tb = reflectance_transmittance1(tint_r, tint_g, tint_b, eta, cos_o)
    return tr, tg, tb


@leaf
def sample1(tint_r, tint_g, tint_b, eta, wox, woy, woz, u):
    """The mirror direction or wo's own line onward (-wo): (wi, weight r, g, b, transmitted)."""
    rr, rg, rb, tr, tg, tb = reflectance_transmittance1(tint_r, tint_g, tint_b, eta, woz)
    reflect = LUMINANCE[0] * rr + LUMINANCE[1] * rg + LUMINANCE[2] * rb
    total = reflect + LUMINANCE[0] * tr + LUMINANCE[1] * tg + LUMINANCE[2] * tb
    if total <= 0.0:
        return -wox, -woy, woz, 0.0, 0.0, 0.0, False
    p = reflect / total
    if u < p:
        return -wox, -woy, woz, rr / p, rg / p, rb / p, False
    q = 1.0 - p
    return -wox, -woy, -woz, tr / q, tg / q, tb / q, True


@njit
def _split_all(tint, eta, cos_o):
    out = np.empty((len(cos_o), 6))
    for i in range(len(cos_o)):
        (out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4],
         out[i, 5]) = reflectance_transmittance1(tint[i, 0], tint[i, 1], tint[i, 2], eta[i], cos_o[i])
    return out


@njit
def _sample_all(tint, eta, wo, u):
    wi, weight, transmitted = np.empty((len(wo), 3)), np.empty((len(wo), 3)), np.empty(len(wo), np.bool_)
    for i in range(len(wo)):
        (wi[i, 0], wi[i, 1], wi[i, 2], weight[i, 0], weight[i, 1], weight[i, 2],
         transmitted[i]) = sample1(tint[i, 0], tint[i, 1], tint[i, 2], eta[i], wo[i, 0], wo[i, 1], wo[i, 2], u[i])
    return wi, weight, transmitted


def _f64(a, shape) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape))


def reflectance_transmittance(tint, eta, cos_o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) R and (N, 3) T."""
    n = len(cos_o)
    out = _split_all(_f64(tint, (n, 3)), _f64(eta, (n,)), _f64(cos_o, (n,)))
    return out[:, :3], out[:, 3:]


def sample(tint, eta, wo: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(wo)
    return _sample_all(_f64(tint, (n, 3)), _f64(eta, (n,)), _f64(wo, (n, 3)), _f64(u, (n,)))


def reflection_probability(tint, eta, cos_o: float) -> float:
    """P, the chance that `sample` reflects, for tests."""
    reflect, transmit = reflectance_transmittance(tint, eta, np.array([cos_o]))
    return float(luminance(reflect)[0] / (luminance(reflect)[0] + luminance(transmit)[0]))
