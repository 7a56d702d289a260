"""Primary rays of a UsdGeom.Camera: perspective projection and a thin lens when the f-stop is set.

The camera travels to the kernel as one row of numbers (the columns below); `generate1` makes one ray from it.
"""
from __future__ import annotations

import numpy as np

from ..scene.scene_data import Camera
from .jit import leaf, njit
from .sampling import disk

# Columns of the camera row: the rotation (row-major 3×3), the origin, the film's half extents at distance 1 and
# its shifts, the clipping distances, the lens, and the image size.
ROTATION, ORIGIN, TAN_X, TAN_Y, SHIFT_X, SHIFT_Y, NEAR, FAR, LENS_RADIUS, FOCUS, WIDTH, HEIGHT = (
    0, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
ROW = 22


class CameraRays:
    def __init__(self, camera: Camera, width: int, height: int):
        self.width, self.height = width, height
        tan_x, tan_y = camera.tan_half_x, camera.tan_half_y
        # Conform the film to the image by widening the axis that is too narrow: the aperture stays visible.
        image_aspect = width / height
        if image_aspect > tan_x / tan_y:
            tan_x = tan_y * image_aspect
        else:
            tan_y = tan_x / image_aspect
        m = np.asarray(camera.to_world, dtype=np.float64)
        # A scaled camera transform must not scale the lens or the clipping distances.
        rotation = np.stack([m[:3, i] / (np.linalg.norm(m[:3, i]) or 1.0) for i in range(3)], axis=1)
        self.lens_radius = camera.lens_radius
        self.row = np.zeros(ROW)
        self.row[ROTATION:ROTATION + 9] = rotation.ravel()
        self.row[ORIGIN:ORIGIN + 3] = m[:3, 3]
        self.row[[TAN_X, TAN_Y, SHIFT_X, SHIFT_Y, NEAR, FAR, LENS_RADIUS, FOCUS, WIDTH, HEIGHT]] = (
            tan_x, tan_y, camera.shift_x, camera.shift_y, camera.near, camera.far, camera.lens_radius,
            camera.focus_distance, width, height)

    def generate(self, px: np.ndarray, py: np.ndarray, u_pixel: np.ndarray, u_lens: np.ndarray | None = None):
        """Rays through pixels (px, py) (integer, row 0 at the top) jittered by u_pixel, through the lens at u_lens
        (needed only when lens_radius > 0): origin, unit direction, and the distances along each ray to the near
        and the far clipping plane. The array form of `generate1`, for tests."""
        u_lens = np.zeros_like(u_pixel) if u_lens is None else u_lens
        return _generate_all(self.row, np.asarray(px, np.float64), np.asarray(py, np.float64),
                             np.ascontiguousarray(u_pixel, np.float64), np.ascontiguousarray(u_lens, np.float64))


@leaf
def generate1(row, px, py, u1, u2, l1, l2):
    """One camera ray: origin, unit direction, and the distances to the near and far clipping planes."""
    x = (2.0 * (px + u1) / row[WIDTH] - 1.0) * row[TAN_X] + row[SHIFT_X]
    y = (1.0 - 2.0 * (py + u2) / row[HEIGHT]) * row[TAN_Y] + row[SHIFT_Y]
    ox, oy, oz = row[ORIGIN], row[ORIGIN + 1], row[ORIGIN + 2]
    lx, ly, lz = x, y, -1.0
    if row[LENS_RADIUS] > 0.0:
        a, b = disk(l1, l2)
        a, b = a * row[LENS_RADIUS], b * row[LENS_RADIUS]
        focus = row[FOCUS]
        lx, ly, lz = x * focus - a, y * focus - b, -focus
        ox += row[ROTATION] * a + row[ROTATION + 1] * b
        oy += row[ROTATION + 3] * a + row[ROTATION + 4] * b
        oz += row[ROTATION + 6] * a + row[ROTATION + 7] * b
    length = np.sqrt(lx * lx + ly * ly + lz * lz)
    lx, ly, lz = lx / length, ly / length, lz / length
    dx = row[ROTATION] * lx + row[ROTATION + 1] * ly + row[ROTATION + 2] * lz
    dy = row[ROTATION + 3] * lx + row[ROTATION + 4] * ly + row[ROTATION + 5] * lz
    dz = row[ROTATION + 6] * lx + row[ROTATION + 7] * ly + row[ROTATION + 8] * lz
    cos_axis = -lz
    return ox, oy, oz, dx, dy, dz, row[NEAR] / cos_axis, row[FAR] / cos_axis


@njit
def _generate_all(row, px, py, u_pixel, u_lens):
    n = len(px)
    origin, direction, near, far = np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty(n)
    for i in range(n):
        (origin[i, 0], origin[i, 1], origin[i, 2], direction[i, 0], direction[i, 1], direction[i, 2], near[i],
         far[i]) = generate1(row, px[i], py[i], u_pixel[i, 0], u_pixel[i, 1], u_lens[i, 0], u_lens[i, 1])
    return origin, direction, near, far
