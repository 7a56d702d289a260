"""Anchors for the paper's scenes: Mitsuba 3 and Blender Cycles rendering the same flattened arrays as Troupe.

    .venv/bin/python benchmarks/scene_anchors.py --scene office|soda|conference|all --spp N \
        [--resolution 640x480] [--max-depth 6] [--seed 0] [--reference-spp 1024] --json OUT

`anchors.py` renders the Cornell box from its Mitsuba XML. Here every renderer starts from one `SceneData`, the
flat arrays that `load_usd` makes of `scenes/<name>.usdc` and that Troupe traces, so that a difference between the
images is a difference between the renderers, not between two conversions of a scene:

- `mitsuba_scene_dict` builds a `mi.load_dict` scene (variant `llvm_ad_rgb`, `path` integrator, independent
  sampler, box filter), `build_cycles_scene` a bpy 5 scene for Cycles on the CPU with anchors.py's settings.
- Geometry: one mesh per material (the emissive triangles of a material split by `doubleSided`), positions as
  given, vertex normals where any of its triangles is smooth (a flat triangle's corners get its face normal,
  which shades it flat); emissive meshes stay flat, as Troupe decides which side emits by the face normal.
- Materials: see `material_model` for the mapping of Troupe's UsdPreviewSurface subset and its known mismatches.
  Troupe shades both sides of every triangle, so Mitsuba's BSDFs are wrapped in `twosided` (Cycles' closures are
  two-sided already).
- Emission: emissiveColor is radiance in all three (Mitsuba `area` radiance, Cycles Emission colour × strength 1),
  from the front face only unless the triangle is double-sided (Cycles: a Backfacing mask as in anchors.py;
  Mitsuba, whose `area` emitter has no two-sided option: a second copy with the winding reversed, a hair behind).
- UsdLux lights (none in the paper's scenes): `mitsuba_lights` and `cycles_lights`. The camera: `film_tangents`.

The benchmark (`main`) renders each scene with Troupe (LocalEngine, one actor per core), Mitsuba and Cycles (each
in a fresh process of its own: Mitsuba and bpy each bring an LLVM, and bpy its own USD, so the workers read the
arrays from an .npz and never import pxr), checks each anchor's channel means against Troupe's (`check_means`,
`MEAN_TOLERANCE`) and refuses to report the speed of an anchor that fails, and reports per renderer:

- paths per CPU-second: width × height × spp over the CPU time (all threads; for Troupe its workers' and the
  master's) of the render alone at --spp, after an untimed warm-up render, with threads = this machine's cores
  (`speed.machine()`, which also names the CPU). Mitsuba: `mi.render` on the loaded scene; Cycles:
  `bpy.ops.render.render` (scene sync and BVH build included, as in anchors.py: a fraction of a second here);
  Troupe: `LocalEngine.render` on warm actors;
- the channel means and their ratio to the Troupe reference's means;
- the CPU seconds to relMSE 1e-2 (`anchors.relative_mse`, ε = 1e-2): renders at spp/8, spp/4, spp/2 and spp,
  log-log interpolated where they cross 1e-2, else extrapolated as relMSE ∝ 1/t from the nearest (noted). Each
  renderer uses its own default sampler (Troupe: Sobol points; Mitsuba: independent; Cycles: its Sobol).

The reference is Troupe's own image of the scene at --reference-spp (1024) on all cores with a seed of its own,
cached under ~/.cache/troupe/scene_anchors (--cache). Its own noise rides on every relMSE measured against it;
the report gives an estimate from its half-buffers (an overestimate with Sobol points, whose halves are
negatively correlated), about 1e-3 for the office at 640×480 and less for the others, so the times to 1e-2 are
slight overestimates, alike for every renderer.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCHMARKS))
import anchors  # noqa: E402

SCENES = ("office", "soda", "conference")
RENDERERS = ("troupe", "mitsuba", "cycles")
ANCHORS = ("mitsuba", "cycles")
# Troupe's `RenderSettings` seed of the reference: not the measured renders' seed, whose Sobol points (the
# reference's first samples) would otherwise be shared with the reference.
REFERENCE_SEED = 1_000_003
ERROR_TARGET = 1e-2
# |anchor mean / Troupe mean − 1| above which an anchor is taken to render a different scene. The models differ
# by at most 1.2 % on these scenes (`material_model`: Mitsuba within 0.4 %, Cycles within 1.2 %, at 80×60 and
# 512 spp); the rest is room for the noise of a low-spp mean (at 32×24 and 1024 spp a mean still varies by
# 0.2–0.5 %; at 640×480 and 8 spp by under 0.3 %). It catches what a conversion error does: emission off by a
# factor (doubled: +98 %; 6 % too bright: +5 %, tests/test_scene_anchors.py), a wrong field of view, a BSDF that
# is black from behind or a colour-space mix-up. It cannot tell max_depth 6 from 5 or 7 (0.5–3.5 % on these
# scenes); tests/test_anchors.py pins Cycles' bounce mapping on the Cornell box.
MEAN_TOLERANCE = 0.03


# --- the scene's arrays, across processes ----------------------------------------------------------------------------

def load_scene(name: str):
    """The SceneData that Troupe renders for a scene in scenes/ (or a USD path)."""
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes.catalog import scene_path

    return load_usd(scene_path(name))


def save_arrays(scene, path: str | Path) -> Path:
    """Write a SceneData as one .npz (arrays, and its plain values as JSON) for a worker process."""
    arrays, meta = scene.to_arrays()
    np.savez(path, __meta__=np.array(json.dumps(meta)), **arrays)
    return Path(path)


def load_arrays(path: str | Path):
    """The SceneData that `save_arrays` wrote; imports numpy and scene_data only (no pxr, no tracer)."""
    from troupe.backend.scene.scene_data import SceneData

    with np.load(path) as data:
        meta = json.loads(str(data["__meta__"]))
        arrays = {key: data[key] for key in data.files if key != "__meta__"}
    return SceneData.from_arrays(arrays, meta)


# --- materials -------------------------------------------------------------------------------------------------------

def ior_from_f0(f0: float) -> float:
    """The dielectric IOR whose normal-incidence Fresnel reflectance is f0 (the inverse of ((n−1)/(n+1))²)."""
    root = math.sqrt(min(max(f0, 0.0), 0.999))
    return (1.0 + root) / (1.0 - root)


@dataclass
class MaterialModel:
    """One Troupe material as the anchors render it.

    kind: "diffuse" (no specular lobe), "plastic" (a Lambertian base under a dielectric GGX coat), "metal" (the
    GGX lobe alone with a Schlick Fresnel of F0 = base colour), "blend" (metallic between 0 and 1: the plastic
    and the metal mixed by `metallic`) or "sheet" (thin glass: `ior`, and `tint` its colour per pass)."""

    kind: str
    base: tuple[float, float, float]  # the plastic's diffuse albedo (diffuseColor; not yet × (1 − metallic))
    f0: tuple[float, float, float]  # the dielectric coat's normal-incidence reflectance
    ior: float  # the coat's IOR: from the largest channel of f0
    tint: tuple[float, float, float]  # f0 / F0(ior), each ≤ 1: the colour of the coat's reflection
    metallic: float  # the metal lobe's share; its F0 is `base`
    roughness: float  # perceptual, as given
    alpha: float  # GGX alpha = roughness², at least MIN_ALPHA, as in Troupe


# Troupe's smallest GGX alpha (backend/render/bsdfs/ggx.py, copied: the workers must not import the tracer's
# numba kernels next to Mitsuba's LLVM): smoother lobes are rendered at this alpha.
MIN_ALPHA = 1e-3


def material_model(scene, m: int) -> MaterialModel:
    """How material row `m` of a SceneData maps onto the anchors' BSDFs.

    Troupe (backend/render/bsdfs/surface.py): f = (1 − metallic) · base/π · (1 − F(θi))(1 − F(θo)) / ((1 − F0) ·
    20/21) + GGX(alpha = roughness²) with a Schlick Fresnel of F0 = f0 (1 − metallic) + base · metallic, where F is
    the Schlick Fresnel of the dielectric f0: the base's directional albedo is exactly base · (1 − F(θo)).

    - No specular lobe (f0 = 0, metallic 0): Mitsuba `diffuse`, Cycles Diffuse BSDF (roughness 0): Lambertian, as
      Troupe is exactly.
    - metallic 0 (every material of the paper's scenes): Mitsuba `roughplastic` (GGX, visible-normal sampling,
      nonlinear off), the same layering: a Lambertian base seen through a dielectric interface, with the same
      single-scattering GGX lobe on top, the exact dielectric Fresnel of η in place of Schlick's. Its diffuse
      part is normalised by 1/(η²(1 − F_dr,int)) with a single-scattering rough F_dr,int, which loses energy as
      alpha grows (5 % short of Troupe's albedo at alpha 0.07, 16 % at 0.16), so `mitsuba_bsdf` scales its
      diffuse reflectance to give Troupe's albedo base · (1 − f0) at normal incidence; the angular shape, t(θo)
      against 1 − Schlick(θo), stays Mitsuba's. `principled` is further away: its diffuse lobe is Disney's (a
      retro-reflective term and a Fresnel factor that do not depend on F0; +2 % at normal incidence, +14 % at
      75° for the soda shop's floor), and its `specular` cannot express F0 above 0.08, which 18 of the
      three scenes' materials have (chrome: 0.8); `roughconductor` has no diffuse lobe. Cycles: Principled BSDF,
      single-scattering GGX, IOR from f0 and Specular IOR Level 0.5 (the exporter's mapping, addon/export.py,
      inverted), Specular Tint = f0 / F0(IOR); its diffuse under the specular layer is scaled by that layer's
      albedo, which at normal incidence comes out as Troupe's.
    - Coloured f0 (polished brass): η comes from the largest channel and `specular_reflectance` / Specular Tint
      is f0 / F0(η) ≤ 1, so F0 matches per channel while the Fresnel curve of the weaker channels rises to that
      ratio, not to 1, at grazing angles (Cycles: −1.5 % and −2.4 % in green and blue on a dome-lit floor).
    - metallic 1: Mitsuba `principled` with metallic 1, whose lobe is then exactly GGX with a Schlick Fresnel of
      F0 = base colour, as Troupe's; Cycles Principled metallic 1 with Specular Tint white (its F82-tint Fresnel
      reduces to Schlick's). 0 < metallic < 1: Mitsuba `blendbsdf` of the two by metallic, which is Troupe's sum
      exactly; Cycles' Principled blends the same way, but its Specular Tint must then serve both the coat's
      colour and the metal's F82 tint: a coloured coat on a partly metallic surface is not matched.
    - Thin glass (troupe:thinWalled at opacity 0: the paper scenes' windows, glasses and clear plastic): Mitsuba
      `thindielectric` of the same IOR, its reflectance and transmittance scaled to Troupe's sheet's at normal
      incidence (Mitsuba's sheet is clear, R = 2r / (1 + r), where Troupe's absorbs inside, the more the longer an
      oblique pass, so the two part at other angles by the tint's share: under 1 % for the panes, whose tint is
      0.96); Cycles (5.0, which has no Thin Wall yet) the same sheet built of nodes: the exact Fresnel r of the
      IOR at the cosine of the shading normal, R and T of the series (bsdfs/thin_dielectric.py) per colour with the
      tint over the oblique pass's length, a sharp Glossy BSDF of colour R plus a Transparent BSDF of colour T
      (whose light Cycles' shadow rays also let through, as Troupe's do). Mitsuba counts a crossing as a bounce;
      Troupe and Cycles do not.
    - Measured on a dome-lit grey floor seen from above (32×24, 256 spp; tests/test_scene_anchors.py), the
      anchors' means are within 0.1 % of Troupe's for a rough and a smooth plastic, a metal and a half-metal.
      What still differs: Fresnel forms away from normal incidence (Schlick's against the exact one), and
      Mitsuba's and Cycles' acceptance of directions below the geometric surface where the shading normal
      allows them (Troupe rejects them). On the paper's scenes (80×60, 512 spp) these leave Mitsuba within
      0.4 % of Troupe's channel means and Cycles within 1.2 % (the office's red).
    """
    base = tuple(float(v) for v in scene.base_color[m])
    f0 = tuple(float(v) for v in scene.specular_f0[m])
    transmission = 0.0 if scene.transmission is None else float(scene.transmission[m])
    if transmission > 0.0:
        thin = scene.thin_walled is not None and bool(scene.thin_walled[m])
        if not thin or transmission < 1.0:
            raise ValueError(f"material {m}: only thin glass of opacity 0 is converted (transmission "
                             f"{transmission}, thin-walled {thin})")
        return MaterialModel("sheet", base, f0, float(scene.ior[m]),
                             tuple(float(v) for v in scene.transmission_color[m]), 0.0, 0.0, MIN_ALPHA)
    metallic = float(np.clip(scene.metallic[m], 0.0, 1.0))
    roughness = float(scene.roughness[m])
    alpha = max(roughness * roughness, MIN_ALPHA)
    f0_max = max(f0)
    ior = ior_from_f0(f0_max) if f0_max > 0 else 1.5
    f0_of_ior = ((ior - 1.0) / (ior + 1.0)) ** 2
    tint = tuple(min(c / f0_of_ior, 1.0) if f0_max > 0 else 1.0 for c in f0)
    if metallic <= 0.0:
        kind = "diffuse" if f0_max <= 0.0 else "plastic"
    elif metallic >= 1.0:
        kind = "metal"
    else:
        kind = "blend"
    return MaterialModel(kind, base, f0, ior, tint, metallic, roughness, alpha)


# --- geometry ------------------------------------------------------------------------------------------------------

@dataclass
class MeshGroup:
    """Triangles of one material (and, for an emitting material, of one sidedness)."""

    name: str
    material: int
    triangles: np.ndarray  # (T, 3, 3) float32
    normals: np.ndarray | None  # (T, 3, 3) float32 per corner, or None: flat
    emission: tuple[float, float, float] | None  # radiance, None when the material does not emit
    double_sided: bool


def face_normals(triangles: np.ndarray) -> np.ndarray:
    tri = triangles.astype(np.float64)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1)
    return cross / np.where(length > 0, length, 1.0)[:, None]


def smooth_triangles(scene) -> np.ndarray:
    """(T,) bool: triangles whose corner normals are not all the face normal (as the tracer decides)."""
    if len(scene.triangles) == 0:
        return np.zeros(0, bool)
    cosines = np.einsum("tvk,tk->tv", scene.normals.astype(np.float64), face_normals(scene.triangles))
    return cosines.min(axis=1) < 1.0 - 1e-6


def mesh_groups(scene) -> list[MeshGroup]:
    """The scene's triangles as one mesh per material; an emitting material's split by sidedness."""
    smooth = smooth_triangles(scene)
    emitting = scene.emission.max(axis=1) > 0
    groups = []
    for m in np.unique(scene.material_ids):
        name = scene.material_names[m].rsplit("/", 1)[-1] if m < len(scene.material_names) else f"material_{m}"
        in_material = scene.material_ids == m
        sides = [True, False] if emitting[m] else [None]
        for side in sides:
            ids = np.flatnonzero(in_material if side is None else in_material & (scene.double_sided == side))
            if len(ids) == 0:
                continue
            triangles = np.ascontiguousarray(scene.triangles[ids], np.float32)
            normals = None
            if smooth[ids].any() and not emitting[m]:
                normals = np.ascontiguousarray(scene.normals[ids], np.float32).copy()
                flat = ~smooth[ids]
                normals[flat] = face_normals(triangles[flat])[:, None, :].astype(np.float32)
            suffix = "" if side is None else ("_double" if side else "_single")
            groups.append(MeshGroup(f"{m:03d}_{name}{suffix}", int(m), triangles, normals,
                                    tuple(float(v) for v in scene.emission[m]) if emitting[m] else None,
                                    bool(side)))
    return groups


# --- camera ----------------------------------------------------------------------------------------------------------

def film_tangents(camera, width: int, height: int) -> tuple[float, float]:
    """tan of half the horizontal and vertical field of view at this resolution, as backend/render/camera.py
    conforms the aperture: the axis that is too narrow for the image's aspect is widened."""
    tan_x, tan_y = camera.tan_half_x, camera.tan_half_y
    if width / height > tan_x / tan_y:
        tan_x = tan_y * width / height
    else:
        tan_y = tan_x * height / width
    return tan_x, tan_y


def camera_frame(camera) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Origin, unit right, up and viewing direction (local −Z) of a SceneData camera."""
    m = np.asarray(camera.to_world, np.float64)
    axes = [m[:3, i] / (np.linalg.norm(m[:3, i]) or 1.0) for i in range(3)]
    return m[:3, 3].copy(), axes[0], axes[1], -axes[2]


def _check_camera(camera) -> None:
    if camera.shift_x or camera.shift_y:
        raise ValueError(f"camera aperture offsets ({camera.shift_x}, {camera.shift_y}) are not converted")


# --- Mitsuba 3 -------------------------------------------------------------------------------------------------------

def _rgb(value) -> dict:
    return {"type": "rgb", "value": [float(v) for v in value]}


def roughplastic_diffuse_albedo(mi, ior: float, alpha: float, samples: int = 4096) -> float:
    """The directional albedo at normal incidence of Mitsuba's `roughplastic` diffuse part for a base of 1.

    Troupe's is 1 − F0 (exactly, by its normalisation). Mitsuba's divides by 1 − F_dr,int, the single-scattering
    rough internal reflectance, which loses energy to shadowing and masking as alpha grows: 0.917 against
    0.970 at alpha 0.07 and F0 0.03, 16 % short at alpha 0.16 and F0 0.04."""
    import drjit as dr

    bsdf = mi.load_dict({"type": "roughplastic", "distribution": "ggx", "alpha": alpha, "int_ior": ior,
                         "ext_ior": 1.0, "nonlinear": False, "diffuse_reflectance": 1.0,
                         "specular_reflectance": 0.0})
    mu = (np.arange(samples) + 0.5) / samples
    si = dr.zeros(mi.SurfaceInteraction3f, samples)
    si.wi = mi.Vector3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(np.sqrt(1.0 - mu * mu), np.zeros(samples), mu))
    return float(2.0 * np.pi * np.array(value).reshape(3, -1)[0].mean())  # ∫ f cos dω = 2π ∫ f cos dμ


def mitsuba_bsdf(model: MaterialModel, diffuse_albedo: float = 1.0) -> dict:
    """The Mitsuba BSDF dict of a material (see `material_model`), two-sided as Troupe's surfaces are.

    `diffuse_albedo`: `roughplastic_diffuse_albedo` of the model's IOR and alpha. The plastic's diffuse
    reflectance is scaled by (1 − f0) / that, per channel, so that its directional albedo at normal incidence is
    Troupe's, base × (1 − f0); its angular shape stays Mitsuba's. Mitsuba refuses reflectances above 1, so a
    bright base under a rough coat stays short of it (none of the paper scenes' materials needs more than 1)."""
    diffuse = [min(b * (1.0 - f) / diffuse_albedo, 1.0) for b, f in zip(model.base, model.f0)]
    plastic = {"type": "roughplastic", "distribution": "ggx", "alpha": model.alpha, "int_ior": model.ior,
               "ext_ior": 1.0, "nonlinear": False, "diffuse_reflectance": _rgb(diffuse),
               "specular_reflectance": _rgb(model.tint)}
    metal = {"type": "principled", "base_color": _rgb(model.base), "metallic": 1.0,
             "roughness": math.sqrt(model.alpha), "sheen": 0.0, "clearcoat": 0.0, "spec_trans": 0.0,
             "anisotropic": 0.0}  # at metallic 1 `specular` and `spec_tint` (dielectric only) do not matter
    if model.kind == "sheet":
        return mitsuba_sheet(model)  # two-sided already (and `twosided` takes no transmitting BSDF)
    if model.kind == "diffuse":
        inner = {"type": "diffuse", "reflectance": _rgb(model.base)}
    elif model.kind == "plastic":
        inner = plastic
    elif model.kind == "metal":
        inner = metal
    else:
        inner = {"type": "blendbsdf", "weight": model.metallic, "bsdf_0": plastic, "bsdf_1": metal}
    return {"type": "twosided", "bsdf": inner}


def sheet_split(ior: float, tint) -> tuple[np.ndarray, np.ndarray, float]:
    """Troupe's thin sheet at normal incidence (bsdfs/thin_dielectric.py, restated: the workers do not import the
    tracer): R and T per colour, and the single interface's Fresnel reflectance r."""
    r = ((ior - 1.0) / (ior + 1.0)) ** 2
    t = np.asarray(tint, np.float64)
    bounce = 1.0 - r * r * t * t
    return r + (1.0 - r) ** 2 * r * t * t / bounce, (1.0 - r) ** 2 * t / bounce, r


def mitsuba_sheet(model: MaterialModel) -> dict:
    reflect, transmit, r = sheet_split(model.ior, model.tint)
    return {"type": "thindielectric", "int_ior": model.ior, "ext_ior": 1.0,
            "specular_reflectance": _rgb(reflect / (2.0 * r / (1.0 + r))),
            "specular_transmittance": _rgb(transmit / ((1.0 - r) / (1.0 + r)))}


BLACK_BSDF = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def _mitsuba_mesh(mi, name: str, triangles: np.ndarray, normals: np.ndarray | None, bsdf: dict,
                  radiance=None):
    """An mi.Mesh of unshared vertices (3 per triangle, so each triangle keeps its own corner normals)."""
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    if radiance is not None:
        props["emitter"] = mi.load_dict({"type": "area", "radiance": _rgb(radiance)})
    count = len(triangles)
    mesh = mi.Mesh(name, 3 * count, count, props, has_vertex_normals=normals is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(triangles, np.float32).ravel())
    params["faces"] = mi.UInt32(np.arange(3 * count, dtype=np.uint32))
    if normals is not None:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
    params.update()
    return mesh


def mitsuba_lights(scene, notes: list[str] | None = None) -> dict:
    """UsdLux lights as Mitsuba emitters (and emitting shapes), in Troupe's units (scene_data.py):

    rect / disk → a `rectangle` / `disk` shape facing the light's −Z with an `area` emitter of the radiance;
    sphere → a `sphere` with an `area` emitter, or a `point` of that radiant intensity at radius 0; distant →
    `directional` of that irradiance (a disk of angle > 0 is rendered as its delta direction, noted); dome →
    `constant`. The shapes are black, as Troupe's lights reflect nothing; but unlike Troupe's (and Cycles')
    lights they are geometry that blocks rays: a light between the camera and a surface hides the surface, and a
    light's back face is black instead of transparent. Shaped (spot) lights are not converted."""
    from troupe.backend.scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE

    notes = [] if notes is None else notes
    out = {}
    cones = scene.light_cone if scene.light_cone is not None else np.tile([-1.0, 0.0], (len(scene.light_kind), 1))
    for i, (kind, to_world, radiance, size, cone) in enumerate(zip(
            scene.light_kind, scene.light_to_world, scene.light_radiance, scene.light_size, cones)):
        if cone[0] > -1.0:
            raise ValueError(f"light {i}: shaped (spot) lights are not converted")
        m = np.asarray(to_world, np.float64)
        center = m[:3, 3]
        x, y, z = (m[:3, k] / (np.linalg.norm(m[:3, k]) or 1.0) for k in range(3))
        if kind in (RECT, DISK):
            a, b = (0.5 * size[0], 0.5 * size[1]) if kind == RECT else (size[0], size[0])
            matrix = np.eye(4)
            matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = x * a, y * b, -z, center
            out[f"light_{i}"] = {"type": "rectangle" if kind == RECT else "disk",
                                 "to_world": _mitsuba_transform(matrix), "bsdf": BLACK_BSDF,
                                 "emitter": {"type": "area", "radiance": _rgb(radiance)}}
        elif kind == SPHERE and size[0] > 0:
            out[f"light_{i}"] = {"type": "sphere", "center": center.tolist(), "radius": float(size[0]),
                                 "bsdf": BLACK_BSDF, "emitter": {"type": "area", "radiance": _rgb(radiance)}}
        elif kind == SPHERE:
            out[f"light_{i}"] = {"type": "point", "position": center.tolist(), "intensity": _rgb(radiance)}
        elif kind == DISTANT:
            if size[0] > 1e-6:
                notes.append(f"light {i}: distant light of half angle {math.degrees(size[0]):.3g}° rendered by "
                             "Mitsuba as a delta direction")
            out[f"light_{i}"] = {"type": "directional", "direction": (-z).tolist(), "irradiance": _rgb(radiance)}
        elif kind == DOME:
            out[f"light_{i}"] = {"type": "constant", "radiance": _rgb(radiance)}
        else:
            raise ValueError(f"light {i}: unknown kind {kind}")
    return out


def _mitsuba_transform(matrix: np.ndarray):
    import mitsuba as mi

    return mi.ScalarTransform4f(np.asarray(matrix, np.float64).tolist())


def mitsuba_scene_dict(scene, width: int, height: int, spp: int, max_depth: int, *,
                       emission_scale: float = 1.0, notes: list[str] | None = None) -> dict:
    """The `mi.load_dict` scene of a SceneData. `emission_scale` multiplies the emissive triangles' radiance:
    1 except in the control that shows a wrong conversion is caught."""
    mi, _ = anchors._import_mitsuba()
    camera = scene.camera
    _check_camera(camera)
    origin, _, up, forward = camera_frame(camera)
    tan_x, _ = film_tangents(camera, width, height)
    sensor = {
        "type": "perspective" if camera.lens_radius <= 0 else "thinlens",
        "fov_axis": "x", "fov": math.degrees(2.0 * math.atan(tan_x)),
        "near_clip": float(camera.near), "far_clip": float(camera.far),
        "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=(origin + forward).tolist(),
                                                   up=up.tolist()),
        "sampler": {"type": "independent", "sample_count": spp},
        "film": {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"},
                 "pixel_format": "rgb", "component_format": "float32"},
    }
    if camera.lens_radius > 0:
        sensor["aperture_radius"] = float(camera.lens_radius)
        sensor["focus_distance"] = float(camera.focus_distance)
    out = {"type": "scene", "integrator": {"type": "path", "max_depth": max_depth}, "sensor": sensor}
    offset = 2e-5 * scene.extent
    albedos: dict[tuple[float, float], float] = {}
    for group in mesh_groups(scene):
        model = material_model(scene, group.material)
        key = (model.ior, model.alpha)
        if model.kind in ("plastic", "blend") and key not in albedos:
            albedos[key] = roughplastic_diffuse_albedo(mi, *key)
        bsdf = mitsuba_bsdf(model, albedos.get(key, 1.0))
        radiance = None if group.emission is None else [c * emission_scale for c in group.emission]
        out[group.name] = _mitsuba_mesh(mi, group.name, group.triangles, group.normals, bsdf, radiance)
        if radiance is not None and group.double_sided:
            # Mitsuba's area emitter emits only along the normal: the back face's emission comes from a copy with
            # the winding reversed, set back by a hair so that each side's rays hit their own copy first.
            back = group.triangles[:, ::-1].astype(np.float64)
            back -= offset * face_normals(group.triangles)[:, None, :]
            out[group.name + "_back"] = _mitsuba_mesh(mi, group.name + "_back", back.astype(np.float32), None,
                                                      bsdf, radiance)
    out.update(mitsuba_lights(scene, notes))
    return out


def render_mitsuba_series(scene, width: int, height: int, spps: list[int], max_depth: int, seed: int = 0,
                          threads: int | None = None, emission_scale: float = 1.0) -> list[dict]:
    """Render the scene with Mitsuba at each spp of `spps` on one loaded scene: per render the image, the wall
    and CPU seconds of `mi.render` alone and the paths. One untimed 1-spp warm-up render first compiles the
    megakernel (spp and seed are not part of it), as anchors.render_mitsuba does."""
    mi, dr = anchors._import_mitsuba()
    if threads is not None:
        dr.set_thread_count(threads)
    notes: list[str] = []
    loaded = mi.load_dict(mitsuba_scene_dict(scene, width, height, max(spps), max_depth,
                                             emission_scale=emission_scale, notes=notes))
    dr.eval(mi.render(loaded, spp=1, seed=seed + 1))
    dr.sync_thread()
    results = []
    for spp in spps:
        with anchors.Stopwatch() as watch:
            image = mi.render(loaded, spp=spp, seed=seed)
            dr.eval(image)
            dr.sync_thread()
        results.append({"image": np.array(image, dtype=np.float32), "seconds": watch.seconds,
                        "cpu_seconds": watch.cpu_seconds, "paths": width * height * spp, "spp": spp,
                        "notes": notes})
    return results


# --- Blender Cycles --------------------------------------------------------------------------------------------------

def _cycles_material(bpy, name: str, model: MaterialModel, emission, double_sided: bool):
    material = bpy.data.materials.new(name)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    output.target = "CYCLES"
    if model.kind == "sheet":
        surface = _cycles_sheet(nodes, links, model)
    elif model.kind == "diffuse":
        bsdf = nodes.new("ShaderNodeBsdfDiffuse")
        bsdf.inputs["Color"].default_value = (*model.base, 1.0)
        bsdf.inputs["Roughness"].default_value = 0.0  # Lambertian, not Oren-Nayar
        surface = bsdf.outputs["BSDF"]
    else:
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.distribution = "GGX"  # single scattering, as Troupe's lobe; Cycles' default is multiscatter GGX
        metal = model.kind == "metal"
        values = {
            "Base Color": (*model.base, 1.0),
            "Metallic": model.metallic, "Roughness": math.sqrt(model.alpha), "IOR": model.ior,
            "Specular IOR Level": 0.5,  # 0.5 keeps the IOR's own F0
            "Specular Tint": (*((1.0, 1.0, 1.0) if metal else model.tint), 1.0),
            "Diffuse Roughness": 0.0, "Subsurface Weight": 0.0, "Transmission Weight": 0.0,
            "Coat Weight": 0.0, "Sheen Weight": 0.0, "Anisotropic": 0.0, "Emission Strength": 0.0,
            "Thin Film Thickness": 0.0, "Alpha": 1.0,
        }
        for key, value in values.items():
            bsdf.inputs[key].default_value = value
        surface = bsdf.outputs["BSDF"]
    if emission is not None:
        # Cycles' Emission shader emits colour × strength as radiance, as Mitsuba's `area` and Troupe do.
        light = nodes.new("ShaderNodeEmission")
        light.inputs["Color"].default_value = (*emission, 1.0)
        light.inputs["Strength"].default_value = 1.0
        emitted = light.outputs["Emission"]
        if not double_sided:
            emitted = anchors._one_sided(nodes, links, emitted)  # Troupe's one-sided emitters: black behind
        add = nodes.new("ShaderNodeAddShader")
        links.new(emitted, add.inputs[0])
        links.new(surface, add.inputs[1])
        surface = add.outputs["Shader"]
        material.cycles.emission_sampling = "FRONT_BACK" if double_sided else "FRONT"
    links.new(surface, output.inputs["Surface"])
    return material


def _cycles_sheet(nodes, links, model: MaterialModel):
    """Troupe's thin sheet as Cycles nodes (see `material_model`): Glossy(R) + Transparent(T)."""
    def operation_node(kind, output, operation, a, b=None, scale=None):
        node = nodes.new(kind)
        node.operation = operation
        for socket, value in zip(node.inputs, (a, b)):
            if isinstance(value, (float, tuple)):
                socket.default_value = value
            elif value is not None:
                links.new(value, socket)
        if scale is not None:
            links.new(scale, node.inputs["Scale"])
        return node.outputs[output]

    def math_node(operation, a, b=None):
        return operation_node("ShaderNodeMath", "Value", operation, a, b)

    def vector_node(operation, a, b=None, scale=None):
        return operation_node("ShaderNodeVectorMath", "Vector", operation, a, b, scale)

    geometry = nodes.new("ShaderNodeNewGeometry")
    dot = operation_node("ShaderNodeVectorMath", "Value", "DOT_PRODUCT", geometry.outputs["Incoming"],
                         geometry.outputs["Normal"])
    c = math_node("MINIMUM", math_node("ABSOLUTE", dot), 1.0)
    n = float(model.ior)
    g = math_node("SQRT", math_node("ADD", math_node("MULTIPLY", c, c), n * n - 1.0))
    a = math_node("DIVIDE", math_node("SUBTRACT", g, c), math_node("ADD", g, c))
    b = math_node("DIVIDE", math_node("SUBTRACT", math_node("MULTIPLY", c, math_node("ADD", g, c)), 1.0),
                  math_node("ADD", math_node("MULTIPLY", c, math_node("SUBTRACT", g, c)), 1.0))
    r = math_node("MULTIPLY", math_node("MULTIPLY", a, a), math_node("MULTIPLY", math_node("ADD", math_node(
        "MULTIPLY", b, b), 1.0), 0.5))
    # The tint per pass over an oblique pass's length, 1 / cosθt: t^(1 / cosθt) = exp(ln t / cosθt) per colour.
    length = math_node("DIVIDE", 1.0, math_node("SQRT", math_node(
        "SUBTRACT", 1.0, math_node("DIVIDE", math_node("SUBTRACT", 1.0, math_node("MULTIPLY", c, c)), n * n))))
    combine = nodes.new("ShaderNodeCombineXYZ")
    for socket, value in zip(combine.inputs, model.tint):
        links.new(math_node("EXPONENT", math_node("MULTIPLY", length, math.log(min(max(value, 1e-6), 1.0)))), socket)
    tint = combine.outputs["Vector"]
    tint_squared = vector_node("MULTIPLY", tint, tint)
    one_minus_r_squared = math_node("POWER", math_node("SUBTRACT", 1.0, r), 2.0)
    bounce = vector_node("SUBTRACT", (1.0, 1.0, 1.0), vector_node("SCALE", tint_squared,
                                                                  scale=math_node("MULTIPLY", r, r)))
    reflect = vector_node("ADD", vector_node("SCALE", (1.0, 1.0, 1.0), scale=r), vector_node(
        "DIVIDE", vector_node("SCALE", tint_squared, scale=math_node("MULTIPLY", one_minus_r_squared, r)), bounce))
    transmit = vector_node("DIVIDE", vector_node("SCALE", tint, scale=one_minus_r_squared), bounce)
    glossy = nodes.new("ShaderNodeBsdfGlossy")
    glossy.distribution = "GGX"
    glossy.inputs["Roughness"].default_value = 0.0
    links.new(reflect, glossy.inputs["Color"])
    transparent = nodes.new("ShaderNodeBsdfTransparent")
    links.new(transmit, transparent.inputs["Color"])
    add = nodes.new("ShaderNodeAddShader")
    links.new(glossy.outputs["BSDF"], add.inputs[0])
    links.new(transparent.outputs["BSDF"], add.inputs[1])
    return add.outputs["Shader"]


def _cycles_mesh(bpy, group: MeshGroup, material):
    mesh = bpy.data.meshes.new(group.name)
    count = len(group.triangles)
    mesh.vertices.add(3 * count)
    mesh.vertices.foreach_set("co", group.triangles.astype(np.float32).ravel())
    mesh.loops.add(3 * count)
    mesh.loops.foreach_set("vertex_index", np.arange(3 * count, dtype=np.int32))
    mesh.polygons.add(count)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * count, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(count, 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    if len(mesh.polygons) != count:
        raise RuntimeError(f"{group.name}: Blender dropped {count - len(mesh.polygons)} triangles")
    if group.normals is not None:
        # Unshared vertices: each triangle's corners take their own normals (a flat one's are its face normal).
        mesh.polygons.foreach_set("use_smooth", np.ones(count, dtype=bool))
        mesh.normals_split_custom_set(group.normals.reshape(-1, 3).astype(np.float64).tolist())
    mesh.materials.append(material)
    return mesh


def cycles_lights(bpy, scene, collection, notes: list[str] | None = None) -> None:
    """UsdLux lights as Blender lights, with the inverse of addon/export.py's `convert_light` (Cycles' units):
    rect / disk of radiance L and area A → an area light of power π A L (normalised); sphere of radius r → a
    point light of radius r and power 4π² r² L, soft falloff off (Troupe's is a true sphere); point → power 4π I;
    distant → a sun of strength E and angle 2 × the half angle; dome → the world's colour."""
    from mathutils import Matrix

    from troupe.backend.scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE

    notes = [] if notes is None else notes
    cones = scene.light_cone if scene.light_cone is not None else np.tile([-1.0, 0.0], (len(scene.light_kind), 1))
    dome = np.zeros(3)
    for i, (kind, to_world, radiance, size, cone) in enumerate(zip(
            scene.light_kind, scene.light_to_world, scene.light_radiance, scene.light_size, cones)):
        if cone[0] > -1.0:
            raise ValueError(f"light {i}: shaped (spot) lights are not converted")
        radiance = np.asarray(radiance, np.float64)
        if kind == DOME:
            dome += radiance
            continue
        peak = float(radiance.max())
        color = tuple(radiance / peak) if peak > 0 else (0.0, 0.0, 0.0)
        if kind in (RECT, DISK):
            light = bpy.data.lights.new(f"light_{i}", "AREA")
            if kind == RECT:
                light.shape, light.size, light.size_y = "RECTANGLE", float(size[0]), float(size[1])
                area = float(size[0] * size[1])
            else:
                light.shape, light.size = "DISK", 2.0 * float(size[0])
                area = math.pi * float(size[0]) ** 2
            light.energy = math.pi * area * peak
        elif kind == SPHERE:
            light = bpy.data.lights.new(f"light_{i}", "POINT")
            radius = float(size[0])
            light.shadow_soft_size = radius
            light.energy = (4.0 * math.pi ** 2 * radius ** 2 if radius > 0 else 4.0 * math.pi) * peak
            if hasattr(light, "use_soft_falloff"):
                light.use_soft_falloff = False
        elif kind == DISTANT:
            light = bpy.data.lights.new(f"light_{i}", "SUN")
            light.energy = peak
            light.angle = 2.0 * float(size[0])
        else:
            raise ValueError(f"light {i}: unknown kind {kind}")
        light.color = color
        obj = bpy.data.objects.new(f"light_{i}", light)
        obj.visible_camera = True  # Troupe's camera rays see its lights; a new light object's do not
        m = np.asarray(to_world, np.float64).copy()
        for k in range(3):
            m[:3, k] /= np.linalg.norm(m[:3, k]) or 1.0
        obj.matrix_world = Matrix(m.tolist())
        collection.objects.link(obj)
    return dome


def build_cycles_scene(bpy, scene, width: int, height: int, *, emission_scale: float = 1.0,
                       notes: list[str] | None = None):
    """A bpy scene of the SceneData with anchors.py's Cycles settings (`anchors.cycles_settings`)."""
    from mathutils import Matrix

    camera = scene.camera
    _check_camera(camera)
    if camera.lens_radius > 0:
        raise ValueError("thin-lens cameras are not converted for Cycles")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    blender_scene = bpy.context.scene
    for group in mesh_groups(scene):
        emission = None if group.emission is None else tuple(c * emission_scale for c in group.emission)
        material = _cycles_material(bpy, group.name, material_model(scene, group.material), emission,
                                    group.double_sided)
        mesh = _cycles_mesh(bpy, group, material)
        blender_scene.collection.objects.link(bpy.data.objects.new(group.name, mesh))
    dome = cycles_lights(bpy, scene, blender_scene.collection, notes)

    camera_data = bpy.data.cameras.new("camera")
    camera_data.lens_unit = "FOV"
    camera_data.sensor_fit = "HORIZONTAL"
    tan_x, _ = film_tangents(camera, width, height)
    camera_data.angle_x = 2.0 * math.atan(tan_x)
    camera_data.clip_start, camera_data.clip_end = float(camera.near), float(camera.far)
    camera_object = bpy.data.objects.new("camera", camera_data)
    origin, right, up, forward = camera_frame(camera)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, up, -forward, origin
    camera_object.matrix_world = Matrix(matrix.tolist())
    blender_scene.collection.objects.link(camera_object)
    blender_scene.camera = camera_object

    world = bpy.data.worlds.new("world")
    background = world.node_tree.nodes["Background"]
    peak = float(dome.max())
    background.inputs["Color"].default_value = (*(dome / peak if peak > 0 else dome), 1.0)
    background.inputs["Strength"].default_value = peak
    blender_scene.world = world
    anchors.cycles_settings(bpy, blender_scene, width, height)
    return blender_scene


def render_cycles_series(scene, width: int, height: int, spps: list[int], max_depth: int, seed: int = 0,
                         threads: int | None = None, emission_scale: float = 1.0) -> list[dict]:
    """Render the scene with Cycles at each spp of `spps` (`anchors.render_cycles_scene`: a 1-spp warm-up,
    then `bpy.ops.render.render` timed: scene sync, BVH build and tracing)."""
    import bpy

    notes: list[str] = []
    blender_scene = build_cycles_scene(bpy, scene, width, height, emission_scale=emission_scale, notes=notes)
    results = []
    for index, spp in enumerate(spps):
        timings = {}
        image, seconds = anchors.render_cycles_scene(bpy, blender_scene, spp, max_depth, seed, threads, timings,
                                                     warm_up=index == 0)
        results.append({"image": image, "seconds": seconds, "cpu_seconds": timings["cpu_seconds"],
                        "paths": width * height * spp, "spp": spp, "notes": notes})
    return results


SERIES = {"mitsuba": render_mitsuba_series, "cycles": render_cycles_series}


def run_worker(renderer: str, arrays: Path, width: int, height: int, spps: list[int], max_depth: int, seed: int,
               threads: int | None, emission_scale: float = 1.0, timeout: float = 3600) -> list[dict]:
    """One anchor's series in a fresh process of its own (this file's `--worker` mode): its results, images
    included."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, str(Path(__file__).resolve()), "--worker", renderer, "--arrays", str(arrays),
                   "--resolution", f"{width}x{height}", "--spp", *map(str, spps), "--max-depth", str(max_depth),
                   "--seed", str(seed), "--out", folder, "--emission-scale", repr(emission_scale)]
        if threads is not None:
            command += ["--threads", str(threads)]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        if done.returncode != 0:
            raise RuntimeError(f"{renderer} worker failed:\n{done.stderr[-4000:]}")
        results = json.loads((Path(folder) / "results.json").read_text())
        for result in results:
            result["image"] = np.load(Path(folder) / result.pop("image_file"))
    return results


def _worker_main(args) -> int:
    scene = load_arrays(args.arrays)
    width, height = args.resolution
    results = SERIES[args.worker](scene, width, height, args.spp, args.max_depth, args.seed, args.threads,
                                  args.emission_scale)
    out = Path(args.out)
    for result in results:
        name = f"image-{result['spp']}.npy"
        np.save(out / name, result.pop("image"))
        result["image_file"] = name
    (out / "results.json").write_text(json.dumps(results))
    return 0


# --- Troupe ----------------------------------------------------------------------------------------------------------

def render_troupe_tracer(scene, width: int, height: int, spp: int, max_depth: int, seed: int = 0,
                         sampler: str = "sobol") -> tuple[np.ndarray, np.ndarray]:
    """Troupe's tracer alone in this process over the frame's units (`plan_frame`): the image and its per-pixel
    noise variance estimate (from the even and odd half-sums, see `mean_noise`)."""
    from troupe.backend.frame.master import plan_frame
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.render.work import RenderSettings

    settings = RenderSettings(width, height, spp, max_depth, seed, sampler)
    tracer = PathTracer(scene, settings)
    even = np.zeros((height, width, 3))
    odd = np.zeros((height, width, 3))
    for unit in plan_frame(settings, frame=0):
        tile = tracer.trace(unit)
        even[unit.y0:unit.y1, unit.x0:unit.x1] += tile.even
        odd[unit.y0:unit.y1, unit.x0:unit.x1] += tile.odd
    n_even, n_odd = (spp + 1) // 2, spp // 2
    image = (even + odd) / spp
    halves = (even / max(n_even, 1), odd / max(n_odd, 1)) if n_odd else (image, image)
    return image.astype(np.float32), _pixel_variance(*halves)


def _pixel_variance(even: np.ndarray, odd: np.ndarray) -> np.ndarray:
    """The variance of each pixel of the full image: (even − odd)² / 4 (each half holds half the samples)."""
    return ((np.asarray(even, np.float64) - odd) ** 2) / 4.0


def mean_noise(pixel_variance: np.ndarray) -> np.ndarray:
    """The standard error of each channel's image mean: √(Σ var) / P, the pixels' noise being independent."""
    flat = pixel_variance.reshape(-1, 3)
    return np.sqrt(flat.sum(axis=0)) / len(flat)


def render_troupe_series(scene, width: int, height: int, spps: list[int], max_depth: int, seed: int = 0,
                         actors: int | None = None) -> list[dict]:
    """Troupe on a warm LocalEngine (one actor per core by default, started and warmed by a 1-spp render) at
    each spp: as benchmarks/speed.py's `run_troupe`, CPU seconds are the workers' and this process's."""
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.render.work import RenderSettings

    import speed

    def cpu(engine) -> float:
        return sum(speed._process_cpu_seconds(pid) for pid in engine.pids) + time.process_time()

    results = []
    with LocalEngine(actors=actors) as engine:
        engine.render(scene, RenderSettings(width, height, 1, max_depth, seed))
        for spp in spps:
            settings = RenderSettings(width, height, spp, max_depth, seed)
            before = cpu(engine)
            result = engine.render(scene, settings)
            used = cpu(engine) - before
            results.append({"image": result.image, "seconds": result.seconds, "cpu_seconds": used,
                            "paths": result.paths, "spp": spp, "actors": result.actors,
                            "mean_noise": mean_noise(_pixel_variance(result.even, result.odd)).tolist()})
    return results


def reference_path(cache: Path, name: str, scene, width: int, height: int, spp: int, max_depth: int) -> Path:
    """The cached reference's file, named by the scene's content too: a regenerated scene gets a new one."""
    from troupe.backend.frame.payloads import scene_digest

    digest = scene_digest(*scene.to_arrays())[:12]
    return cache / f"{name}-{digest}-troupe-{spp}spp-{width}x{height}-depth{max_depth}.npz"


def reference_image(name: str, scene, width: int, height: int, spp: int, max_depth: int, cache: Path,
                    actors: int | None = None) -> dict:
    """The scene's Troupe reference: `spp` samples on all cores at REFERENCE_SEED, cached in `cache`. Its own
    noise rides on every relMSE measured against it; `own_relmse` estimates it (from its half-buffers)."""
    path = reference_path(cache, name, scene, width, height, spp, max_depth)
    if not path.exists():
        from troupe.backend.engines.local import LocalEngine
        from troupe.backend.render.work import RenderSettings

        cache.mkdir(parents=True, exist_ok=True)
        print(f"{name}: rendering the Troupe reference, {spp} spp at {width}x{height} ...", file=sys.stderr,
              flush=True)
        with LocalEngine(actors=actors) as engine:
            result = engine.render(scene, RenderSettings(width, height, spp, max_depth, REFERENCE_SEED))
        np.savez_compressed(path, image=result.image, variance=_pixel_variance(result.even, result.odd),
                            seconds=result.seconds)
    with np.load(path) as data:
        image, variance = data["image"], data["variance"]
    own = float(np.mean(variance / (image.astype(np.float64) ** 2 + 1e-2)))
    return {"image": image, "path": str(path), "spp": spp, "own_relmse": own,
            "mean": anchors.channel_means(image), "mean_noise": mean_noise(variance).tolist()}


# --- the check of means and the time to an error ---------------------------------------------------------------------

class MeanMismatch(RuntimeError):
    """An anchor's image mean differs from Troupe's by more than the tolerance: it renders another scene."""


def mean_ratio(image: np.ndarray, troupe_mean) -> np.ndarray:
    """Per channel: the image's mean over Troupe's."""
    return np.array(anchors.channel_means(image)) / np.asarray(troupe_mean, np.float64)


def check_means(renderer: str, ratio, tolerance: float = MEAN_TOLERANCE) -> None:
    """Raise MeanMismatch unless every channel's ratio to Troupe's mean lies within 1 ± tolerance."""
    ratio = np.asarray(ratio, np.float64)
    if not (np.all(np.isfinite(ratio)) and np.all(np.abs(ratio - 1.0) <= tolerance)):
        raise MeanMismatch(f"{renderer}: channel means / Troupe's = {np.round(ratio, 4).tolist()}, outside "
                           f"1 ± {tolerance}")


def time_to_error(points: list[tuple[float, float]], target: float = ERROR_TARGET) -> dict:
    """The CPU seconds at which relMSE falls to `target`: log-log interpolated between the last point above and
    the first at or below it (points ordered by time), else extrapolated from the nearest point as relMSE ∝ 1/t
    (an unbiased renderer's error against a reference whose own error is much smaller)."""
    points = sorted(points)
    for i, (t, e) in enumerate(points):
        if e <= target and i > 0:
            (t0, e0), (t1, e1) = points[i - 1], (t, e)
            if e0 == e1:
                return {"cpu_seconds": t1, "how": "measured"}
            f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return {"cpu_seconds": math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))), "how": "interpolated"}
    t, e = points[0] if points[0][1] <= target else points[-1]
    return {"cpu_seconds": t * e / target, "how": "extrapolated as 1/t"}


def error_series(spp: int) -> list[int]:
    """The spp of the renders behind a time-to-error: spp/8, spp/4, spp/2 and spp (at least 1, no repeats)."""
    return sorted({max(1, spp // 8), max(1, spp // 4), max(1, spp // 2), spp})


# --- the benchmark ---------------------------------------------------------------------------------------------------

def _summary(renderer: str, results: list[dict], reference: dict) -> dict:
    main = results[-1]
    image = main["image"]
    row = {"renderer": renderer, "spp": main["spp"], "seconds": main["seconds"],
           "cpu_seconds": main["cpu_seconds"], "paths": main["paths"], "finite": bool(np.isfinite(image).all()),
           "mean": anchors.channel_means(image), "ratio_to_troupe": mean_ratio(image, reference["mean"]).tolist(),
           "series": [{"spp": r["spp"], "seconds": r["seconds"], "cpu_seconds": r["cpu_seconds"],
                       "relmse": anchors.relative_mse(r["image"], reference["image"])} for r in results]}
    row["relmse"] = row["series"][-1]["relmse"]
    for key in ("notes", "actors", "mean_noise"):
        if key in main:
            row[key] = main[key]
    return row


def _report_speed(row: dict, target: float) -> None:
    row["paths_per_cpu_second"] = row["paths"] / row["cpu_seconds"]
    row["paths_per_second"] = row["paths"] / row["seconds"]
    row["time_to_relmse"] = {"target": target, **time_to_error(
        [(s["cpu_seconds"], s["relmse"]) for s in row["series"]], target)}


def benchmark_scene(name: str, args, threads: int) -> dict:
    width, height = args.resolution
    scene = load_scene(name)
    out = {"scene": name, "triangles": int(len(scene.triangles)), "renderers": {}}
    reference = reference_image(name, scene, width, height, args.reference_spp, args.max_depth, args.cache,
                                actors=threads)
    out["reference"] = {k: v for k, v in reference.items() if k != "image"}
    spps = error_series(args.spp)
    troupe = _summary("troupe", render_troupe_series(scene, width, height, spps, args.max_depth, args.seed,
                                                     actors=threads), reference)
    _report_speed(troupe, ERROR_TARGET)
    out["renderers"]["troupe"] = troupe
    with tempfile.TemporaryDirectory() as folder:
        arrays = save_arrays(scene, Path(folder) / f"{name}.npz")
        for renderer in args.renderers:
            if renderer == "troupe":
                continue
            row = _summary(renderer, run_worker(renderer, arrays, width, height, spps, args.max_depth, args.seed,
                                                threads), reference)
            try:
                check_means(renderer, row["ratio_to_troupe"], args.tolerance)
                row["mean_check"] = "passed"
                _report_speed(row, ERROR_TARGET)
            except MeanMismatch as error:
                row["mean_check"] = f"FAILED: {error}"  # no speed: it rendered something else
            out["renderers"][renderer] = row
    return out


def _format(results: dict) -> str:
    m = results["machine"]
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, load {m['load_average'][0]:.2f}; "
             f"{results['settings']['resolution']}, {results['settings']['spp']} spp, max depth "
             f"{results['settings']['max_depth']}; relMSE against a {results['settings']['reference_spp']}-spp "
             f"Troupe reference"]
    for scene in results["scenes"]:
        ref = scene["reference"]
        lines.append(f"{scene['scene']} ({scene['triangles']} triangles), Troupe reference mean "
                     f"{np.round(ref['mean'], 5).tolist()}, its own relMSE ≈ {ref['own_relmse']:.1e}")
        for name, row in scene["renderers"].items():
            ratio = " ".join(f"{r:.4f}" for r in row["ratio_to_troupe"])
            text = f"  {name:8s} mean {np.round(row['mean'], 5).tolist()} ratio to Troupe [{ratio}]"
            if "paths_per_cpu_second" in row:
                tt = row["time_to_relmse"]
                text += (f"  {row['paths_per_cpu_second']:,.0f} paths/CPU-s, relMSE {row['relmse']:.2e}, "
                         f"CPU s to {tt['target']:g}: {tt['cpu_seconds']:.2f} ({tt['how']})")
            else:
                text += f"  {row.get('mean_check')}"
            lines.append(text)
    return "\n".join(lines)


def _resolution(text: str) -> tuple[int, int]:
    width, height = text.lower().split("x")
    return int(width), int(height)


def default_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "troupe" / "scene_anchors"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", choices=[*SCENES, "all"], default="all")
    parser.add_argument("--spp", type=int, nargs="+", default=[64],
                        help="samples per pixel (a worker takes a series)")
    parser.add_argument("--resolution", type=_resolution, default=(640, 480))
    parser.add_argument("--max-depth", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference-spp", type=int, default=1024)
    parser.add_argument("--cache", type=Path, default=default_cache(), help="where Troupe references are kept")
    parser.add_argument("--renderers", nargs="+", choices=RENDERERS, default=list(RENDERERS))
    parser.add_argument("--tolerance", type=float, default=MEAN_TOLERANCE)
    parser.add_argument("--threads", type=int, default=None, help="default: this machine's cores")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--worker", choices=ANCHORS, help=argparse.SUPPRESS)
    parser.add_argument("--arrays", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--emission-scale", type=float, default=1.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return _worker_main(args)
    if len(args.spp) != 1:
        parser.error("--spp takes one number")
    args.spp = args.spp[0]
    import speed

    machine = speed.machine()
    threads = args.threads or machine["cores"]
    started = time.perf_counter()
    results = {"command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
               "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "machine": machine,
               "settings": {"resolution": f"{args.resolution[0]}x{args.resolution[1]}", "spp": args.spp,
                            "series_spp": error_series(args.spp), "max_depth": args.max_depth, "seed": args.seed,
                            "reference_spp": args.reference_spp, "threads": threads, "tolerance": args.tolerance,
                            "error_target": ERROR_TARGET},
               "scenes": []}
    for name in (SCENES if args.scene == "all" else (args.scene,)):
        results["scenes"].append(benchmark_scene(name, args, threads))
        if args.json:
            args.json.write_text(json.dumps(results, indent=1))
    results["wall_seconds"] = time.perf_counter() - started
    results["load_average_end"] = list(os.getloadavg())
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    print(_format(results))
    print(f"total {results['wall_seconds']:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
