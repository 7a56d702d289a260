"""The stability suite: small scenes where Monte Carlo rendering is known to fail, each with its expected outcome.

Every case builds its scenes in code, renders tiny images and returns a `CaseResult`: how many paths or pixels came
out NaN or Inf (target 0; the tracer zeroes such paths and counts them in `nonfinite_paths`) and a named check per
expected outcome. tests/test_stability.py runs every case; this script runs them all and prints a table.

Usage: .venv/bin/python tests/stability_cases.py [CASE ...] (the suite runs as tests/test_stability.py)
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from troupe.backend.scene.scene_data import DISTANT, DOME, RECT, SPHERE, Camera, SceneData
from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit


# --- scenes in code ----------------------------------------------------------------------------------------------
@dataclass
class Material:
    base: tuple = (0.8, 0.8, 0.8)
    emission: tuple = (0.0, 0.0, 0.0)
    metallic: float = 0.0
    roughness: float = 0.5
    f0: float = 0.0  # dielectric specular F0; 0 is a pure Lambertian


MIRROR = Material(base=(1.0, 1.0, 1.0), metallic=1.0, roughness=0.0)


class SceneBuilder:
    """Triangles, materials, UsdLux-like lights and a camera, assembled into a `SceneData`."""

    def __init__(self):
        self.triangles: list[np.ndarray] = []
        self.normals: list[np.ndarray] = []  # (3, 3) per triangle: unit shading normals at its corners
        self.material_of: list[int] = []
        self.double_sided: list[bool] = []
        self.materials: list[Material] = []
        self.lights: list[tuple[int, np.ndarray, tuple, tuple]] = []
        self.camera: Camera | None = None

    def material(self, material: Material) -> int:
        self.materials.append(material)
        return len(self.materials) - 1

    def quad(self, corner, edge_u, edge_v, material: Material, double_sided=False, cells=1) -> "SceneBuilder":
        """A parallelogram of cells × cells × 2 triangles; its front face looks along cross(edge_u, edge_v)."""
        corner, edge_u, edge_v = (np.asarray(x, dtype=np.float64) for x in (corner, edge_u, edge_v))
        row = self.material(material)
        for i in range(cells):
            for j in range(cells):
                a = corner + edge_u * (i / cells) + edge_v * (j / cells)
                b, c, d = a + edge_u / cells, a + edge_u / cells + edge_v / cells, a + edge_v / cells
                for tri in ((a, b, c), (a, c, d)):
                    self._add(np.array(tri), None, row, double_sided)
        return self

    def _add(self, triangle, normals, row, double_sided) -> None:
        if normals is None:
            face = np.cross(triangle[1] - triangle[0], triangle[2] - triangle[0])
            normals = np.repeat((face / np.linalg.norm(face))[None], 3, axis=0)
        self.triangles.append(triangle)
        self.normals.append(normals)
        self.material_of.append(row)
        self.double_sided.append(double_sided)

    def box(self, lo, hi, material: Material, cells=1, skip=()) -> "SceneBuilder":
        """An axis-aligned box with outward faces; `skip` names faces to leave open ("-x", "+y", ...)."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        size = hi - lo
        ex, ey, ez = np.diag(size)
        faces = {"-x": (lo, ez, ey), "+x": (lo + ex, ey, ez), "-y": (lo, ex, ez), "+y": (lo + ey, ez, ex),
                 "-z": (lo, ey, ex), "+z": (lo + ez, ex, ey)}
        for name, (corner, u, v) in faces.items():
            if name not in skip:
                self.quad(corner, u, v, material, cells=cells)
        return self

    def sphere(self, centre, radius, material: Material, rings=24, segments=48, inward=False) -> "SceneBuilder":
        """A UV sphere with smooth vertex normals (outward, or inward with the winding flipped)."""
        centre = np.asarray(centre, dtype=np.float64)
        theta = np.linspace(0.0, math.pi, rings + 1)
        phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)
        t, p = np.meshgrid(theta, phi, indexing="ij")
        unit = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=-1)
        row = self.material(material)
        for i in range(rings):
            for j in range(segments):
                a, b, c, d = unit[i, j], unit[i + 1, j], unit[i + 1, j + 1], unit[i, j + 1]
                for tri in ((a, c, b), (a, d, c)):
                    tri = np.array(tri[::-1] if inward else tri)
                    if np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0])) < 1e-12:
                        continue  # the degenerate triangles at the poles
                    self._add(centre + radius * tri, -tri if inward else tri, row, False)
        return self

    def rect_light(self, centre, emit_along, size, radiance) -> "SceneBuilder":
        self.lights.append((RECT, _frame(centre, -np.asarray(emit_along, float)), tuple(radiance), tuple(size)))
        return self

    def sphere_light(self, centre, radius, radiance) -> "SceneBuilder":
        """A sphere light; radius 0 makes a point light whose `radiance` is its intensity."""
        self.lights.append((SPHERE, _frame(centre, (0, 0, 1)), tuple(radiance), (radius, 0.0)))
        return self

    def dome(self, radiance) -> "SceneBuilder":
        self.lights.append((DOME, np.eye(4), tuple(radiance), (0.0, 0.0)))
        return self

    def distant(self, toward, irradiance, half_angle=0.0) -> "SceneBuilder":
        self.lights.append((DISTANT, _frame((0, 0, 0), toward), tuple(irradiance), (half_angle, 0.0)))
        return self

    def look_at(self, eye, target, up=(0, 1, 0), fov_degrees=40.0, near=1e-3) -> "SceneBuilder":
        eye, target, up = (np.asarray(x, dtype=np.float64) for x in (eye, target, up))
        back = eye - target
        back /= np.linalg.norm(back)
        right = np.cross(up, back)
        right /= np.linalg.norm(right)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
        tan_half = math.tan(math.radians(fov_degrees) / 2.0)
        self.camera = Camera(to_world=m, tan_half_x=tan_half, tan_half_y=tan_half, near=near)
        return self

    def build(self, scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> SceneData:
        """The scene, every length multiplied by `scale` and then moved by `offset` (radiance unchanged)."""
        offset = np.asarray(offset, dtype=np.float64)
        tris = np.array(self.triangles).reshape(-1, 3, 3) * scale + offset
        normals = np.array(self.normals).reshape(-1, 3, 3)
        m = self.materials
        lights = [(kind, _moved(to_world, scale, offset), radiance,
                   (size[0] * scale, size[1] * scale) if kind in (RECT, SPHERE) else size)
                  for kind, to_world, radiance, size in self.lights]
        kinds, to_world, radiance, sizes = (list(x) for x in zip(*lights)) if lights else ([], [], [], [])
        camera = self.camera
        moved_camera = Camera(to_world=_moved(camera.to_world, scale, offset), tan_half_x=camera.tan_half_x,
                              tan_half_y=camera.tan_half_y, near=camera.near * scale, far=camera.far * scale)
        return SceneData(
            triangles=tris.astype(np.float32), normals=normals.astype(np.float32),
            material_ids=np.array(self.material_of, np.int32), double_sided=np.array(self.double_sided, bool),
            base_color=np.array([x.base for x in m], np.float32).reshape(-1, 3),
            emission=np.array([x.emission for x in m], np.float32).reshape(-1, 3),
            metallic=np.array([x.metallic for x in m], np.float32),
            roughness=np.array([x.roughness for x in m], np.float32),
            specular_f0=np.array([[x.f0] * 3 for x in m], np.float32).reshape(-1, 3),
            light_kind=np.array(kinds, np.int32), light_to_world=np.array(to_world, np.float64).reshape(-1, 4, 4),
            light_radiance=np.array(radiance, np.float32).reshape(-1, 3),
            light_size=np.array(sizes, np.float32).reshape(-1, 2), camera=moved_camera, meters_per_unit=1.0,
            material_names=[f"material {i}" for i in range(len(m))])


def _frame(origin, z_axis) -> np.ndarray:
    z = np.asarray(z_axis, dtype=np.float64)
    z /= np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, origin
    return m


def _moved(to_world: np.ndarray, scale: float, offset: np.ndarray) -> np.ndarray:
    m = np.array(to_world, dtype=np.float64)
    m[:3, 3] = m[:3, 3] * scale + offset
    return m


# --- rendering -------------------------------------------------------------------------------------------------
@dataclass
class Render:
    image: np.ndarray  # (h, w, 3) float64 mean radiance
    half_difference: np.ndarray  # (h, w, 3): (mean of even samples − mean of odd samples) / 2, a noise sample
    nonfinite: int  # paths the tracer zeroed plus pixels that are not finite
    warnings: list[str]
    rays: int
    seconds: float

    def standard_error(self, mask: np.ndarray | None = None) -> float:
        """Standard error of the mean of the image (or of the pixels in `mask`), from the even/odd halves."""
        diff = self.half_difference if mask is None else self.half_difference[mask]
        return float(np.sqrt((diff ** 2).sum()) / diff.size)


def render(scene: SceneData, size=(16, 16), spp=32, max_depth=6, seed=0, strategy="mis") -> Render:
    width, height = size
    tracer = PathTracer(scene, RenderSettings(width, height, spp, max_depth, seed), strategy=strategy)
    start = time.perf_counter()
    result = tracer.trace(WorkUnit(0, 0, 0, 0, width, height, 0, spp))
    even = result.even.astype(np.float64) / math.ceil(spp / 2)
    odd = result.odd.astype(np.float64) / max(spp // 2, 1)
    image = result.sums.astype(np.float64) / spp
    nonfinite = tracer.nonfinite_paths + int((~np.isfinite(image)).any(axis=2).sum())
    return Render(image, 0.5 * (even - odd), nonfinite, list(tracer.warnings), result.rays,
                  time.perf_counter() - start)


# --- the cases -------------------------------------------------------------------------------------------------
@dataclass
class CaseResult:
    name: str
    nonfinite: int = 0
    checks: dict[str, bool] = field(default_factory=dict)
    details: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return self.nonfinite == 0 and all(self.checks.values())

    def check(self, what: str, ok: bool, detail: str = "") -> None:
        self.checks[what] = bool(ok)
        if detail:
            self.details.append(f"{what}: {detail}")

    def add(self, r: Render) -> Render:
        self.nonfinite += r.nonfinite
        return r

    def report(self) -> str:
        lines = [f"{self.name}: {'pass' if self.passed else 'FAIL'} (NaN/Inf: {self.nonfinite})"]
        lines += [f"  [{'ok' if ok else 'FAILED'}] {what}" for what, ok in self.checks.items()]
        lines += [f"    {d}" for d in self.details]
        return "\n".join(lines)


def mirror_caustic() -> CaseResult:
    """A light inside an open-topped lampshade lights the floor only by way of a mirror above it: the caustic
    path light → mirror → floor cannot be found from the camera. Expected: finite images, and a warning for the
    point light (a small sphere light is found by BSDF sampling, only noisily); no warning without the mirror."""
    case = CaseResult("mirror caustic")

    def scene(light, mirror=True):
        b = SceneBuilder()
        b.quad((-3, 0, 3), (6, 0, 0), (0, 0, -6), Material(base=(0.7, 0.7, 0.7)))  # floor, facing +y
        b.box((-0.3, 0.0, -0.3), (0.3, 0.6, 0.3), Material(base=(0.5, 0.5, 0.5)), skip=("+y",))  # lampshade
        b.quad((-2, 2.5, -2), (4, 0, 0), (0, 0, 4), MIRROR if mirror else Material())  # facing −y
        light(b)
        return b.look_at((0, 1.8, 4.5), (0, 0, 0), fov_degrees=50).build()

    def point(b):
        b.sphere_light((0, 0.4, 0), 0.0, (50, 50, 50))

    def small(b):
        b.sphere_light((0, 0.4, 0), 0.02, (4e3, 4e3, 4e3))

    with_point = case.add(render(scene(point), spp=32))
    with_small = case.add(render(scene(small), spp=32))
    without_mirror = case.add(render(scene(point, mirror=False), spp=8))
    case.check("images are finite", np.isfinite(with_point.image).all() and np.isfinite(with_small.image).all())
    case.check("the renderer warns that caustics from the point light are missed",
               any("caustic" in w for w in with_point.warnings), "; ".join(with_point.warnings) or "no warning")
    case.check("no caustic warning without a mirror", not without_mirror.warnings, "; ".join(without_mirror.warnings))
    return case


def tiny_bright_light() -> CaseResult:
    """Veach's test: a glossy and a diffuse plate under a tiny, very bright sphere light and a large dim rect
    light. Light sampling fails where the glossy plate reflects the big light, BSDF sampling where the diffuse
    plate is lit by the tiny one. Expected: the three strategies agree on the mean, and MIS has the lowest
    variance or nearly."""
    case = CaseResult("tiny bright light")
    b = SceneBuilder()
    # The glossy plate in front shows the lights' reflections; the diffuse plate behind lies under them.
    b.quad((-2, 0, 1), (4, 0, 0), (0, 0, -2), Material(base=(1, 1, 1), metallic=1.0, roughness=0.2))
    b.quad((-2, 0, -1), (4, 0, 0), (0, 0, -2), Material(base=(0.8, 0.8, 0.8)))
    b.sphere_light((-0.6, 1.0, -1.5), 0.1, (2e3, 2e3, 2e3))
    b.rect_light((0.6, 1.0, -1.5), (0, -1, 0), (1.0, 1.0), (4, 4, 4))
    scene = b.look_at((0, 2.2, 2.2), (0, 0, -0.5), fov_degrees=50).build()
    size, spp, seeds = (24, 16), 16, range(16)
    # Pixels that see a light directly are noisy alike under every strategy (the camera ray finds it): leave
    # them out of the comparison.
    direct = sum(case.add(render(scene, size, spp, max_depth=1, seed=seed)).image for seed in seeds)
    indirect = direct.max(axis=2) == 0
    stats = {}
    for strategy in ("mis", "light", "bsdf"):
        # Independent renders (seeds) give each pixel's variance; the tiny light (1/20 of the plates' width,
        # 500 times the big light's radiance) is just large enough that BSDF sampling hits it hundreds of times,
        # so that its variance is measured rather than missed.
        runs = np.stack([case.add(render(scene, size, spp, seed=seed, strategy=strategy)).image
                         for seed in seeds])
        seen = runs[:, indirect]
        stats[strategy] = (seen.mean(), seen.mean(axis=(1, 2)).std(ddof=1) / math.sqrt(len(runs)),
                           runs.var(axis=0, ddof=1)[indirect].mean())
    mean_mis, se_mis, var_mis = stats["mis"]
    for strategy in ("light", "bsdf"):
        mean, se, _ = stats[strategy]
        case.check(f"{strategy} sampling agrees with MIS on the mean",
                   abs(mean - mean_mis) < 4 * math.hypot(se, se_mis),
                   f"{mean:.4f} ± {se:.4f} against {mean_mis:.4f} ± {se_mis:.4f}")
    best_single = min(stats["light"][2], stats["bsdf"][2])
    case.check("MIS has the lowest variance or near it", var_mis <= 1.2 * best_single,
               f"per-pixel variance over {int(indirect.sum())} pixels that see no light directly: "
               + ", ".join(f"{s} {v[2]:.4g}" for s, v in stats.items()))
    return case


def ggx_grazing_furnace() -> CaseResult:
    """Spheres of F0 = 1 metal at roughness 0, 0.5 and 1, and of white plastic, in a white dome of radiance 1.
    Every pixel is the sphere's albedo toward the camera, grazing at the silhouette. Expected: nowhere above 1
    (the furnace's bound); a near-mirror close to 1; the background exactly 1."""
    case = CaseResult("GGX grazing furnace")
    materials = {"metal roughness 0": Material(base=(1, 1, 1), metallic=1.0, roughness=0.0),
                 "metal roughness 0.5": Material(base=(1, 1, 1), metallic=1.0, roughness=0.5),
                 "metal roughness 1": Material(base=(1, 1, 1), metallic=1.0, roughness=1.0),
                 "white plastic roughness 0.2": Material(base=(1, 1, 1), roughness=0.2, f0=0.04)}
    size = (32, 32)
    eye, radius = np.array([0.0, 0.0, 4.0]), 1.0
    b = SceneBuilder().look_at(eye, (0, 0, 0), fov_degrees=35)
    impact = _impact_parameter(b.camera, size, radius / np.linalg.norm(eye))
    core, rim, sky = impact < 0.7, (impact > 0.9) & (impact < 0.97), impact > 1.05
    for name, material in materials.items():
        scene = SceneBuilder().sphere((0, 0, 0), radius, material, rings=48, segments=96).dome((1, 1, 1))
        scene.camera = b.camera
        r = case.add(render(scene.build(), size, spp=64, max_depth=-1))
        for label, mask in (("centre", core), ("grazing rim", rim)):
            mean, se = r.image[mask].mean(), r.standard_error(mask)
            case.check(f"{name}: {label} at most 1", mean <= 1.0 + 4 * se + 1e-6, f"{mean:.4f} ± {se:.4f}")
        case.check(f"{name}: background exactly 1", np.all(np.abs(r.image[sky] - 1.0) < 1e-6))
        if name == "metal roughness 0":
            case.check("the near-mirror keeps its energy", r.image[core].mean() > 0.97, f"{r.image[core].mean():.4f}")
    return case


def _impact_parameter(camera: Camera, size, sin_limb: float) -> np.ndarray:
    """Per pixel centre, the angle of its ray from the camera axis over the angle the sphere subtends."""
    width, height = size
    x = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * camera.tan_half_x
    y = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * camera.tan_half_y
    gx, gy = np.meshgrid(x, y)
    sin_ray = np.sqrt(gx ** 2 + gy ** 2) / np.sqrt(1 + gx ** 2 + gy ** 2)
    return sin_ray / sin_limb


def coplanar_and_touching() -> CaseResult:
    """Two closed boxes that touch along a wall (two coplanar faces, tessellated differently), a light in one;
    and a sealed box whose wall is doubled by a coplanar overlapping face. Expected: exactly no light in the
    dark box or outside the sealed one; the lit box is lit; a coplanar duplicate of a wall changes nothing."""
    case = CaseResult("coplanar faces and touching boxes")
    grey = Material(base=(0.7, 0.7, 0.7))

    def touching(camera_in_dark: bool) -> SceneData:
        b = SceneBuilder()
        b.box((0, 0, 0), (1, 1, 1), grey, cells=1).box((1, 0, 0), (2, 1, 1), grey, cells=5)
        b.sphere_light((0.5, 0.5, 0.5), 0.1, (20, 20, 20)).rect_light((0.5, 0.99, 0.5), (0, -1, 0), (0.4, 0.4),
                                                                      (5, 5, 5))
        b.quad((0.2, 0.3, 0.2), (0.3, 0, 0), (0, 0.3, 0), Material(emission=(3, 3, 3)), double_sided=True)
        if camera_in_dark:
            b.look_at((1.95, 0.5, 0.5), (1.0, 0.5, 0.5), fov_degrees=100)
        else:
            b.look_at((0.05, 0.5, 0.5), (1.0, 0.5, 0.5), fov_degrees=100)
        return b.build()

    dark = case.add(render(touching(True), spp=64))
    lit = case.add(render(touching(False), spp=16))
    case.check("the dark box is exactly dark", dark.image.max() == 0.0, f"max {dark.image.max():.3g}")
    case.check("the lit box is lit", lit.image.min() > 0.0, f"min {lit.image.min():.3g}")

    def sealed(duplicate: bool, camera_outside: bool) -> SceneData:
        b = SceneBuilder().box((-1, 0, -1), (1, 2, 1), grey, cells=3)
        if duplicate:  # the same wall again, overlapping, other winding and tessellation
            b.quad((-1, 0, -1), (0, 2, 0), (0, 0, 2), grey, cells=2)
        b.sphere_light((0, 1, 0), 0.2, (10, 10, 10))
        if camera_outside:
            b.quad((-4, 0, 4), (8, 0, 0), (0, 0, -8), grey).dome((0, 0, 0))  # a floor the box stands on
            b.look_at((-3, 2.5, 3), (0, 1, 0), fov_degrees=50)
        else:
            b.look_at((0.8, 1.0, 0.0), (-1, 1, 0), fov_degrees=90)
        return b.build()

    outside = case.add(render(sealed(True, True), spp=32))
    case.check("nothing leaks out of a box with a doubled wall", outside.image.max() == 0.0,
               f"max {outside.image.max():.3g}")
    single = case.add(render(sealed(False, False), spp=64, seed=4))
    doubled = case.add(render(sealed(True, False), spp=64, seed=4))
    difference = abs(doubled.image.mean() / single.image.mean() - 1.0)
    se = math.hypot(single.standard_error(), doubled.standard_error()) / single.image.mean()
    case.check("a coplanar duplicate wall renders like the single wall", difference < 4 * se + 0.01,
               f"relative difference {difference:.4f}, noise {se:.4f}")
    return case


def _cornell_like() -> SceneBuilder:
    b = SceneBuilder()
    b.box((-1, 0, -1), (1, 2, 1), Material(base=(0.75, 0.75, 0.75)), skip=("+z",))
    b.quad((-1, 0, 1), (0, 0, -2), (0, 2, 0), Material(base=(0.7, 0.1, 0.1)))  # red −x wall, inside face
    b.box((-0.6, 0, -0.5), (0.0, 1.1, 0.1), Material(base=(0.6, 0.6, 0.6), roughness=0.3, f0=0.04))
    b.sphere((0.45, 0.35, 0.2), 0.35, Material(base=(0.9, 0.9, 0.9), metallic=1.0, roughness=0.25))
    b.rect_light((0, 1.98, 0), (0, -1, 0), (0.6, 0.6), (15, 15, 15))
    b.quad((-0.15, 1.97, -0.9), (0.3, 0, 0), (0, 0, 0.3), Material(emission=(4, 3, 2)))  # emissive, facing −y
    return b.look_at((0, 1, 3.4), (0, 1, 0), fov_degrees=40, near=0.01)


def scale_and_offset() -> CaseResult:
    """A Cornell-like room at scales 1e-4 to 1e5 and far from the origin (up to 1000 times its size). Expected:
    with the same seed, the same paths, so images nearly identical to scale 1 at the origin (float32 geometry
    differs only by rounding)."""
    case = CaseResult("scene scale and offset")
    b = _cornell_like()
    size, spp = (24, 24), 16
    reference = case.add(render(b.build(), size, spp, seed=7))
    extent = b.build().extent
    variants = {"scale 1e-4": dict(scale=1e-4), "scale 1e5": dict(scale=1e5),
                "scale 1e3, 1e5 from the origin": dict(scale=1e3, offset=(1e5, 1e5, -1e5)),
                "1000 sizes from the origin": dict(offset=(1e3 * extent, -1e3 * extent, 1e3 * extent))}
    for name, transform in variants.items():
        r = case.add(render(b.build(**transform), size, spp, seed=7))
        mean_ratio = r.image.mean() / reference.image.mean()
        rel_mse = float(np.mean((r.image - reference.image) ** 2 / (reference.image ** 2 + 1e-2)))
        case.check(f"{name}: same mean and pixels", abs(mean_ratio - 1) < 0.005 and rel_mse < 1e-3,
                   f"mean ratio {mean_ratio:.5f}, relMSE {rel_mse:.2e}")
    return case


def light_sealed_in_box() -> CaseResult:
    """A closed, finely tessellated box standing on a floor holds a rect, a sphere, a point and an emissive
    double-sided triangle light. Expected: exactly zero everywhere outside."""
    case = CaseResult("light sealed in a box")
    b = SceneBuilder()
    b.quad((-4, 0, 4), (8, 0, 0), (0, 0, -8), Material())
    b.box((-1, 0, -1), (1, 2, 1), Material(base=(0.9, 0.9, 0.9)), cells=4)
    b.rect_light((0, 1.9, 0), (0, -1, 0), (1, 1), (30, 30, 30)).sphere_light((0.5, 0.5, 0.5), 0.3, (10, 10, 10))
    b.sphere_light((-0.5, 0.5, -0.5), 0.0, (100, 100, 100))
    b.quad((-0.5, 1.0, 0.5), (0.5, 0, 0), (0, 0.5, 0), Material(emission=(20, 20, 20)), double_sided=True)
    b.look_at((-3, 3, 4), (0, 1, 0), fov_degrees=60)
    r = case.add(render(b.build(), (32, 32), spp=32))
    case.check("exactly zero outside", r.image.max() == 0.0, f"max {r.image.max():.3g}")
    return case


def very_deep_paths() -> CaseResult:
    """A closed box of albedo-1 white and F0-1 mirror walls with a light inside, at max depth 1000 and −1
    (unbounded). Expected: both terminate (Russian roulette caps survival), finite, and agree."""
    case = CaseResult("very large max depth")
    b = SceneBuilder()
    b.box((-1, 0, -1), (1, 2, 1), Material(base=(1, 1, 1)), skip=("-x",))
    b.quad((-1, 0, 1), (0, 0, -2), (0, 2, 0), MIRROR)
    b.sphere_light((0, 1.5, 0), 0.1, (5, 5, 5))
    scene = b.look_at((0.5, 1, 0.9), (-1, 1, -1), fov_degrees=80).build()
    size, spp = (12, 12), 16
    renders = {depth: case.add(render(scene, size, spp, max_depth=depth, seed=2)) for depth in (1000, -1)}
    for depth, r in renders.items():
        case.check(f"max depth {depth}: terminates with a finite image", np.isfinite(r.image).all(),
                   f"{r.rays} rays for {size[0] * size[1] * spp} paths in {r.seconds:.2f} s")
    case.check("max depth 1000 and unbounded agree", np.allclose(renders[1000].image, renders[-1].image, rtol=1e-3))
    return case


def camera_inside_object() -> CaseResult:
    """A camera inside a closed sphere lit from outside, and inside a single-sided emissive sphere. Expected:
    finite and exactly black (the closed object blocks everything; back faces do not emit)."""
    case = CaseResult("camera inside an object")
    outside_light = (SceneBuilder().sphere((0, 0, 0), 1.0, Material(base=(0.8, 0.8, 0.8))).dome((1, 1, 1))
                     .rect_light((0, 3, 0), (0, -1, 0), (1, 1), (10, 10, 10))
                     .look_at((0.2, 0.1, 0.3), (0, 0, -1), fov_degrees=90).build())
    r = case.add(render(outside_light, spp=32))
    case.check("inside a closed sphere lit from outside: black", r.image.max() == 0.0, f"max {r.image.max():.3g}")
    glowing = (SceneBuilder().sphere((0, 0, 0), 1.0, Material(base=(0.8, 0.8, 0.8), emission=(5, 5, 5)))
               .look_at((0.2, 0.1, 0.3), (0, 0, -1), fov_degrees=90).build())
    r = case.add(render(glowing, spp=32))
    case.check("inside an outward-emitting sphere: black", r.image.max() == 0.0, f"max {r.image.max():.3g}")
    return case


def emissive_back_faces() -> CaseResult:
    """A black emissive quad between two diffuse screens, seen directly and by what it lights directly on either
    side. Expected: single-sided, zero from behind (directly and on the rear screen); double-sided, equal both
    sides."""
    case = CaseResult("emissive back faces")
    radiance = 4.0

    def scene(double_sided: bool, front: bool, look_at_light: bool) -> SceneData:
        b = SceneBuilder()
        b.quad((-0.25, -0.25, 0), (0.5, 0, 0), (0, 0.5, 0), Material(base=(0, 0, 0), emission=(radiance,) * 3),
               double_sided)
        b.quad((-2, -2, 1), (0, 4, 0), (4, 0, 0), Material())  # screen at z = 1, facing −z
        b.quad((-2, -2, -1), (4, 0, 0), (0, 4, 0), Material())  # screen at z = −1, facing +z
        side = 1.0 if front else -1.0
        if look_at_light:
            b.look_at((0, 0, 0.5 * side), (0, 0, 0), fov_degrees=20)
        else:
            b.look_at((0, 0, 0.5 * side), (0, 0, 2 * side), fov_degrees=60)
        return b.build()

    for double_sided in (False, True):
        label = "double-sided" if double_sided else "single-sided"
        # Direct light only (max depth 2): light bouncing round the emitter's edges would reach the rear screen.
        seen = {front: case.add(render(scene(double_sided, front, True), (8, 8), spp=4)).image for front in (1, 0)}
        lit = {front: case.add(render(scene(double_sided, front, False), (16, 16), spp=64, max_depth=2, seed=9))
               for front in (1, 0)}
        case.check(f"{label}: the front face shows its radiance", np.allclose(seen[1], radiance, rtol=1e-6))
        front_light, back_light = lit[1].image.mean(), lit[0].image.mean()
        if double_sided:
            case.check(f"{label}: the back face shows its radiance", np.allclose(seen[0], radiance, rtol=1e-6))
            se = math.hypot(lit[1].standard_error(), lit[0].standard_error())
            case.check(f"{label}: both screens equally lit",
                       abs(front_light - back_light) < 4 * se + 1e-3 * front_light,
                       f"{front_light:.4f} and {back_light:.4f} ± {se:.4f}")
        else:
            case.check(f"{label}: the back face is black", seen[0].max() == 0.0)
            case.check(f"{label}: the screen behind is black, the one in front lit",
                       back_light == 0.0 and front_light > 0.0, f"{front_light:.4f} and {back_light:.4g}")
    return case


CASES: dict[str, Callable[[], CaseResult]] = {
    "mirror_caustic": mirror_caustic,
    "tiny_bright_light": tiny_bright_light,
    "ggx_grazing_furnace": ggx_grazing_furnace,
    "coplanar_and_touching": coplanar_and_touching,
    "scale_and_offset": scale_and_offset,
    "light_sealed_in_box": light_sealed_in_box,
    "very_deep_paths": very_deep_paths,
    "camera_inside_object": camera_inside_object,
    "emissive_back_faces": emissive_back_faces,
}


def main(argv: list[str]) -> int:
    names = argv or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        print(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}", file=sys.stderr)
        return 2
    results = []
    for name in names:
        start = time.perf_counter()
        result = CASES[name]()
        results.append(result)
        print(result.report(), f"({time.perf_counter() - start:.1f} s)", flush=True)
    total_nonfinite = sum(r.nonfinite for r in results)
    failed = [r.name for r in results if not r.passed]
    print(f"\n{len(results) - len(failed)} of {len(results)} cases pass; NaN/Inf count {total_nonfinite} (target 0)"
          + (f"; failing: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
