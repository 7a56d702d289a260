"""Primary rays of a UsdGeom.Camera: perspective projection and a thin lens when the f-stop is set."""
from __future__ import annotations

import numpy as np

from .sampling import square_to_disk
from ..scene.scene_data import Camera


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
        self.tan_x, self.tan_y = tan_x, tan_y
        self.shift_x, self.shift_y = camera.shift_x, camera.shift_y
        m = np.asarray(camera.to_world, dtype=np.float64)
        # A scaled camera transform must not scale the lens or the clipping distances.
        self.rotation = np.stack([m[:3, i] / (np.linalg.norm(m[:3, i]) or 1.0) for i in range(3)], axis=1)
        self.origin = m[:3, 3].copy()
        self.near, self.far = camera.near, camera.far
        self.lens_radius, self.focus_distance = camera.lens_radius, camera.focus_distance

    def generate(self, px: np.ndarray, py: np.ndarray, u_pixel: np.ndarray, u_lens: np.ndarray | None = None):
        """Rays through pixels (px, py) (integer, row 0 at the top) jittered by u_pixel, through the lens at u_lens
        (needed only when lens_radius > 0); returns origin, unit direction, and the distance along each ray at which
        the near clipping plane lies, and the far one."""
        x = (2.0 * (px + u_pixel[:, 0]) / self.width - 1.0) * self.tan_x + self.shift_x
        y = (1.0 - 2.0 * (py + u_pixel[:, 1]) / self.height) * self.tan_y + self.shift_y
        if self.lens_radius > 0:
            lens = square_to_disk(u_lens) * self.lens_radius
            local = np.stack([x * self.focus_distance - lens[:, 0], y * self.focus_distance - lens[:, 1],
                              np.full(len(x), -self.focus_distance)])
            origin = (self.rotation[:, 0:2] @ lens.T).T + self.origin
        else:
            local = np.stack([x, y, -np.ones_like(x)])
            origin = np.zeros((len(x), 3), order="F") + self.origin
        local /= np.sqrt(local[0] * local[0] + local[1] * local[1] + local[2] * local[2])
        cos_axis = -local[2]
        direction = (self.rotation @ local).T
        return origin, direction, self.near / cos_axis, self.far / cos_axis
