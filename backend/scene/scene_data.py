"""The flat, engine-neutral form of a scene: numpy arrays and a few plain values.

Everything a rendering actor needs is here, in world space and scene units. The arrays travel between processes
as one shared-memory block (see `to_arrays` / `from_arrays`); no field holds a Python object, so the same form can
cross a host boundary through the wire format.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

# UsdLux light kinds, in the order of `SceneData.light_kind`.
RECT, DISK, SPHERE, DISTANT, DOME = range(5)
LIGHT_KIND_NAMES = ("RectLight", "DiskLight", "SphereLight", "DistantLight", "DomeLight")
# Ray visibility, Blender's Object > Visibility > Ray Visibility as Cycles applies it (its PATH_RAY_* flags): the
# kinds of ray that see a triangle or a light, one bit each, in the order of RAY_KINDS (the stage's
# `troupe:visibility:<kind>` attributes). A diffuse, glossy or transmission ray is one a bounce of that kind sent.
SEEN_BY_CAMERA, SEEN_BY_DIFFUSE, SEEN_BY_GLOSSY, SEEN_BY_TRANSMISSION, SEEN_BY_SHADOW = 1, 2, 4, 8, 16
SEEN_BY_ALL = 31
RAY_KINDS = ("camera", "diffuse", "glossy", "transmission", "shadow")
# What a closure's factor reads of the viewing angle (`SceneData.closures`, render/closures.py): nothing (a constant
# Mix Fac), Blender's Fresnel node, its Layer Weight node's Fresnel or Facing output.
FAC_CONSTANT, FAC_FRESNEL, FAC_LAYER_FRESNEL, FAC_LAYER_FACING = range(4)


@dataclass
class Camera:
    """A pinhole or thin-lens camera that looks down its local -Z with +Y up (UsdGeom.Camera's convention).

    `tan_half_x` / `tan_half_y` are half the aperture over the focal length (the film at distance 1); the shifts are
    the aperture offsets in the same units. The render resolution conforms the film by expanding the axis that is
    too small (the aperture is always fully visible), so a square aperture keeps its field of view on the smaller
    image axis, as Mitsuba's `fov_axis="smaller"` does.
    """

    to_world: np.ndarray  # (4, 4) float64, column vectors: world = to_world @ [x, y, z, 1]
    tan_half_x: float
    tan_half_y: float
    shift_x: float = 0.0
    shift_y: float = 0.0
    near: float = 1e-3
    far: float = 1e30
    lens_radius: float = 0.0  # scene units; 0 is a pinhole
    focus_distance: float = 1.0  # scene units
    resolution: tuple[int, int] = (640, 480)  # the scene's own, when the command line gives none


@dataclass
class SceneData:
    # --- geometry: T triangles, world space ---
    triangles: np.ndarray  # (T, 3, 3) float32, vertices in winding order; the front face is cross(v1-v0, v2-v0)
    normals: np.ndarray  # (T, 3, 3) float32, unit shading normals per vertex (the face normal when flat)
    material_ids: np.ndarray  # (T,) int32, rows of the material arrays
    double_sided: np.ndarray  # (T,) bool, UsdGeomGprim.doubleSided: emissive back faces emit too
    # --- materials: M rows, the UsdPreviewSurface subset real scenes use ---
    base_color: np.ndarray  # (M, 3) float32, diffuseColor
    emission: np.ndarray  # (M, 3) float32, emissiveColor: emitted radiance
    metallic: np.ndarray  # (M,) float32
    roughness: np.ndarray  # (M,) float32, perceptual; GGX alpha = roughness**2
    specular_f0: np.ndarray  # (M, 3) float32, dielectric normal-incidence reflectance (specularColor or from ior)
    # --- analytic lights: L rows (UsdLux) ---
    light_kind: np.ndarray  # (L,) int32, RECT/DISK/SPHERE/DISTANT/DOME
    light_to_world: np.ndarray  # (L, 4, 4) float64; rect and disk emit along local -Z
    light_radiance: np.ndarray  # (L, 3) float32: radiance; DISTANT: irradiance normal to the light;
    #                             SPHERE with radius 0: radiant intensity of a point light
    light_size: np.ndarray  # (L, 2) float32: RECT (width, height); DISK, SPHERE (radius, 0);
    #                         DISTANT (half angle in radians, 0); DOME (1 if it shows light_environment, 0)
    camera: Camera
    # UsdLuxShapingAPI cones, (L, 2) float32: cos of the cone's half angle and its softness; (-1, 0) where a light
    # is unshaped; None when no light is. The light fades as smoothstep(0, 1, (cosθ − cos_cone) /
    # ((1 − cos_cone) · softness)) with θ measured from its −Z axis (Cycles' spot light with blend = softness).
    light_cone: np.ndarray | None = None
    # The environment map of the DomeLight whose light_size[0] is 1 (at most one): linear RGB (H, W, 3) float32 in
    # UsdLux's lat-long layout, which that light's radiance multiplies, and the rotation (3, 3) float64 from the
    # map's frame to the world. None when no dome has a texture.
    light_environment: np.ndarray | None = None
    light_environment_to_world: np.ndarray | None = None
    # Glass, per material (None: no material transmits): the transmission weight (1 − UsdPreviewSurface opacity;
    # the rest of the material is the opaque lobes), the index of refraction it refracts with, and the colour of
    # the light it lets through (troupe:transmissionColor; Blender's Base Color of a transmissive Principled).
    transmission: np.ndarray | None = None  # (M,) float32 in [0, 1]
    ior: np.ndarray | None = None  # (M,) float32
    transmission_color: np.ndarray | None = None  # (M, 3) float32
    thin_walled: np.ndarray | None = None  # (M,) bool: troupe:thinWalled, a sheet rather than a solid's boundary
    # (M,) bool, troupe:glossy (None: no material is): the specular lobe reflects its colour at every angle, without
    # Fresnel, as Cycles' Glossy BSDF does.
    glossy: np.ndarray | None = None
    # Image textures (None: no material has one). `texcoords` are each triangle's corners' st (T, 3, 2) float32, in
    # the geometry's group. The images are packed once each as `scene/images.py` lays them out (`texture_texels`,
    # `texture_table`), and `material_textures` (M, CHANNELS, BINDING) float64 says, per material and input, which
    # image feeds it and how (`texture_bindings.py` names the inputs and columns). `opacity_threshold` (M,) float32 is
    # UsdPreviewSurface's: above 0, opacity is a cut-out mask. `corner_values` (T, 3, 3) float32 are each
    # triangle's corners' values of the primvar that its materials' UsdPrimvarReaders read (a float one in all
    # three; None: no material reads one), the inputs bound to image PRIMVAR read them.
    texcoords: np.ndarray | None = None
    corner_values: np.ndarray | None = None
    texture_texels: np.ndarray | None = None
    texture_table: np.ndarray | None = None
    material_textures: np.ndarray | None = None
    # The shading programs that inputs bound to image PROGRAM run (scene/shading_program.py lays them out; None:
    # no input is computed by one): (P, PROGRAM_WIDTH) float64.
    shading_programs: np.ndarray | None = None
    opacity_threshold: np.ndarray | None = None
    # Materials that are sums of weighted BSDFs (Mix Shader, Add Shader; None: none is): (C, 9) float64 rows
    # [material, closure row, weight r, g, b, FAC_* kind, its parameter, offset, slope], grouped by material, each
    # closure a row of the material arrays that the material's hits scatter as, its weight times offset + slope ×
    # (what the kind reads of the viewing angle) (render/closures.py); the material's own row holds its emission.
    closures: np.ndarray | None = None
    # Ray visibility (SEEN_BY_* bits; None: every ray sees everything): per triangle (T,) uint8, and per light
    # (L,) uint8, of which only SEEN_BY_CAMERA may be off (the loader warns about the other kinds on lights).
    ray_visibility: np.ndarray | None = None
    light_visibility: np.ndarray | None = None
    meters_per_unit: float = 0.01
    up_axis: str = "Y"
    material_names: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def extent(self) -> float:
        """The bounding box diagonal, the scale that ray offsets are measured against."""
        if len(self.triangles) == 0:
            return 1.0
        lo = self.triangles.reshape(-1, 3).min(axis=0)
        hi = self.triangles.reshape(-1, 3).max(axis=0)
        return float(np.linalg.norm(hi.astype(np.float64) - lo)) or 1.0

    @property
    def magnitude(self) -> float:
        """The largest coordinate magnitude: float32 positions are only this precise far from the origin."""
        if len(self.triangles) == 0:
            return 1.0
        return float(np.abs(self.triangles).max()) or 1.0

    # --- transport: a flat dict of arrays plus plain values ---
    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        arrays, meta = {}, {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                arrays[f.name] = value
            elif isinstance(value, Camera):
                cam = {}
                for cf in fields(Camera):
                    cv = getattr(value, cf.name)
                    if isinstance(cv, np.ndarray):
                        arrays["camera." + cf.name] = cv
                    else:
                        cam[cf.name] = list(cv) if isinstance(cv, tuple) else cv
                meta["camera"] = cam
            else:
                meta[f.name] = value
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict) -> "SceneData":
        cam_meta = dict(meta["camera"])
        cam_meta["resolution"] = tuple(cam_meta["resolution"])
        camera = Camera(to_world=arrays["camera.to_world"], **cam_meta)
        plain = {k: v for k, v in meta.items() if k != "camera"}
        return cls(camera=camera, **{k: v for k, v in arrays.items() if "." not in k}, **plain)
