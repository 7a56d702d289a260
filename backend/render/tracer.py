"""The path tracer: the scene's tables prepared once with numpy, and `kernel.trace_unit` per work unit.

`PathTracer(scene, settings).trace(unit)` is what a rendering actor calls; everything that runs per path is in the
compiled kernel. Positions and offsets are float64, and Embree gets float32 rays.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..scene.scene_data import SEEN_BY_ALL, Camera, SceneData
from . import closures, kernel, kernel_files, rng, shading
from .bsdfs import surface
from .camera import CameraRays
from .embree import EmbreeScene, ray_scratch
from .jit import compile_lock
from .lights.light_set import LightSet
from .work import MAX_DEPTH, RenderSettings, TileResult, WorkUnit

# Surfaces smoother than this reflect point lights into caustics that no light sample can reach.
CAUSTIC_ROUGHNESS = 0.1
STRATEGIES = {"mis": kernel.MIS, "bsdf": kernel.BSDF_ONLY, "light": kernel.LIGHT_ONLY}
SAMPLERS = {"sobol": rng.SOBOL, "independent": rng.INDEPENDENT}  # RenderSettings.sampler → the kernel's sampler


class Geometry:
    """The triangles as the kernel reads them, and their Embree scene: built once, shared while they are the
    same."""

    def __init__(self, scene: SceneData):
        self.triangles = np.ascontiguousarray(scene.triangles, np.float32)
        self.normals = scene.normals
        tri = self.triangles.astype(np.float64)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        cross = np.cross(e1, e2) if len(tri) else np.zeros((0, 3))
        length = np.linalg.norm(cross, axis=1)
        self.face_normals = np.ascontiguousarray(cross / np.where(length > 0, length, 1.0)[:, None])
        self.corners = np.ascontiguousarray(np.concatenate([tri[:, 0], e1, e2], axis=1)).reshape(-1, 9)
        vertex_normals = scene.normals.astype(np.float64)
        self.smooth = np.ascontiguousarray(
            np.einsum("tvk,tk->tv", vertex_normals, self.face_normals).min(axis=1) < 1.0 - 1e-6
            if len(tri) else np.zeros(0, bool))
        self.vertex_normals = np.ascontiguousarray(vertex_normals.reshape(-1, 9))
        # Not robust: the stability suite's sealed and touching boxes leak no light either way, and robust costs
        # about 20 % a query (see BENCHMARKS.md, Embree's robust mode).
        self.embree = EmbreeScene(self.triangles)

    def same_as(self, scene: SceneData) -> bool:
        return np.array_equal(self.triangles, scene.triangles) and np.array_equal(self.normals, scene.normals)


class PathTracer:
    def __init__(self, scene: SceneData, settings: RenderSettings, strategy: str = "mis",
                 bvh: PathTracer | None = None):
        """`strategy` picks how emitters are found: "mis" combines light and BSDF sampling; "bsdf" and "light"
        use one alone (for variance comparisons; "bsdf" cannot see point or distant delta lights). `bvh`: a tracer
        of the same triangles and normals, whose Embree scene and geometry tables are shared instead of built again
        (its camera, lights and materials may differ)."""
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown sampling strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
        self.scene = scene
        self.settings = settings
        if bvh is not None:
            if not bvh.geometry.same_as(scene):
                raise ValueError("bvh= must be a tracer of the same triangles and normals")
            self.geometry = bvh.geometry
        else:
            self.geometry = Geometry(scene)
        self.materials = surface.material_table(scene)
        self.closure_spans, self.closure_table = closures.tables(getattr(scene, "closures", None), len(self.materials))
        self.material_ids = np.ascontiguousarray(scene.material_ids, np.int64)
        self.visibility = np.full(len(self.material_ids), SEEN_BY_ALL, np.uint8) if scene.ray_visibility is None \
            else np.ascontiguousarray(scene.ray_visibility, np.uint8)
        any_hidden = scene.ray_visibility is not None or scene.light_visibility is not None
        self.textures = shading.kernel_textures(scene, self.geometry.triangles, len(self.materials))
        # Offsets that keep secondary rays off their own surface: a fixed fraction of the scene's size, and
        # enough float32 steps for points far from the origin, so a scene renders the same at any scale or place.
        self.epsilon = float(max(1e-5 * scene.extent, 4.0 * scene.magnitude * 2.0 ** -24))
        self.lights = LightSet(scene, 0.5 * scene.extent)
        self.camera = CameraRays(scene.camera, settings.width, settings.height)
        used = np.zeros(len(self.materials), bool)
        used[np.unique(self.material_ids)] = True
        any_mixture = bool((self.closure_spans[used, 1] > 0).any())
        used[self.closure_table[:, 0].astype(np.int64)] = True  # the rows a mixture's hits scatter as
        # A metallic texture may give a material without one a specular lobe, an opacity texture may make it glass.
        lobes_from_textures = (self.textures.masks[used] & ((1 << shading.METALLIC) | (1 << shading.OPACITY))) != 0
        any_specular = bool((self.materials[used, surface.P_SPECULAR] > 0).any()
                            or (self.materials[used, surface.GLASS] > 0).any() or lobes_from_textures.any())
        opacity_textured = (self.textures.masks[used] & (1 << shading.OPACITY)) != 0
        any_cutout = bool(((self.textures.cutout[used] > 0) & opacity_textured).any())
        transmits = (self.materials[used, surface.GLASS] > 0) | opacity_textured
        any_sheet = bool(((self.materials[used, surface.THIN] > 0) & transmits).any())
        bounce_limits = [kernel.NO_LIMIT if n < 0 else n for n in (
            settings.diffuse_bounces, settings.glossy_bounces, settings.transmission_bounces,
            transparent_count(settings.transparent_bounces))]
        self.options = np.array([settings.width, settings.seed, 0, SAMPLERS[settings.sampler], settings.max_depth,
                                 STRATEGIES[strategy], settings.features, any_specular,
                                 bool(self.lights) and strategy != "bsdf", any_cutout, any_sheet,
                                 _limits_bind(settings, any_cutout or any_sheet), *bounce_limits,
                                 settings.clamp_direct > 0 or settings.clamp_indirect > 0, settings.film_transparent,
                                 any_hidden, any_mixture], np.int64)
        self.clamps = frozen(np.array([settings.clamp_direct, settings.clamp_indirect]), np.float64)
        self.scratch = ray_scratch()
        self.kernel_inputs = self._kernel_inputs()
        self.nonfinite_paths = 0
        self.ray_counts = {"intersect": 0, "occluded": 0}  # since the tracer was made, for statistics
        self.warnings = self._unsampled_path_warnings()

    def _kernel_inputs(self) -> tuple:
        """The scene's tables as the kernel takes them, before the options and the unit. Each is a read-only,
        C-contiguous view of its kernel dtype, whether the tracer built it, a worker mapped it from shared memory or
        a host decoded it from wire bytes: numba compiles one kernel per argument types, so any difference (a
        writable array here, a read-only one there) would compile the kernel again inside a rendering actor."""
        g, lights, mesh, t = self.geometry, self.lights, self.lights.mesh, self.textures
        textures = shading.KernelTextures(
            corners=frozen(t.corners, np.float64), frames=frozen(t.frames, np.float64),
            masks=frozen(t.masks, np.int64), cutout=frozen(t.cutout, np.float64),
            bindings=frozen(t.bindings, np.float64), texels=frozen(t.texels, np.float32),
            table=frozen(t.table, np.int64), row=t.row)  # the row is the kernel's scratch: writable
        return (np.int64(g.embree.handle), self.scratch, frozen(g.corners, np.float64),
                frozen(g.face_normals, np.float64), frozen(g.vertex_normals, np.float64), frozen(g.smooth, np.bool_),
                frozen(self.material_ids, np.int64), frozen(self.visibility, np.uint8),
                frozen(self.materials, np.float64), frozen(self.closure_spans, np.int64),
                frozen(self.closure_table, np.float64), textures,
                frozen(lights.table, np.float64), np.int64(lights.count), frozen(lights.cdf, np.float64),
                np.int64(lights.area_count), np.int64(lights.infinite_count), np.float64(lights.mesh_pmf),
                frozen(lights.environment, np.float64), frozen(mesh.slot_of, np.int64),
                frozen(mesh.corners, np.float64), frozen(mesh.table, np.float64), frozen(mesh.cdf, np.float64),
                frozen(self.camera.row, np.float64))

    @classmethod
    def warm(cls, kernels: bytes | None = None, on_compile: Callable[[], None] | None = None) -> str:
        """Makes the kernels ready in this process before any unit needs them, and says where they came from:
        "cache" (this host's, compiled before), "bundle" (`kernels`, a bundle of another host's of the same key,
        installed here), "compiled" (here and now, after `on_compile()`, for a caller with someone to tell) or
        "loaded" (already in this process). A tiny unit of a one-triangle scene has the argument types of every
        other unit (see `_kernel_inputs`), so no later unit compiles."""
        fits = kernels is not None and kernel_files.bundle_key(kernels) == kernel_files.host_key()
        if not kernel_files.is_warm() and not fits and on_compile is not None:
            on_compile()  # before the lock: waiting there for another process's compile takes as long
        with compile_lock():
            installed = fits and not kernel_files.is_warm() and kernel_files.install(kernels)
            before = kernel.trace_unit.stats.cache_hits.copy(), kernel.trace_unit.stats.cache_misses.copy()
            cls(_one_triangle(), RenderSettings(1, 1, 1)).trace(WorkUnit(0, 0, 0, 0, 1, 1, 0, 1))
            kernel_files.mark_warm()
        hits, misses = kernel.trace_unit.stats.cache_hits, kernel.trace_unit.stats.cache_misses
        if misses != before[1]:
            return "compiled"
        if hits != before[0]:
            return "bundle" if installed else "cache"
        return "loaded"

    def _unsampled_path_warnings(self) -> list[str]:
        scene = self.scene
        delta_lights = len(self.lights.point_lights) + sum(light.is_delta for light in self.lights.infinite_lights)
        specular = (scene.roughness < CAUSTIC_ROUGHNESS) & ((scene.metallic > 0) | scene.specular_f0.any(axis=1))
        used = np.zeros(len(scene.roughness), dtype=bool)
        used[np.unique(scene.material_ids)] = True
        mirrors = [scene.material_names[i] if i < len(scene.material_names) else f"material {i}"
                   for i in np.flatnonzero(specular & used)]
        if delta_lights and mirrors:
            return [f"{delta_lights} point or distant light(s) and near-mirror material(s) {', '.join(mirrors)}: "
                    "light reflected by a mirror from a point or distant light (a caustic) is missed by "
                    "unidirectional path tracing"]
        return []

    def trace(self, unit: WorkUnit) -> TileResult:
        start = time.perf_counter()
        h, w = unit.height, unit.width
        even, odd = np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32)
        features, transparent = self.settings.features, self.settings.film_transparent
        albedo = np.zeros((h, w, 3), np.float32) if features else np.zeros((1, 1, 3), np.float32)
        normal = np.zeros((h, w, 3), np.float32) if features else np.zeros((1, 1, 3), np.float32)
        alpha = np.zeros((h, w), np.float32) if transparent else np.zeros((1, 1), np.float32)
        self.options[2] = unit.frame
        rays, shadow_rays, nonfinite = kernel.trace_unit(
            *self.kernel_inputs, self.options, self.clamps, self.epsilon, int(unit.x0), int(unit.y0), int(unit.x1),
            int(unit.y1), int(unit.s0), int(unit.s1), even, odd, albedo, normal, alpha)
        self.nonfinite_paths += nonfinite
        self.ray_counts["intersect"] += rays
        self.ray_counts["occluded"] += shadow_rays
        tile = TileResult(unit=unit, even=even, odd=odd, rays=rays + shadow_rays)
        if features:
            tile.albedo, tile.normal = albedo, normal
        if transparent:
            tile.alpha = alpha
        tile.seconds = time.perf_counter() - start
        return tile


def transparent_count(limit: int) -> int:
    """The kernel's count for Cycles' transparent limit: the kernel ends a path at the surface after its
    (count + 1)-th transparent pass, Cycles at the surface after its `limit`-th, 0 counting as 1 (measured through
    Blender against Cycles 5.0: tests/test_blender_light_paths.py), where its other limits allow one bounce more
    than they say."""
    return limit if limit < 0 else max(limit, 1) - 1


def _limits_bind(settings: RenderSettings, transparent_surfaces: bool) -> bool:
    """Whether a bounce limit by type can end a path before max_depth does: a diffuse, glossy or transmission
    limit below the total (in Cycles' terms), or a transparent one in a scene with sheets or cut-outs. Only then
    does the kernel count bounces by type."""
    total = settings.max_depth - 2 if settings.max_depth >= 0 else MAX_DEPTH
    by_type = (settings.diffuse_bounces, settings.glossy_bounces, settings.transmission_bounces)
    return any(0 <= n < total for n in by_type) or (transparent_surfaces and settings.transparent_bounces >= 0)


def frozen(array: np.ndarray, dtype) -> np.ndarray:
    """A read-only, C-contiguous view of `array` as `dtype` (a copy only where the dtype or layout differ)."""
    view = np.ascontiguousarray(array, dtype).view()
    view.flags.writeable = False
    return view


def _one_triangle() -> SceneData:
    triangle = np.array([[[-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [0.0, 1.0, -1.0]]], np.float32)
    return SceneData(
        triangles=triangle, normals=np.tile(np.float32([0.0, 0.0, 1.0]), (1, 3, 1)),
        material_ids=np.zeros(1, np.int32), double_sided=np.zeros(1, bool), base_color=np.full((1, 3), 0.5, np.float32),
        emission=np.ones((1, 3), np.float32), metallic=np.zeros(1, np.float32), roughness=np.ones(1, np.float32),
        specular_f0=np.zeros((1, 3), np.float32), light_kind=np.zeros(0, np.int32),
        light_to_world=np.zeros((0, 4, 4)), light_radiance=np.zeros((0, 3), np.float32),
        light_size=np.zeros((0, 2), np.float32), camera=Camera(to_world=np.eye(4), tan_half_x=1.0, tan_half_y=1.0))
