"""The path tracer: a wavefront loop over numpy arrays, one work unit at a time.

Unidirectional path tracing with next-event estimation and multiple importance sampling (power heuristic) between
light and BSDF sampling, Russian roulette, and Mitsuba's meaning of `max_depth` (1 renders only directly visible
emitters, 2 adds direct lighting, -1 is unbounded). Each path carries a throughput β and the radiance it has
gathered, and lives while it is in the `alive` index array; materials only evaluate and sample, they never trace.

Positions and their offsets stay float64; directions, throughputs, colours and BSDF densities are float32, which
halves the memory traffic of every step and lets numpy vectorise the trigonometry. Per-path vectors are stored column by
column (see `sampling`), and paths are gathered with `take_rows`, not fancy indexing.
"""
from __future__ import annotations

import time

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from . import rng, sobol
from .bsdfs import surface
from .camera import CameraRays
from .lights.light_set import LightSet
from .sampling import (add_rows, dot, max3, normalize, orthonormal_basis, power_heuristic, put_rows, take_rows,
                       to_local, to_world)
from ..scene.scene_data import SceneData
from .work import RenderSettings, TileResult, WorkUnit

RR_DEPTH = 5  # Mitsuba's default: roulette starts after five bounces
RR_MAX_SURVIVAL = 0.95
FAR = 1e30
TINY32 = np.finfo(np.float32).tiny
# Random dimensions: 0-1 pixel jitter, 2-3 lens; then per bounce, counted from its first: light choice, light
# point (2), lobe, direction (2), roulette, one spare.
DIMS_CAMERA = 4
DIMS_PER_BOUNCE = 8
BOUNCE_DIMS = {"light_choice": (0, 1), "light_point": (1, 2), "lobe": (3, 1), "direction": (4, 2), "roulette": (6, 1)}
# Surfaces smoother than this reflect point lights into caustics that no light sample can reach.
CAUSTIC_ROUGHNESS = 0.1
STRATEGIES = ("mis", "bsdf", "light")
SAMPLER_MODULES = {"sobol": sobol, "independent": rng}  # RenderSettings.sampler → uniforms


