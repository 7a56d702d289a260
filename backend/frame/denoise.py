"""Open Image Denoise on a finished frame: its image and denoising features in, the denoised image out.

Cycles' Denoise and Blender's compositor Denoise node run the same denoiser, OIDN's "RT" filter, on the same
inputs: the radiance as HDR colour, and the albedo and normal of the camera ray's first hit (RenderSettings.features,
the Denoising Data passes). The features are means over each pixel's samples, not noise-free where a pixel sees
several surfaces or through depth of field, so each is first denoised on its own and the image then with them as
clean (cleanAux): Cycles' default, Prefilter › Accurate, which on the Cornell box at 16 spp leaves about a fifth
less error than denoising the features with the image (Prefilter › Fast).

pyoidn, OIDN's Python binding, is imported only when a frame is denoised: no other render needs its libraries.
"""
from __future__ import annotations

import numpy as np

PACKAGE = "pyoidn"


class DenoiseError(RuntimeError):
    """A frame cannot be denoised; the message says why and what to install or change."""


def require_denoiser() -> None:
    """Raise DenoiseError unless Open Image Denoise can be loaded; callers check before rendering, so that a
    missing package costs no render."""
    _oidn()


def _oidn():
    try:
        import pyoidn
    except (ImportError, OSError) as err:  # OSError: the package is there but its shared library cannot load
        raise DenoiseError(f"denoising needs Open Image Denoise, the Python package {PACKAGE}, which cannot be "
                           f"loaded ({err}): install it with pip install {PACKAGE}") from None
    return pyoidn


def denoise(image: np.ndarray, albedo: np.ndarray | None, normal: np.ndarray | None) -> np.ndarray:
    """The denoised (H, W, 3) float32 image of a frame's radiance `image` and its features `albedo` (in [0, 1])
    and `normal` (unit or shorter vectors, in world or camera space), arrays of one shape. Never NaN: a non-finite
    or negative input value counts as 0, and a pixel that the denoiser leaves non-finite keeps its noisy value."""
    if albedo is None or normal is None:
        raise DenoiseError("denoising needs the frame's albedo and normal: render it with the denoising features "
                           "(RenderSettings.features)")
    shapes = {np.shape(a) for a in (image, albedo, normal)}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or np.shape(image)[2] != 3 or not np.size(image):
        raise ValueError(f"denoise takes an image, albedo and normal of one (H, W, 3) shape, not "
                         f"{np.shape(image)}, {np.shape(albedo)} and {np.shape(normal)}")
    color = _clean(image, 0.0, None)
    oidn = _oidn()
    device = oidn.Device(oidn.OIDN_DEVICE_TYPE_CPU)
    try:
        device.commit()
        _check(device)
        albedo = _filter(oidn, device, {"albedo": _clean(albedo, 0.0, 1.0)})
        normal = _filter(oidn, device, {"normal": _clean(normal, -1.0, 1.0)})
        output = _filter(oidn, device, {"color": color, "albedo": albedo, "normal": normal}, hdr=True,
                         cleanAux=True)
    finally:
        device.release()
    # Radiance is never negative; OIDN's network may undershoot by a little next to bright edges.
    return np.where(np.isfinite(output), np.maximum(output, 0.0), color).astype(np.float32, copy=False)


def _filter(oidn, device, images: dict[str, np.ndarray], **flags: bool) -> np.ndarray:
    """One run of OIDN's RT filter: given only an albedo or only a normal, it denoises that feature itself."""
    output = np.empty_like(next(iter(images.values())))
    flt = oidn.Filter(device, oidn.OIDN_FILTER_TYPE_RT)
    try:
        for name, image in (*images.items(), ("output", output)):
            flt.set_image(name, image, oidn.OIDN_FORMAT_FLOAT3)
        for name, value in flags.items():
            flt.set_bool(name, value)
        flt.set_quality(oidn.OIDN_QUALITY_HIGH)
        flt.commit()
        flt.execute()
        _check(device)
    finally:
        flt.release()
    return output


def _check(device) -> None:
    error = device.get_error()  # OIDN keeps the first error since the last call, and this clears it
    if error is not None:
        raise DenoiseError(f"Open Image Denoise failed: {error}")


def _clean(values: np.ndarray, low: float, high: float | None) -> np.ndarray:
    finite = np.nan_to_num(np.asarray(values, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.ascontiguousarray(np.clip(finite, low, high))
