"""Test doubles for the engine's protocol tests: a tiny scene built in code and tracers that need no Embree.

The tracers are importable by "engine_doubles:Name" from worker processes (pytest puts tests/ on sys.path, and
spawned workers inherit it). Their cost is a sleep, so that many actors on few cores still overlap, and their
radiance is a pure function of (seed, frame, pixel, sample), like the real tracer's, so that determinism tests can
fail.
"""
from __future__ import annotations

import os
import time

import numpy as np

from troupe.backend.render import rng
from troupe.backend.scene.scene_data import RECT, Camera, SceneData
from troupe.backend.render.work import RenderSettings, TileResult, WorkUnit


def tiny_scene() -> SceneData:
    """A unit floor quad at y = 0 under a 0.5 × 0.5 rect light at y = 1, seen from above."""
    quad = np.array([[[-1, 0, -1], [1, 0, 1], [1, 0, -1]], [[-1, 0, -1], [-1, 0, 1], [1, 0, 1]]], np.float32)
    up = np.broadcast_to(np.array([0, 1, 0], np.float32), quad.shape).copy()
    light = np.eye(4)
    light[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # local -Z (the emitting side) points down, along world -Y
    light[1, 3] = 1.0
    eye = np.eye(4)
    eye[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # looks down -Y
    eye[1, 3] = 3.0
    return SceneData(
        triangles=quad, normals=up, material_ids=np.zeros(2, np.int32), double_sided=np.zeros(2, bool),
        base_color=np.full((1, 3), 0.8, np.float32), emission=np.zeros((1, 3), np.float32),
        metallic=np.zeros(1, np.float32), roughness=np.ones(1, np.float32),
        specular_f0=np.full((1, 3), 0.04, np.float32),
        light_kind=np.array([RECT], np.int32), light_to_world=light[None],
        light_radiance=np.full((1, 3), 5.0, np.float32), light_size=np.array([[0.5, 0.5]], np.float32),
        camera=Camera(to_world=eye, tan_half_x=0.5, tan_half_y=0.5, resolution=(32, 32)),
        material_names=["floor"])


class PatternTracer:
    """Radiance from counter-based random numbers. Each unit sleeps TROUPE_TEST_DELAY seconds (default 0.002),
    times TROUPE_TEST_SLOW_FACTOR (default 1) for units whose tile starts in the top third of the image: an
    imbalanced frame."""

    def __init__(self, scene: SceneData, settings: RenderSettings, bvh: PatternTracer | None = None):
        self.settings = settings
        self.albedo = float(scene.base_color[0, 0])
        self.delay = float(os.environ.get("TROUPE_TEST_DELAY", "0.002"))
        self.slow_factor = float(os.environ.get("TROUPE_TEST_SLOW_FACTOR", "1"))

    @classmethod
    def warm(cls, kernels=None, on_compile=None) -> str:
        """As PathTracer.warm: the compiled sampler is loaded as the worker starts, not in its first unit."""
        rng.uniform(rng.path_keys(0, 0, np.zeros(1, np.int64), np.zeros(1, np.int64)), 0)
        return "loaded"

    def trace(self, unit: WorkUnit) -> TileResult:
        t0 = time.perf_counter()
        slow = unit.y0 < self.settings.height / 3
        time.sleep(self.delay * (self.slow_factor if slow else 1.0))
        ys, xs = np.mgrid[unit.y0:unit.y1, unit.x0:unit.x1]
        pixel = (ys * self.settings.width + xs).reshape(-1)
        even = np.zeros((pixel.size, 3), np.float32)
        odd = np.zeros_like(even)
        for s in range(unit.s0, unit.s1):
            keys = rng.path_keys(self.settings.seed, unit.frame, pixel, np.full(pixel.size, s))
            value = np.stack([rng.uniform(keys, d) for d in range(3)], axis=-1).astype(np.float32) * self.albedo
            (even if s % 2 == 0 else odd)[...] += value
        shape = (unit.height, unit.width, 3)
        return TileResult(unit, even.reshape(shape), odd.reshape(shape), time.perf_counter() - t0, unit.paths)


class FailingTracer(PatternTracer):
    """Fails on the unit whose tile is the image's last: a worker that cannot trace."""

    def trace(self, unit: WorkUnit) -> TileResult:
        if unit.x1 == self.settings.width and unit.y1 == self.settings.height:
            raise RuntimeError(f"deliberate failure on unit {unit.unit_id}")
        return super().trace(unit)


class HangingTracer(PatternTracer):
    """Hangs on the image's last tile, but only in the first process to reach it (a marker file in
    TROUPE_TEST_MARKER_DIR decides): a worker that is alive but never answers again."""

    def trace(self, unit: WorkUnit) -> TileResult:
        if unit.x1 == self.settings.width and unit.y1 == self.settings.height and unit.s0 == 0:
            try:
                open(os.path.join(os.environ["TROUPE_TEST_MARKER_DIR"], "hung"), "x").close()
            except FileExistsError:
                pass
            else:
                time.sleep(3600)
        return super().trace(unit)