class PathTracer:
    def __init__(self, scene: SceneData, settings: RenderSettings, strategy: str = "mis",
                 bvh: PathTracer | None = None):
        """`strategy` picks how emitters are found: "mis" combines light and BSDF sampling; "bsdf" and "light"
        use one alone (for variance comparisons; "bsdf" cannot see point or distant delta lights). `bvh`: a tracer
        of the same triangles and normals, whose Embree BVH and geometry tables are shared instead of built again
        (its camera, lights and materials may differ)."""
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown sampling strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
        self.scene = scene
        self.settings = settings
        self.strategy = strategy
        if bvh is not None:
            if not (np.array_equal(bvh.scene.triangles, scene.triangles)
                    and np.array_equal(bvh.scene.normals, scene.normals)):
                raise ValueError("bvh= must be a tracer of the same triangles and normals")
            self.geometry, self.face_normals = bvh.geometry, bvh.face_normals
            self.vertex_normals, self.smooth = bvh.vertex_normals, bvh.smooth
            self.any_smooth = bvh.any_smooth
            self.embree = bvh.embree
        else:
            self._build_bvh(scene)
        self.triangle_lobes = surface.lobes(scene, scene.material_ids, np.float32)
        # Offsets that keep secondary rays off their own surface: a fixed fraction of the scene's size, and
        # enough float32 steps for points far from the origin, so a scene renders the same at any scale or place.
        self.epsilon = max(1e-5 * scene.extent, 4.0 * scene.magnitude * 2.0 ** -24)
        self.lights = LightSet(scene, 0.5 * scene.extent)
        # Whether a triangle emits, and one more False at the end, where a miss's primID −1 looks.
        self.emits = np.append(self.lights.mesh.slot_of >= 0, False)
        self.camera = CameraRays(scene.camera, settings.width, settings.height)
        self.sampler = SAMPLER_MODULES[settings.sampler]
        self.samples_lights = bool(self.lights) and strategy != "bsdf"
        self.nonfinite_paths = 0
        self.warnings = self._unsampled_path_warnings()

    def _build_bvh(self, scene: SceneData) -> None:
        triangles = np.ascontiguousarray(scene.triangles, dtype=np.float32)
        tri64 = triangles.astype(np.float64)
        e1, e2 = tri64[:, 1] - tri64[:, 0], tri64[:, 2] - tri64[:, 0]
        face_normal = normalize(np.cross(e1, e2)) if len(tri64) else np.zeros((0, 3))
        # One column per triangle, so that a hit costs one gather: rows v0, e1, e2; and the unit face normals in the
        # float32 they are used in, half the bytes to gather.
        self.geometry = np.ascontiguousarray(np.concatenate([tri64[:, 0], e1, e2], axis=1).T)
        self.face_normals = np.ascontiguousarray(face_normal.T, dtype=np.float32)
        vertex_normals = scene.normals.astype(np.float64)
        self.smooth = np.einsum("tvk,tk->tv", vertex_normals, face_normal).min(axis=1) < 1.0 - 1e-6
        # Likewise: rows n0, n1, n2, the vertex normals.
        self.vertex_normals = np.ascontiguousarray(vertex_normals.reshape(-1, 9).T)
        self.any_smooth = bool(self.smooth.any())
        self.embree = rtcore_scene.EmbreeScene()
        if len(triangles):
            TriangleMesh(self.embree, triangles)

    def _unsampled_path_warnings(self) -> list[str]:
        scene = self.scene
        delta_lights = len(self.lights.point_lights) + sum(
            getattr(light, "is_delta", False) for light in self.lights.infinite_lights)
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

    def _emission_weight(self, bsdf_pdf: np.ndarray, light_pdf: np.ndarray) -> np.ndarray:
        """The weight of an emitter that a ray hit; camera rays (bsdf_pdf 0) see emitters at full weight."""
        if self.strategy == "bsdf":
            return np.ones(len(bsdf_pdf), np.float32)
        if self.strategy == "light":
            return (bsdf_pdf <= 0).astype(np.float32)
        return np.where(bsdf_pdf > 0, power_heuristic(bsdf_pdf, light_pdf), np.float32(1.0))

    # --- ray queries -------------------------------------------------------------------------------------------
    def _intersect(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray):
        n = len(o)
        if self.geometry.shape[1] == 0:
            return (np.full(n, np.inf, np.float32), np.full(n, -1, np.int32), np.zeros(n, np.float32),
                    np.zeros(n, np.float32))
        hit = self.embree.run(_rows32(o), _rows32(d), dists=np.ascontiguousarray(tmax, np.float32), output=1)
        prim, t = hit["primID"], hit["tfar"]
        t[prim < 0] = np.inf
        return t, prim, hit["u"], hit["v"]

    def _occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        if self.geometry.shape[1] == 0 or len(o) == 0:
            return np.zeros(len(o), dtype=bool)
        found = self.embree.run(_rows32(o), _rows32(d), dists=np.ascontiguousarray(tmax, np.float32),
                                query="OCCLUDED")
        return found != -1

    def _bounce_numbers(self, keys: np.ndarray, dim: int, depth: int) -> dict[str, np.ndarray]:
        """The random numbers of the bounce whose first dimension is `dim`, by use (see BOUNCE_DIMS), in one
        sampler call; uses the scene never has (a lobe choice with no specular lobe, say) are not drawn."""
        uses = ["direction"]
        if self.samples_lights:
            uses += ["light_choice", "light_point"]
        if self.triangle_lobes.table.any_specular:
            uses.append("lobe")
        if depth + 1 >= RR_DEPTH:
            uses.append("roulette")
        groups = [(dim + BOUNCE_DIMS[use][0], BOUNCE_DIMS[use][1]) for use in uses]
        return dict(zip(uses, self.sampler.uniforms(keys, groups)))

    # --- one work unit -----------------------------------------------------------------------------------------
    def trace(self, unit: WorkUnit) -> TileResult:
        start = time.perf_counter()
        s = self.settings
        w, h, spp = unit.width, unit.height, unit.samples
        ys, xs = np.mgrid[unit.y0:unit.y1, unit.x0:unit.x1]
        px = np.repeat(xs.ravel(), spp)
        py = np.repeat(ys.ravel(), spp)
        sample = np.tile(np.arange(unit.s0, unit.s1), w * h)
        keys = rng.path_keys(s.seed, unit.frame, py * s.width + px, sample)
        # Column by column, as the wavefront's vectors are: paths are written and pixels summed one channel at a time.
        radiance = np.zeros((len(px), 3), order="F")
        features = (np.zeros((len(px), 3), order="F"), np.zeros((len(px), 3), order="F")) if s.features else None
        rays = 0
        if s.max_depth != 0:
            rays = self._trace_paths(px, py, keys, radiance, features)
        if not np.isfinite(radiance).all():
            finite = np.isfinite(radiance).all(axis=1)
            self.nonfinite_paths += int((~finite).sum())
            radiance[~finite] = 0.0
        even, odd = _split_sums(radiance, unit.s0, w, h, spp)
        tile = TileResult(unit=unit, even=even, odd=odd, rays=rays)
        if features is not None:
            albedo, normal = features
            # OIDN, behind Blender's Denoise node, takes albedo in [0, 1]; NaN (a non-finite emitter seen) becomes 0.
            np.clip(np.nan_to_num(albedo, copy=False, nan=0.0), 0.0, 1.0, out=albedo)
            tile.albedo, tile.normal = _pixel_sums(albedo, w, h, spp), _pixel_sums(normal, w, h, spp)
        tile.seconds = time.perf_counter() - start
        return tile

    def _trace_paths(self, px, py, keys, radiance, features) -> int:
        """Writes each path's radiance into `radiance` (zero on entry) and, when `features` is (albedo, normal)
        rather than None, its first hit's denoising features, as Cycles defines them, into those: `albedo` (what
        the camera ray sees emitted — lights, the world, emissive surfaces — plus the surface's diffuse albedo and
        specular F0, unclipped) and `normal` (the world-space shading normal, facing the camera; 0 where the ray
        escapes)."""
        lights, eps, sampler = self.lights, self.epsilon, self.sampler
        max_depth = self.settings.max_depth
        lens = self.camera.lens_radius > 0
        o, d, t_near, t_far = self.camera.generate(px, py, *sampler.uniforms(keys, [(0, 2), (2, 2)][:1 + lens]))
        o = o + t_near[:, None] * d
        d = d.astype(np.float32)
        t_max = t_far - t_near
        n = len(px)
        alive = np.arange(n)
        beta = np.ones((n, 3), np.float32, order="F")
        gathered = np.zeros((n, 3), np.float32, order="F")  # each live path's radiance so far
        bsdf_pdf = np.zeros(n, np.float32)  # 0 marks camera rays: what they hit is counted without MIS
        mis = self._emission_weight
        rays = 0
        depth = 0
        while len(alive):
            t, prim, bu, bv = self._intersect(o, d, t_max)
            rays += len(alive)
            hit = prim >= 0

            # ---------------- Emission: lights this segment reaches ----------------
            for light in lights.area_lights:
                t_light = light.intersect(o, d)
                seen = np.flatnonzero(t_light < t)
                if len(seen):
                    o_seen, d_seen = take_rows(o, seen), take_rows(d, seen)
                    pdf = lights.pmf_of[id(light)] * light.pdf_hit(o_seen, d_seen, t_light[seen])
                    weight = mis(bsdf_pdf[seen], pdf)
                    add_rows(gathered, seen, take_rows(beta, seen) * light.emitted(o_seen) * weight[:, None])
            if not hit.all():
                for light in lights.infinite_lights:
                    seen = np.flatnonzero(~hit & light.seen(d))
                    if len(seen):
                        pdf = np.full(len(seen), lights.pmf_of[id(light)] * light.pdf_direction())
                        weight = mis(bsdf_pdf[seen], pdf)
                        add_rows(gathered, seen, take_rows(beta, seen) * light.radiance * weight[:, None])
            glowing = np.flatnonzero(np.take(self.emits, prim))
            if len(glowing):
                d_glowing = take_rows(d, glowing)
                emitted = lights.mesh.emitted(prim[glowing], d_glowing)
                pdf = lights.pdf_mesh_hit(prim[glowing], d_glowing, t[glowing])
                weight = mis(bsdf_pdf[glowing], pdf)
                add_rows(gathered, glowing, take_rows(beta, glowing) * emitted * weight[:, None])
            if depth == 0 and features is not None:
                features[0][...] = gathered  # camera rays: all gathered so far is emission seen at full weight

            last = 0 < max_depth <= depth + 1
            if last and depth > 0:
                break
            kept = np.flatnonzero(hit)
            if not len(kept):
                break
            if len(kept) < len(alive):
                missed = np.flatnonzero(~hit)
                put_rows(radiance, alive[missed], take_rows(gathered, missed))
                alive, d, prim, bu, bv, beta, keys, gathered = (
                    take_rows(a, kept) for a in (alive, d, prim, bu, bv, beta, keys, gathered))

            # ---------------- Surface: position, normals, local frame ----------------
            g = np.take(self.geometry, prim, axis=1)
            p = bu * g[3:6]
            p += bv * g[6:9]
            p += g[0:3]
            p = p.T
            ng = np.take(self.face_normals, prim, axis=1).T
            towards = (dot(d, ng) < 0).astype(np.float32)  # ±1 towards the incoming ray (np.where would branch)
            towards *= 2.0
            towards -= 1.0
            ng *= towards[:, None]
            ns = ng
            if self.any_smooth and len(smooth := np.flatnonzero(self.smooth[prim])):
                b1, b2 = bu[smooth], bv[smooth]
                vn = np.take(self.vertex_normals, prim[smooth], axis=1)
                interpolated = normalize(((1.0 - b1 - b2) * vn[0:3] + b1 * vn[3:6] + b2 * vn[6:9]).T)
                flip = np.where(dot(interpolated, take_rows(ng, smooth)) < 0, -1.0, 1.0)
                ns = ng.copy(order="F")
                put_rows(ns, smooth, interpolated * flip[:, None])
            tangent, bitangent = orthonormal_basis(ns)
            wo = to_local(-d, tangent, bitangent, ns)
            lobes = self.triangle_lobes.select(prim)
            p_off = p + ng * eps
            dim = DIMS_CAMERA + DIMS_PER_BOUNCE * depth
            if depth == 0:
                if features is not None:
                    add_rows(features[0], alive, lobes.diffuse + lobes.f0)
                    put_rows(features[1], alive, ns)
                if last:
                    break

            u = self._bounce_numbers(keys, dim, depth)

            # ---------------- Emitter sampling ----------------
            if self.samples_lights:
                sample, delta = lights.sample(p_off, u["light_choice"], u["light_point"])
                to_light = np.asarray(sample.wi, np.float32)
                wi = to_local(to_light, tangent, bitangent, ns)
                f = surface.eval_cos(lobes, wo, wi)
                useful = np.flatnonzero((sample.pdf > 0) & (dot(to_light, ng) > 0) & (max3(f) > 0)
                                        & (max3(sample.radiance) > 0))
                if len(useful):
                    dist = sample.distance[useful]
                    shadow_max = np.fmin(dist * (1.0 - 1e-6) - 2.0 * eps, FAR)  # FAR also for inf and NaN
                    visible = ~self._occluded(take_rows(p_off, useful), take_rows(to_light, useful), shadow_max)
                    rays += len(useful)
                    lit = useful[visible]
                    light_pdf = sample.pdf[lit]
                    if self.strategy == "light":
                        weight = np.ones(len(lit))
                    else:
                        bsdf_density = surface.pdf(lobes, wo, wi)[lit]
                        weight = power_heuristic(light_pdf, bsdf_density)
                        weight[delta[lit]] = 1.0
                    # Over all paths, zero where unlit: cheaper than gathering the lit ones' factors.
                    scale = np.zeros(len(alive), np.float32)
                    scale[lit] = weight / light_pdf
                    f *= beta
                    f *= sample.radiance
                    f *= scale[:, None]
                    gathered += f

            # ---------------- BSDF sampling ----------------
            wi = surface.sample(lobes, wo, u.get("lobe"), u["direction"])
            f = surface.eval_cos(lobes, wo, wi)
            bsdf_pdf = surface.pdf(lobes, wo, wi)
            d = to_world(wi, tangent, bitangent, ns)
            going = (bsdf_pdf > 0) & (dot(d, ng) > 0)
            beta *= f
            # 1 / pdf where going, else 0, without a masked division (several times slower than a plain one).
            inverse_pdf = going.astype(np.float32)
            inverse_pdf /= np.fmax(bsdf_pdf, TINY32)
            beta *= inverse_pdf[:, None]
            depth += 1

            # ---------------- Russian roulette ----------------
            if depth >= RR_DEPTH:
                survival = np.minimum(max3(beta), RR_MAX_SURVIVAL)
                going &= u["roulette"] < survival
                beta /= np.where(going, survival, 1.0)[:, None]
            going &= max3(beta) > 0
            if not going.all():
                ended = np.flatnonzero(~going)
                put_rows(radiance, alive[ended], take_rows(gathered, ended))
                going = np.flatnonzero(going)
                alive, beta, keys, bsdf_pdf, gathered, p_off, d = (
                    take_rows(a, going) for a in (alive, beta, keys, bsdf_pdf, gathered, p_off, d))
            o = p_off
            t_max = np.full(len(alive), FAR, np.float32)
        put_rows(radiance, alive, gathered)
        return rays


def _rows32(v: np.ndarray) -> np.ndarray:
    """Vectors as Embree takes them: row by row, float32."""
    if v.dtype == np.float32 and v.flags.c_contiguous:
        return v
    out = np.empty(v.shape, np.float32)
    for c in range(v.shape[1]):
        out[:, c] = v[:, c]
    return out


def _pixel_sums(values: np.ndarray, w: int, h: int, spp: int, first: int = 0, step: int = 1) -> np.ndarray:
    """Each pixel's sum of its samples first, first + step, … of the spp that a tile holds per pixel, pixel by pixel.
    The order of the additions follows from the shapes alone, so the sums are the same on every actor."""
    sums = np.empty((h, w, 3), np.float32)
    for c in range(3):
        sums[..., c] = values[:, c].reshape(h, w, spp)[..., first::step].sum(axis=-1)
    return sums


def _split_sums(radiance: np.ndarray, s0: int, w: int, h: int, spp: int):
    """The sums of the even and of the odd sample indices; a tile's samples are s0, s0 + 1, … for each pixel."""
    first_even = s0 & 1
    return (_pixel_sums(radiance, w, h, spp, first_even, 2), _pixel_sums(radiance, w, h, spp, 1 - first_even, 2))
