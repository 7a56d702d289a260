"""Read a USD stage into `SceneData`: world-space triangles, UsdPreviewSurface materials, UsdLux lights, a camera.

Conventions a caller relies on (all lengths in scene units, i.e. the stage's own units; `meters_per_unit` says what
one is):

* Polygons are fan-triangulated from their first vertex, (0, k, k+1), which is exact for convex and planar faces
  and is also what Mitsuba's OBJ loader does. Faces with fewer than 3 vertices are dropped with a warning.
* A triangle's front face is cross(v1-v0, v2-v0) in world space: `orientation = "leftHanded"` and mirroring
  transforms (negative determinant) both flip the winding so that this stays true.
* A mesh that authors `subdivisionScheme = "catmullClark"` (or "loop", with a warning) is refined at load
  (`_subdivision`, subdivision.py) and its primvars with it; its normals are ignored, as USD says, for smooth ones
  of the limit surface. An unauthored scheme, whose fallback is catmullClark, renders the faces themselves, as
  usdview does at its default complexity (and as assets exported without subdivision expect); "bilinear" too.
* Shading normals come from `primvars:normals` (else `normals`) with vertex, varying, faceVarying, uniform or
  constant interpolation, transformed by the inverse transpose; without them (or where they are zero or not finite)
  the flat face normal is used.
* Materials: UsdPreviewSurface only. `specular_f0` is `specularColor` in the specular workflow (where `metallic` is
  ignored and stored as 0), else the dielectric ((ior-1)/(ior+1))^2. Opacity below 1 is glass (`transmission`),
  a thin sheet where the namespaced `troupe:thinWalled` is true (`thin_walled`); UsdUVTexture networks, and
  UsdPrimvarReader_float / _float3 nodes on the base colour, roughness, metallic or opacity (a displayColor network:
  the primvar per triangle corner, in `corner_values`), are read by `usd_textures.py`. A mesh with no bound material gets a UsdPreviewSurface with its fallbacks (roughness 0.5,
  ior 1.5) and `primvars:displayColor` (constant, or the mean of a varying one, with a warning) or, without one,
  the UsdPreviewSurface fallback grey 0.18. Clearcoat, displacement, other shader networks and unknown inputs give
  one warning each, by material and input, and the input's own value is used. A material whose surface is another
  shader (a MaterialX network, through outputs:surface or only outputs:mtlx:surface, or any other shader id) gives
  one warning naming it and the shader id, and each prim bound to it is rendered with its displayColor as if it had
  no material. A material whose surface is a `troupe:MixShader` or `troupe:AddShader` (Troupe's namespace for
  Blender's Mix Shader and Add Shader: see MIX_SHADER) is a mixture of the UsdPreviewSurfaces at the tree's
  leaves: each leaf gets a row of its own, the material's closures weight them (`closures`, render/closures.py),
  and the material's own row holds their weighted emission.
* Lights: radiance = color x intensity x 2^exposure (x the blackbody colour of colorTemperature, normalised to white
  at 6500 K, when enableColorTemperature is set). `inputs:normalize` divides by the world-space emitting area (rect
  w*h, disk pi r^2, sphere 4 pi r^2). `light_to_world` is orthonormal (rotation and translation; it keeps a mirror),
  and the transform's scale is folded into `light_size`. A SphereLight with treatAsPoint or radius 0 is a point
  light (size 0) whose `light_radiance` is its radiant intensity: the power-matched pi r^2 L for treatAsPoint with
  radius r > 0, and color x intensity x 2^exposure itself for radius 0. A DistantLight's `light_radiance` is the
  irradiance normal to it: intensity itself when normalized (or at angle 0), else what a surface facing it receives
  from a disk of that radiance, pi sin^2(angle/2) x radiance; its size is the half angle in radians. A DomeLight
  stores its constant radiance; a texture file is warned about and its colour used.
  A stage with no light prim and nothing emitting is lit as usdview shows it, by a light from the camera (a distant
  light along the view, irradiance pi: a white surface facing the camera shows white), with a warning; unless its
  default prim says `troupe:defaultLight = false` (the Blender add-on's stages: Cycles renders such a scene black).
* Missing textures: an image a UsdUVTexture or a DomeLight reads that is missing or cannot be decoded is an error
  naming the file and the material (or light), unless the caller's `missing_textures` is "magenta" or, without
  one, the default prim says `troupe:missingTextures = "magenta"` (a token; the Blender add-on's stages, since
  Cycles renders such an image magenta): then the image is one magenta texel, linear (1, 0, 1) with alpha 1,
  whatever reads it, with a warning naming the file and the material. "error" (or nothing authored) keeps the error.
* Camera: the one the caller names (`camera=`, `troupe render --camera PRIM`), else the stage's render settings
  camera, else the first UsdGeom.Camera, else (with a warning) a free camera that frames the stage's bounds as
  usdview does when it opens a stage without a camera (`_StageReader._free_camera`). Focal length and apertures
  are in tenths of a scene unit (UsdGeomCamera), so the lens radius is focalLength * 0.1 / (2 fStop) scene units;
  fStop 0 is a pinhole. A uniform scale in the camera's transform scales near/far, focus distance and lens radius, and
  `to_world` is made orthonormal. Resolution: the RenderSettings' authored resolution, else 640 wide at the
  aperture's aspect.
* Invisible prims and the guide and proxy purposes are skipped. Other unsupported prims give one warning each.
* Ray visibility (Blender's Object > Visibility > Ray Visibility, which the add-on exports): a bool attribute
  `troupe:visibility:<kind>`, kind camera, diffuse, glossy, transmission or shadow, authored false on a prim hides
  the prim and everything below it from that kind of ray (Cycles' meaning: a camera-invisible object is not seen
  by the camera but is still seen in reflections, casts shadows and lights the scene; a shadow-invisible one casts
  none). Unauthored, every ray sees it. On a light only camera is applied, and on an emitting mesh only camera and
  shadow; the other kinds there give a warning each (excluding a light from one kind of bounce would need the
  BSDF's lobes evaluated apart).

Errors that would make an image wrong rather than merely incomplete (out-of-range indices, a named camera that is
not one, nothing to render) raise `SceneError`, which names the file and the prim.
"""
from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade

from . import texture_bindings as layout
from .scene_data import DISK, DISTANT, DOME, FAC_CONSTANT, FAC_FRESNEL, FAC_LAYER_FACING, FAC_LAYER_FRESNEL, \
    RAY_KINDS, RECT, SEEN_BY_ALL, SEEN_BY_CAMERA, SEEN_BY_SHADOW, SPHERE, Camera, SceneData
from .subdivision import SubdividedMesh
from .usd_textures import MISSING_MODES, MISSING_RGBA, StageTextures, texture_source

log = logging.getLogger(__name__)

DEFAULT_WIDTH = 640
_FALLBACK_APERTURE = (20.955, 15.2908)  # UsdGeomCamera's horizontal and vertical aperture fallbacks, in mm
# usdview's free camera (pxr/usdImaging/usdviewq/freeCamera.py and stageView.py): vertical field of view in
# degrees, the ratio of the view to the framed bounds, and its default clipping range.
_FREE_CAMERA_FOV, _FRAME_FIT, _FREE_CAMERA_NEAR, _FREE_CAMERA_FAR = 60.0, 1.1, 1.0, 2e6
# Prim types that carry no geometry of their own (or are read through another prim) and need no warning.
_STRUCTURAL_TYPES = {
    "", "Xform", "Scope", "Mesh", "PointInstancer", "Camera", "GeomSubset", "Material", "Shader", "NodeGraph",
    "RenderSettings", "RenderProduct", "RenderVar", "RenderPass",
}
_LIGHT_TYPES = {"RectLight": RECT, "DiskLight": DISK, "SphereLight": SPHERE, "DistantLight": DISTANT,
                "DomeLight": DOME, "DomeLight_1": DOME}
# Types whose subtrees hold nothing to render.
_PRUNED_TYPES = {"Material", "NodeGraph", "Shader", "RenderSettings", "RenderProduct", "RenderVar", "RenderPass"}

# UsdPreviewSurface fallbacks (UsdPreviewSurface specification).
_PREVIEW_FALLBACKS = {
    "diffuseColor": (0.18, 0.18, 0.18), "emissiveColor": (0.0, 0.0, 0.0), "useSpecularWorkflow": 0,
    "specularColor": (0.0, 0.0, 0.0), "metallic": 0.0, "roughness": 0.5, "clearcoat": 0.0,
    "clearcoatRoughness": 0.01, "opacity": 1.0, "opacityThreshold": 0.0, "ior": 1.5, "normal": (0.0, 0.0, 1.0),
    "displacement": 0.0, "occlusion": 1.0,
    # Not in the specification: the colour of the light a glass (opacity below 1) lets through, and whether the
    # glass is a thin sheet (a window pane: one surface that light crosses on its line, bsdfs/thin_dielectric.py)
    # rather than the boundary of a solid.
    "troupe:transmissionColor": (1.0, 1.0, 1.0), "troupe:thinWalled": False,
    # Also Troupe's own: a specular lobe without Fresnel, its colour reflected at every angle (Cycles' Glossy BSDF).
    "troupe:glossy": False,
}
# Shaders of Troupe's own namespace that combine surfaces, as Blender's Mix Shader and Add Shader do: inputs
# `shader1` and `shader2` connected to the `outputs:surface` of a UsdPreviewSurface or of another of these, and for
# the mix a float `fac` (0: shader1 alone, 1: shader2 alone). A material's outputs:surface may connect to one.
MIX_SHADER, ADD_SHADER = "troupe:MixShader", "troupe:AddShader"
# What a MixShader's fac may connect to besides a value: Blender's Fresnel node (input `ior`, output `fac`) and
# Layer Weight node (input `blend`, outputs `fresnel` and `facing`), evaluated at each hit (render/closures.py).
FRESNEL_NODE, LAYER_WEIGHT_NODE = "troupe:Fresnel", "troupe:LayerWeight"
MAX_MIXTURE_DEPTH = 64
_CONSTANT_FACTOR = (FAC_CONSTANT, 0.0, 1.0, 0.0)  # closures' (kind, parameter, offset, slope) of a factor that is 1
# Inputs that change nothing while they hold their fallback; any other value is unsupported and warned about.
# The rest are either rendered or rightly ignored by a path tracer: occlusion is a rasteriser's hint, and
# clearcoatRoughness and opacityThreshold only act through clearcoat and opacity.
_INERT_AT_FALLBACK = {"clearcoat", "displacement", "normal"}
# A mesh that authors subdivisionScheme "catmullClark" is refined this many times (subdivision.py) unless its
# `troupe:subdivisionLevel` (an int) says otherwise: a quad becomes 64, and a cube's cage renders within 0.6 % of
# a level-6 copy in every region (tests/test_subdivision.py; once, 13 %); fewer times where it would make more
# faces than the second number.
SUBDIVISION_LEVEL, MAX_SUBDIVIDED_FACES = 3, 1 << 21


class SceneError(ValueError):
    """A scene that cannot be rendered correctly; the message names the file and, where there is one, the prim."""


def load_usd(path: str | Path, camera: str | None = None, missing_textures: str | None = None) -> SceneData:
    """Open a .usda/.usdc/.usdz file, payloads loaded, and convert it; raises `SceneError` naming the file.

    `camera` is the path of the UsdGeom.Camera to render through; without it the render settings' camera, else the
    first camera, else a free camera framing the stage's bounds (see `_StageReader._camera`). `missing_textures`,
    "error" or "magenta", says what an image that cannot be read does; None: what the stage's
    `troupe:missingTextures` says, else "error" (the module docstring has the details)."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such file")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)  # payloads too
    except Exception as exc:  # pxr raises Tf.ErrorException with the parser's message
        raise SceneError(f"{path}: cannot be read as USD: {exc}") from exc
    if stage is None:
        raise SceneError(f"{path}: cannot be read as USD")
    return load_stage(stage, str(path), camera=camera, missing_textures=missing_textures)


def load_stage(stage: Usd.Stage, name: str, camera: str | None = None,
               missing_textures: str | None = None) -> SceneData:
    """Convert an open stage (for example one built in memory by the Blender add-on); `name` is used in messages,
    `camera` and `missing_textures` are as for `load_usd`."""
    return _StageReader(stage, name, camera=camera, missing_textures=missing_textures).read()


# ---------------------------------------------------------------------------------------------------------------
class _MeshGeometry:
    """One mesh's triangles in its own space, shared by all its instances."""

    def __init__(self, positions, normals, tri_face, face_count, double_sided, vertex_ids, corners,
                 subdivision: SubdividedMesh | None = None):
        self.positions = positions  # (T, 3, 3) float64
        self.normals = normals  # (T, 3, 3) float64 or None
        self.tri_face = tri_face  # (T,) int64: the face each triangle came from
        self.face_count = face_count
        self.double_sided = double_sided
        # Each triangle's point indices and face-vertex (corner) indices, for the primvars read later: of the
        # refined mesh where the mesh is subdivided (`subdivision`, which refines the primvars the same way).
        self.vertex_ids, self.corners = vertex_ids, corners
        self.subdivision = subdivision
        self.texcoords: dict[str, np.ndarray | None] = {}  # primvar name -> (T, 3, 2) float64, as read
        self.corner_values: dict[tuple, np.ndarray] = {}  # (primvar name, fallback) -> (T, 3, 3) float64


class _StageReader:
    def __init__(self, stage: Usd.Stage, name: str, camera: str | None = None, missing_textures: str | None = None):
        self.stage = stage
        self.name = name
        self.camera_path = camera  # a camera prim's path that overrides the usual choice
        self.time = stage.GetStartTimeCode() if stage.HasAuthoredTimeCodeRange() else Usd.TimeCode.Default()
        self.xforms = UsdGeom.XformCache(self.time)
        self.warnings: list[str] = []
        self.geometry_cache: dict[Sdf.Path, _MeshGeometry] = {}
        self.materials: list[dict] = []
        self.material_names: list[str] = []
        self.material_rows: dict[object, int | None] = {}  # None: a material that is not a UsdPreviewSurface
        self.tri_chunks, self.normal_chunks, self.material_chunks, self.sided_chunks = [], [], [], []
        self.st_chunks: list[np.ndarray | None] = []  # per mesh chunk: its triangles' st, None where none is read
        self.value_chunks: list[np.ndarray | None] = []  # per mesh chunk: its corners' primvar values, or None
        self.visibility_chunks: list[np.ndarray] = []  # per mesh chunk: its triangles' SEEN_BY_* bits
        self.textures = StageTextures(self.warn, self.time, missing=self._missing_textures(missing_textures))
        self.cut_away: set[int] = set()  # material rows a cut-out masks away entirely
        self.closures: list[tuple[int, int, float, float, float]] = []  # [material, row, r, g, b] of mixtures
        self.lights: list[tuple[int, np.ndarray, np.ndarray, tuple[float, float]]] = []
        self.light_visibility: list[int] = []
        self.any_light_prim = False  # a UsdLux light anywhere, rendered or not: then usdview adds no light either
        self.cones: list[tuple[float, float]] = []
        self.environment: tuple[np.ndarray, np.ndarray] | None = None  # a textured dome's map and rotation
        self.cameras: list[Usd.Prim] = []
        self.settings: list[Usd.Prim] = []

    def warn(self, message: str) -> None:
        self.warnings.append(message)
        log.warning("%s: %s", self.name, message)  # how `troupe render` says it: once, naming the file

    # --- traversal ---------------------------------------------------------------------------------------------
    def read(self) -> SceneData:
        it = iter(Usd.PrimRange.Stage(self.stage, Usd.TraverseInstanceProxies()))
        for prim in it:
            type_name = prim.GetTypeName()
            if type_name == "RenderSettings":
                self.settings.append(prim)
            if type_name in _PRUNED_TYPES or self._hidden(prim):
                it.PruneChildren()
                continue
            self.any_light_prim = self.any_light_prim or prim.HasAPI(UsdLux.LightAPI)
            if type_name == "Mesh":
                if prim.HasAPI(UsdLux.LightAPI):
                    self.warn(f"{prim.GetPath()}: LightAPI on a Mesh (a geometry light) is not supported; its "
                              "light is ignored (an emissiveColor material emits)")
                self._add_mesh(prim, self._world(prim)[None])
            elif type_name == "PointInstancer":
                self._add_instancer(prim, self._world(prim)[None])
                it.PruneChildren()
            elif type_name == "Camera":
                self.cameras.append(prim)
            elif type_name in _LIGHT_TYPES:
                self._add_light(prim, _LIGHT_TYPES[type_name])
            elif type_name not in _STRUCTURAL_TYPES:
                self.warn(f"{prim.GetPath()}: {type_name} is not supported; skipped")
                it.PruneChildren()
        return self._assemble()

    def _hidden(self, prim: Usd.Prim) -> bool:
        """Own visibility and purpose only: the traversal prunes below a hidden prim, which is how both inherit."""
        if not prim.IsA(UsdGeom.Imageable):
            return False
        imageable = UsdGeom.Imageable(prim)
        if imageable.GetVisibilityAttr().Get(self.time) == UsdGeom.Tokens.invisible:
            return True
        return imageable.GetPurposeAttr().Get(self.time) in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

    def _ray_visibility(self, prim: Usd.Prim) -> int:
        """The SEEN_BY_* bits of a prim: a kind is off where the prim or an ancestor authors
        troupe:visibility:<kind> false."""
        seen = SEEN_BY_ALL
        while prim and not prim.IsPseudoRoot():
            for bit, kind in enumerate(RAY_KINDS):
                attribute = prim.GetAttribute(f"troupe:visibility:{kind}")
                if attribute and attribute.Get(self.time) is False:
                    seen &= ~(1 << bit)
            prim = prim.GetParent()
        return seen

    def _world(self, prim: Usd.Prim) -> np.ndarray:
        """Local-to-world as a row-vector matrix (USD's convention: p_world = [p, 1] @ M)."""
        return np.array(self.xforms.GetLocalToWorldTransform(prim), dtype=np.float64)

    # --- meshes ------------------------------------------------------------------------------------------------
    def _add_mesh(self, prim: Usd.Prim, world: np.ndarray, label: str | None = None) -> None:
        """Add the mesh once per row-vector matrix in `world` (K, 4, 4)."""
        geometry = self._geometry(prim)
        if geometry is None or len(geometry.positions) == 0 or len(world) == 0:
            return
        label = label or str(prim.GetPath())
        singular = ~(np.abs(np.linalg.det(world[:, :3, :3])) > 0)
        if singular.any():
            self.warn(f"{label}: {int(singular.sum())} placements with a singular transform skipped")
            world = world[~singular]
            if len(world) == 0:
                return
        face_material = self._face_materials(prim, geometry.face_count)
        tri_material = face_material[geometry.tri_face]
        st = self._texcoords(prim, geometry, tri_material)
        values = self._corner_values(prim, geometry, tri_material)

        linear = world[:, :3, :3]
        mirrored = np.linalg.det(linear) < 0
        pts = geometry.positions.reshape(-1, 3)
        tris = np.einsum("nj,kji->kni", pts, linear) + world[:, None, 3, :3]
        tris = tris.reshape(len(world), -1, 3, 3)
        tris[mirrored] = tris[mirrored][:, :, ::-1]
        if geometry.normals is None:
            normals = None
        else:
            inv_t = np.linalg.inv(linear).transpose(0, 2, 1)
            normals = np.einsum("nj,kji->kni", geometry.normals.reshape(-1, 3), inv_t).reshape(tris.shape)
            normals[mirrored] = normals[mirrored][:, :, ::-1]

        tris32 = tris.reshape(-1, 3, 3).astype(np.float32)
        keep = _non_degenerate(tris32)
        dropped = int((~keep).sum())
        if dropped:
            self.warn(f"{label}: {dropped} degenerate (zero-area) triangles dropped")
        if self.cut_away:
            keep &= ~np.isin(np.tile(tri_material, len(world)), list(self.cut_away))
        tris32 = tris32[keep]
        face_normals = _face_normals(tris32)
        if normals is None:
            shading = np.repeat(face_normals[:, None, :], 3, axis=1)
        else:
            shading, bad = _unit_or_fallback(normals.reshape(-1, 3, 3)[keep], face_normals)
            if bad:
                self.warn(f"{label}: {bad} zero or non-finite normals replaced by the face normal")
        self.tri_chunks.append(tris32)
        self.normal_chunks.append(shading.astype(np.float32))
        self.material_chunks.append(np.tile(tri_material, len(world))[keep])
        self.sided_chunks.append(np.full(len(tris32), geometry.double_sided))
        self.visibility_chunks.append(np.full(len(tris32), self._mesh_visibility(prim, label, tri_material), np.uint8))
        self.st_chunks.append(None if st is None else _per_placement(st, mirrored, keep))
        self.value_chunks.append(None if values is None else _per_placement(values, mirrored, keep))

    def _mesh_visibility(self, prim: Usd.Prim, label: str, tri_material: np.ndarray) -> int:
        """A mesh's SEEN_BY_* bits; an emitting mesh keeps diffuse, glossy and transmission (see the module doc)."""
        seen = self._ray_visibility(prim)
        kept = SEEN_BY_ALL & ~(SEEN_BY_CAMERA | SEEN_BY_SHADOW)
        if seen & kept != kept and any(self._emits(m) for m in np.unique(tri_material)):
            self.warn(f"{label}: an emitting mesh is hidden from {_ray_kinds(kept & ~seen)} rays; only its camera "
                      "and shadow visibility are applied, so those rays still see it")
            seen |= kept
        return seen

    def _emits(self, row: int) -> bool:
        return max(_rgb(self.materials[row]["emissiveColor"])) > 0.0 or \
            layout.EMISSION in self.textures.bindings.get(row, {})

    def _texcoords(self, prim: Usd.Prim, geometry: _MeshGeometry, tri_material: np.ndarray) -> np.ndarray | None:
        """(T, 3, 2) st of the mesh's triangles from the primvar its textured materials read; None when no
        material of it is textured."""
        return self._read_once(prim, tri_material, self.textures.varnames, geometry.texcoords, str,
                               lambda name: self._read_st(prim, geometry, name))

    def _corner_values(self, prim: Usd.Prim, geometry: _MeshGeometry, tri_material: np.ndarray) -> np.ndarray | None:
        """(T, 3, 3) values at the mesh's triangles' corners of the primvar its materials' UsdPrimvarReaders read
        (the reader's fallback where the mesh has none); None when no material of it reads one."""
        return self._read_once(prim, tri_material, self.textures.primvars, geometry.corner_values,
                               lambda reader: reader[0],
                               lambda reader: self._read_corner_values(prim, geometry, *reader))

    def _read_once(self, prim: Usd.Prim, tri_material: np.ndarray, by_material: dict, cache: dict, name, read):
        """What the mesh's materials read of it (`by_material`: material row → what it reads, `name` of which is
        the primvar's), read once per mesh (`cache`); one of them, with a warning, when they read different
        primvars; None when none of its materials reads any."""
        wanted = {by_material[m] for m in np.unique(tri_material) if m in by_material}
        if not wanted:
            return None
        chosen = sorted(wanted)[0]
        if len(wanted) > 1:
            self.warn(f"{prim.GetPath()}: its materials read the primvars {', '.join(sorted(map(name, wanted)))}; "
                      f"all read {name(chosen)!r}")
        if chosen not in cache:
            cache[chosen] = read(chosen)
        return cache[chosen]

    def _read_corner_values(self, prim: Usd.Prim, geometry: _MeshGeometry, name: str, fallback: tuple):
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        filled = np.broadcast_to(np.array(fallback, np.float64), (len(geometry.positions), 3, 3)).copy()
        if not (primvar and primvar.HasValue()):
            self.warn(f"{prim.GetPath()}: a UsdPrimvarReader reads its primvar {name!r}, which it does not have; "
                      f"the reader's fallback {_vec(fallback)} is used")
            return filled
        values = np.asarray(primvar.ComputeFlattened(self.time) or [], dtype=np.float64)
        values = values.reshape(len(values), -1) if values.size else values.reshape(0, 3)
        if values.shape[1] == 1:
            values = np.repeat(values, 3, axis=1)
        at_corners = self._at_corners(primvar, values, geometry) if values.shape[1] == 3 else None
        if at_corners is None:
            self.warn(f"{prim.GetPath()}: primvar {name!r} ({len(values)} values of {values.shape[1]}, "
                      f"{primvar.GetInterpolation()}) does not fit the mesh; the reader's fallback {_vec(fallback)} "
                      "is used")
            return filled
        return np.nan_to_num(at_corners)

    def _read_st(self, prim: Usd.Prim, geometry: _MeshGeometry, name: str) -> np.ndarray:
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        zeros = np.zeros((len(geometry.positions), 3, 2))
        if not (primvar and primvar.HasValue()):
            self.warn(f"{prim.GetPath()}: textured, but has no primvar {name!r}; its textures read st (0, 0)")
            return zeros
        values = np.asarray(primvar.ComputeFlattened(self.time) or [], dtype=np.float64)
        values = values.reshape(-1, values.shape[-1] if values.ndim > 1 else 1)[:, :2]
        at_corners = self._at_corners(primvar, values, geometry) if values.shape[1] == 2 else None
        if at_corners is None:
            self.warn(f"{prim.GetPath()}: primvar {name!r} ({len(values)} values, {primvar.GetInterpolation()}) does "
                      "not fit the mesh; its textures read st (0, 0)")
            return zeros
        return np.nan_to_num(at_corners)

    def _at_corners(self, primvar: UsdGeom.Primvar, values: np.ndarray, geometry: _MeshGeometry):
        """(T, 3, k) a primvar's flattened values (N, k) at the mesh's triangles' corners, refined with the mesh
        where it is subdivided; None for an interpolation not supported or too few values."""
        interpolation = primvar.GetInterpolation()
        lookup = {
            UsdGeom.Tokens.vertex: geometry.vertex_ids, UsdGeom.Tokens.varying: geometry.vertex_ids,
            UsdGeom.Tokens.faceVarying: geometry.corners,
            UsdGeom.Tokens.uniform: np.repeat(geometry.tri_face[:, None], 3, axis=1),
            UsdGeom.Tokens.constant: np.zeros_like(geometry.vertex_ids),
        }
        subdivision = geometry.subdivision
        if interpolation not in lookup:
            return None
        if subdivision is None or interpolation in (UsdGeom.Tokens.uniform, UsdGeom.Tokens.constant):
            ids = lookup[interpolation]
            return values[ids] if len(values) > ids.max(initial=-1) else None
        if interpolation == UsdGeom.Tokens.faceVarying:
            corner_count = len(subdivision.kept_corners)
            if len(values) < corner_count:
                return None
            indices = np.asarray(primvar.GetIndices(self.time) if primvar.IsIndexed() else [], np.int64)
            if len(indices) != corner_count:
                indices = np.arange(corner_count)
            own = np.zeros((indices.max(initial=-1) + 1, values.shape[1]))
            own[indices] = values[:corner_count]
            return subdivision.face_varying(own, indices)[geometry.corners]
        if len(values) < subdivision.point_count:
            return None
        refine = subdivision.vertex if interpolation == UsdGeom.Tokens.vertex else subdivision.varying
        return refine(values[:subdivision.point_count])[geometry.vertex_ids]

    def _geometry(self, prim: Usd.Prim) -> _MeshGeometry | None:
        key = prim.GetPrimInPrototype().GetPath() if prim.IsInstanceProxy() else prim.GetPath()
        if key not in self.geometry_cache:
            self.geometry_cache[key] = self._triangulate(prim)
        return self.geometry_cache[key]

    def _triangulate(self, prim: Usd.Prim) -> _MeshGeometry | None:
        mesh = UsdGeom.Mesh(prim)
        path = prim.GetPath()
        points = np.asarray(mesh.GetPointsAttr().Get(self.time) or [], dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(self.time) or [], dtype=np.int64)
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(self.time) or [], dtype=np.int64)
        if len(counts) == 0:
            return None
        if counts.min() < 0 or counts.sum() != len(indices):
            raise SceneError(f"{self.name}: {path}: faceVertexCounts sum to {counts.sum()} but there are "
                             f"{len(indices)} faceVertexIndices")
        if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
            bad = indices[(indices < 0) | (indices >= len(points))][0]
            raise SceneError(f"{self.name}: {path}: faceVertexIndices holds {bad}, out of range for "
                             f"{len(points)} points")
        small = counts < 3
        if small.any():
            self.warn(f"{path}: {int(small.sum())} faces with fewer than 3 vertices dropped")
        face_count = len(counts)
        subdivision = self._subdivision(mesh, counts, indices, len(points))
        if subdivision is not None:
            points = subdivision.vertex(points)
            counts, indices = subdivision.points.counts, subdivision.points.indices
        tri_per_face = np.maximum(counts - 2, 0)
        face_start = np.cumsum(counts) - counts
        tri_face = np.repeat(np.arange(len(counts)), tri_per_face)
        k = np.arange(len(tri_face)) - np.repeat(np.cumsum(tri_per_face) - tri_per_face, tri_per_face)
        first = face_start[tri_face]
        corners = np.stack([first, first + k + 1, first + k + 2], axis=1)  # (T, 3) face-vertex (corner) ids
        if mesh.GetOrientationAttr().Get(self.time) == UsdGeom.Tokens.leftHanded:
            corners = corners[:, ::-1]
        vertex_ids = indices[corners]
        positions = points[vertex_ids]

        finite = np.isfinite(positions).all(axis=(1, 2))
        if not finite.all():
            self.warn(f"{path}: {int((~finite).sum())} triangles with NaN/Inf points dropped")
        if subdivision is None:
            normals = self._normals(mesh, len(points), len(counts), len(indices), vertex_ids, corners, tri_face)
        else:
            normals = _smooth_normals(positions, vertex_ids, subdivision.points.creased, len(points))
            tri_face = subdivision.points.parent_face[tri_face]
        positions, tri_face = positions[finite], tri_face[finite]
        if normals is not None:
            normals = normals[finite]
        double_sided = bool(mesh.GetDoubleSidedAttr().Get(self.time))
        return _MeshGeometry(positions, normals, tri_face, face_count, double_sided, vertex_ids[finite],
                             corners[finite], subdivision)

    def _subdivision(self, mesh: UsdGeom.Mesh, counts, indices, point_count) -> SubdividedMesh | None:
        """The mesh's Catmull–Clark refinement (subdivision.py), at its `troupe:subdivisionLevel` (else
        SUBDIVISION_LEVEL, fewer where that would pass MAX_SUBDIVIDED_FACES); None for a mesh that is not
        subdivided. USD ignores the normals of a subdivided mesh; so does this."""
        path, scheme = mesh.GetPath(), mesh.GetSubdivisionSchemeAttr().Get(self.time)
        if scheme in (UsdGeom.Tokens.none, UsdGeom.Tokens.bilinear) or \
                not mesh.GetSubdivisionSchemeAttr().HasAuthoredValue():
            return None
        if scheme != UsdGeom.Tokens.catmullClark:
            self.warn(f"{path}: subdivisionScheme {scheme!r} is not supported; Catmull-Clark is used")
        authored = mesh.GetPrim().GetAttribute("troupe:subdivisionLevel")
        asked = int(authored.Get(self.time)) if authored and authored.HasAuthoredValue() else SUBDIVISION_LEVEL
        level = max(asked, 0)
        while level > 0 and int(counts[counts >= 3].sum()) * 4 ** (level - 1) > MAX_SUBDIVIDED_FACES:
            level -= 1
        if level < asked:
            self.warn(f"{path}: subdivided {level} times, not {asked}: that would make more than "
                      f"{MAX_SUBDIVIDED_FACES} faces")
        if level == 0:
            return None
        boundary = mesh.GetInterpolateBoundaryAttr().Get(self.time)
        if boundary == UsdGeom.Tokens.none:
            self.warn(f"{path}: interpolateBoundary 'none' is not supported; 'edgeOnly' is used")
        creases = _creases(mesh, self.time, point_count)
        corner_ids = np.asarray(mesh.GetCornerIndicesAttr().Get(self.time) or [], np.int64)
        corner_sharpness = np.asarray(mesh.GetCornerSharpnessesAttr().Get(self.time) or [], np.float64)
        holes = np.asarray(mesh.GetHoleIndicesAttr().Get(self.time) or [], np.int64)
        if len(corner_ids) != len(corner_sharpness) or creases is None or \
                (len(corner_ids) and (corner_ids.min() < 0 or corner_ids.max() >= point_count)):
            self.warn(f"{path}: its creases or corners do not fit the mesh; subdivided without them")
            creases, corner_ids, corner_sharpness = None, corner_ids[:0], corner_sharpness[:0]
        linear = mesh.GetFaceVaryingLinearInterpolationAttr().Get(self.time) == UsdGeom.Tokens.all
        return SubdividedMesh(counts, indices, point_count, level, creases=creases,
                              corners=(corner_ids, corner_sharpness),
                              boundary_corners=boundary not in (UsdGeom.Tokens.edgeOnly, UsdGeom.Tokens.none),
                              holes=holes, face_varying_linear=linear)

    def _normals(self, mesh, n_points, n_faces, n_corners, vertex_ids, corners, tri_face) -> np.ndarray | None:
        primvar = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
        if primvar and primvar.HasAuthoredValue():
            values, interpolation = primvar.ComputeFlattened(self.time), primvar.GetInterpolation()
        elif mesh.GetNormalsAttr().HasAuthoredValue():
            values, interpolation = mesh.GetNormalsAttr().Get(self.time), mesh.GetNormalsInterpolation()
        else:
            return None
        values = np.asarray(values if values is not None else [], dtype=np.float64).reshape(-1, 3)
        lookup = {
            UsdGeom.Tokens.vertex: (vertex_ids, n_points), UsdGeom.Tokens.varying: (vertex_ids, n_points),
            UsdGeom.Tokens.faceVarying: (corners, n_corners),
            UsdGeom.Tokens.uniform: (np.repeat(tri_face[:, None], 3, axis=1), n_faces),
            UsdGeom.Tokens.constant: (np.zeros_like(vertex_ids), 1),
        }
        if interpolation not in lookup:
            self.warn(f"{mesh.GetPath()}: normals with interpolation {interpolation!r} not supported; flat normals")
            return None
        ids, needed = lookup[interpolation]
        if len(values) < needed:
            self.warn(f"{mesh.GetPath()}: {len(values)} {interpolation} normals, {needed} needed; flat normals")
            return None
        return values[ids]

    # --- point instancers ----------------------------------------------------------------------------------------
    def _add_instancer(self, prim: Usd.Prim, worlds: np.ndarray) -> None:
        """Add every visible instance, once per row-vector matrix in `worlds` (the instancer's own placements)."""
        instancer = UsdGeom.PointInstancer(prim)
        prototypes = instancer.GetPrototypesRel().GetForwardedTargets()
        proto_indices = np.asarray(instancer.GetProtoIndicesAttr().Get(self.time) or [], dtype=np.int64)
        # The prototype root's own transform is applied below, with the rest of the prototype's hierarchy.
        xforms = instancer.ComputeInstanceTransformsAtTime(self.time, self.time,
                                                           UsdGeom.PointInstancer.ExcludeProtoXform,
                                                           UsdGeom.PointInstancer.IgnoreMask)
        if xforms is None or len(xforms) != len(proto_indices):
            self.warn(f"{prim.GetPath()}: PointInstancer attributes are inconsistent; skipped")
            return
        if len(proto_indices) and (proto_indices.min() < 0 or proto_indices.max() >= len(prototypes)):
            raise SceneError(f"{self.name}: {prim.GetPath()}: protoIndices out of range for "
                             f"{len(prototypes)} prototypes")
        instance_xforms = np.array(xforms, dtype=np.float64).reshape(-1, 4, 4)
        mask = np.asarray(instancer.ComputeMaskAtTime(self.time) or [True] * len(proto_indices), dtype=bool)
        for p, proto_path in enumerate(prototypes):
            chosen = instance_xforms[(proto_indices == p) & mask]
            proto = self.stage.GetPrimAtPath(proto_path)
            if len(chosen) == 0 or not proto:
                continue
            placements = (chosen[None] @ worlds[:, None]).reshape(-1, 4, 4)
            anchor = proto.GetParent()
            it = iter(Usd.PrimRange(proto, Usd.TraverseInstanceProxies()))
            for sub in it:
                type_name = sub.GetTypeName()
                if type_name in _PRUNED_TYPES or self._hidden(sub):
                    it.PruneChildren()
                    continue
                relative = np.array(self.xforms.ComputeRelativeTransform(sub, anchor)[0])
                if type_name == "Mesh":
                    self._add_mesh(sub, relative @ placements, f"{prim.GetPath()} prototype {sub.GetPath()}")
                elif type_name == "PointInstancer":
                    self._add_instancer(sub, relative @ placements)
                    it.PruneChildren()
                elif type_name not in _STRUCTURAL_TYPES:
                    self.warn(f"{sub.GetPath()}: {type_name} inside a PointInstancer prototype is not supported; "
                              "skipped")
                    it.PruneChildren()

    # --- materials -----------------------------------------------------------------------------------------------
    def _face_materials(self, prim: Usd.Prim, face_count: int) -> np.ndarray:
        binding = UsdShade.MaterialBindingAPI(prim)
        face_material = np.full(face_count, self._material_row(binding.ComputeBoundMaterial()[0], prim),
                                dtype=np.int32)
        for subset in binding.GetMaterialBindSubsets():
            material = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
            if not material:
                continue
            faces = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], dtype=np.int64)
            if len(faces) and (faces.min() < 0 or faces.max() >= face_count):
                raise SceneError(f"{self.name}: {subset.GetPath()}: GeomSubset face index out of range for "
                                 f"{face_count} faces")
            face_material[faces] = self._material_row(material, prim)
        return face_material

    def _material_row(self, material: UsdShade.Material, prim: Usd.Prim) -> int:
        if material:
            key = material.GetPath()
            if key not in self.material_rows:
                other = self._other_surface(material)
                if other:  # one warning per material; each prim that uses it gets its own displayColor
                    self.warn(f"{key}: {other}, not UsdPreviewSurface (not supported); the prim's displayColor "
                              "(else the default grey) is used")
                    self.material_rows[key] = None
                else:
                    self.material_rows[key] = self._add_surface(str(key), material)
            if self.material_rows[key] is not None:
                return self.material_rows[key]
        color = self._display_color(prim)
        key = ("displayColor", color)
        if key not in self.material_rows:
            values = dict(_PREVIEW_FALLBACKS, diffuseColor=color)
            name = "default" if color == _PREVIEW_FALLBACKS["diffuseColor"] else f"displayColor{color}"
            self.material_rows[key] = self._add_material(name, values)
        return self.material_rows[key]

    def _other_surface(self, material: UsdShade.Material) -> str | None:
        """What the material's surface is when it is not a UsdPreviewSurface (a MaterialX standard_surface, another
        shader id, or only a render context's output such as outputs:mtlx:surface); None for a UsdPreviewSurface
        and for no surface at all (which `_preview_surface` handles)."""
        shader = material.ComputeSurfaceSource()[0]  # the universal outputs:surface
        through = ""
        if not shader:
            for output in material.GetSurfaceOutputs():  # outputs:<context>:surface
                context = output.GetBaseName().rpartition(":")[0]
                shader = _surface_source(material, context) if context else None
                if shader:
                    through = f" (through outputs:{output.GetBaseName()})"
                    break
        if not shader:
            return None
        shader_id = shader.GetShaderId()
        if shader_id in ("UsdPreviewSurface", MIX_SHADER, ADD_SHADER):
            return None
        described = (f"has id {shader_id!r}" if shader_id
                     else f"has no id (implementation source {shader.GetImplementationSource()!r})")
        return f"shader {shader.GetPath()} {described}{through}"

    def _display_color(self, prim: Usd.Prim) -> tuple[float, float, float]:
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        if not (primvar and primvar.HasAuthoredValue()):
            return _PREVIEW_FALLBACKS["diffuseColor"]
        values = np.asarray(primvar.ComputeFlattened(self.time) or [], dtype=np.float64).reshape(-1, 3)
        values = values[np.isfinite(values).all(axis=1)]
        if len(values) == 0:
            return _PREVIEW_FALLBACKS["diffuseColor"]
        if len(values) > 1 and not np.all(values == values[0]):
            self.warn(f"{prim.GetPath()}: varying displayColor is not supported; its mean is used")
        return tuple(round(float(c), 6) for c in values.mean(axis=0))

    def _add_material(self, name: str, values: dict) -> int:
        self.materials.append(values)
        self.material_names.append(name)
        return len(self.materials) - 1

    def _add_surface(self, name: str, material: UsdShade.Material) -> int:
        """A material's row: a UsdPreviewSurface's, its textures bound to it, or a mixture's (`_add_mixture`)."""
        shader = material.ComputeSurfaceSource()[0]
        if shader and shader.GetShaderId() in (MIX_SHADER, ADD_SHADER):
            return self._add_mixture(name, shader)
        return self._add_preview_surface(name, shader)

    def _add_mixture(self, name: str, shader: UsdShade.Shader) -> int:
        """A troupe:MixShader or troupe:AddShader tree: a row of its own for each UsdPreviewSurface at its leaves,
        the material's closures (render/closures.py) weighted down the tree, and the material's own row, which
        holds the weighted sum of the leaves' emission and scatters nothing itself."""
        leaves: list[tuple[UsdShade.Shader, np.ndarray, tuple]] = []
        self._closure_leaves(name, shader, np.ones(3), _CONSTANT_FACTOR, leaves, depth=0)
        emission = np.zeros(3)
        closures = []
        for leaf, weight, factor in leaves:
            row = self._add_preview_surface(f"{name}:{leaf.GetPath().MakeRelativePath(Sdf.Path(name))}", leaf)
            values = self.materials[row]
            emitted = weight * np.asarray(_rgb(values["emissiveColor"]))
            if emitted.any() and factor != _CONSTANT_FACTOR:
                self.warn(f"{name}: {leaf.GetPath()} emits through a Fac that depends on the viewing angle; its "
                          "emission is weighted by the Fac's mean over the angles instead")
                emitted *= factor[2] + 0.5 * factor[3]
            emission += emitted
            if layout.EMISSION in self.textures.bindings.get(row, {}):
                self.warn(f"{name}: {leaf.GetPath()}'s emission texture is not read inside a mixture; its mean "
                          "is used")
            if _scatters(values) or self.textures.bindings.get(row):
                closures.append((row, *weight, *factor))
        own = self._add_material(name, dict(_PREVIEW_FALLBACKS, diffuseColor=(0.0, 0.0, 0.0),
                                            emissiveColor=tuple(emission)))
        self.closures.extend((own, *closure) for closure in closures)
        if not closures:  # nothing scatters: the material is its own row, black apart from its emission
            self.closures.append((own, own, 0.0, 0.0, 0.0, *_CONSTANT_FACTOR))
        return own

    def _closure_leaves(self, name: str, shader: UsdShade.Shader, weight: np.ndarray, factor: tuple, leaves: list,
                        depth: int) -> None:
        """The UsdPreviewSurfaces under `shader`, each with its weight and angle factor (render/closures.py's
        (kind, parameter, offset, slope))."""
        shader_id = shader.GetShaderId()
        if shader_id == "UsdPreviewSurface":
            leaves.append((shader, weight, factor))
            return
        if shader_id not in (MIX_SHADER, ADD_SHADER):
            self.warn(f"{name}: {shader.GetPath()} has id {shader_id!r}, which a mixture cannot hold; left out")
            return
        if depth > MAX_MIXTURE_DEPTH:
            raise SceneError(f"{self.name}: {name}: mixtures nested deeper than {MAX_MIXTURE_DEPTH} at "
                             f"{shader.GetPath()} (a cycle?)")
        sides = (("shader1", 1.0, factor), ("shader2", 1.0, factor))
        if shader_id == MIX_SHADER:
            fac_input = shader.GetInput("fac")
            angle = self._angle_fac(name, fac_input)
            if angle is not None and factor == _CONSTANT_FACTOR:
                sides = (("shader1", 1.0, (*angle, 1.0, -1.0)), ("shader2", 1.0, (*angle, 0.0, 1.0)))
            else:
                if angle is not None:
                    self.warn(f"{name}: {shader.GetPath()}'s Fac depends on the viewing angle inside another such "
                              "mixture (not supported); 0.5 is used")
                    fac = 0.5
                else:
                    fac = self._input_value(name, fac_input) if fac_input else None
                fac = min(max(float(0.5 if fac is None else fac), 0.0), 1.0)
                sides = (("shader1", 1.0 - fac, factor), ("shader2", fac, factor))
        for input_name, share, side_factor in sides:
            source = _connected_shader(shader.GetInput(input_name))
            if source is None:
                # Blender's Mix and Add Shader: an unconnected side is no shader, which scatters and emits nothing.
                continue
            if share > 0.0:
                self._closure_leaves(name, source, weight * share, side_factor, leaves, depth + 1)

    def _angle_fac(self, name: str, fac) -> tuple[int, float] | None:
        """(kind, parameter) of a Mix's Fac connected to troupe:Fresnel (its ior) or troupe:LayerWeight (its
        blend; output fresnel or facing), else None."""
        if not fac or not fac.HasConnectedSource():
            return None
        source, output, _ = fac.GetConnectedSource()
        node = UsdShade.Shader(source.GetPrim())
        node_id = node.GetShaderId() if node else None
        if node_id == FRESNEL_NODE:
            return FAC_FRESNEL, float(self._input_value(name, node.GetInput("ior")) or 1.5)
        if node_id == LAYER_WEIGHT_NODE and output in ("fresnel", "facing"):
            blend = float(self._input_value(name, node.GetInput("blend")) or 0.0) if node.GetInput("blend") else 0.5
            return (FAC_LAYER_FRESNEL if output == "fresnel" else FAC_LAYER_FACING), blend
        return None

    def _add_preview_surface(self, name: str, shader) -> int:
        """A UsdPreviewSurface's row, its textures bound to it."""
        textured: list[tuple[str, UsdShade.Shader, str]] = []
        values = self._preview_surface(name, shader, textured)
        row = self._add_material(name, values)
        if textured:
            from .images import ImageError  # OpenImageIO is loaded only for scenes with images
        for input_name, shader, output in textured:
            try:
                mean = self.textures.bind(row, name, input_name, shader, output)
            except ImageError as err:
                raise SceneError(f"{self.name}: {err}") from None
            if mean is not None and input_name == "emissiveColor":
                values["emissiveColor"] = tuple(max(c, 0.0) for c in mean)  # what chooses emitters by power
        threshold = float(values["opacityThreshold"])
        opacity_textured = any(input_name == "opacity" for input_name, *_ in textured)
        if threshold > 0.0 and not opacity_textured and float(values["opacity"]) < threshold:
            self.cut_away.add(row)  # a cut-out masked everywhere: nothing of it is rendered
        if bool(values["troupe:thinWalled"]) and float(values["roughness"]) > 0.0 and float(values["opacity"]) < 1.0:
            self.warn(f"{name}: a thin-walled glass is smooth; its roughness {float(values['roughness']):g} is used "
                      "only by its opaque part")
        return row

    def _preview_surface(self, name: str, shader, textured: list) -> dict:
        """A material's UsdPreviewSurface inputs; those read from a UsdUVTexture are added to `textured` as
        (input name, texture shader, output name)."""
        if not shader:
            self.warn(f"{name}: no surface shader; the UsdPreviewSurface fallbacks are used")
            return dict(_PREVIEW_FALLBACKS)
        shader_id = shader.GetIdAttr().Get()
        if shader_id != "UsdPreviewSurface":
            self.warn(f"{name}: shader {shader.GetPath()} has id {shader_id!r}, not UsdPreviewSurface; "
                      "the UsdPreviewSurface fallbacks are used")
            return dict(_PREVIEW_FALLBACKS)
        values = dict(_PREVIEW_FALLBACKS)
        for shader_input in shader.GetInputs():
            input_name = shader_input.GetBaseName()
            if input_name not in _PREVIEW_FALLBACKS:
                self.warn(f"{name}: UsdPreviewSurface input {input_name!r} is not supported; ignored")
                continue
            source = texture_source(shader_input) if input_name in layout.INPUT_NAMES else None
            if source is not None:  # its own value stays, for where the texture cannot be bound
                textured.append((input_name, *source))
                value = shader_input.Get(self.time)
                value = None if value is None else _plain(value)
            else:
                value = self._input_value(name, shader_input)
            if value is None:
                continue
            if input_name in _INERT_AT_FALLBACK:
                if np.any(np.asarray(value) != _PREVIEW_FALLBACKS[input_name]):
                    self.warn(f"{name}: {input_name} = {value} is not supported; rendered as "
                              f"{_PREVIEW_FALLBACKS[input_name]}")
                continue
            values[input_name] = value
        return values

    def _input_value(self, material_name, shader_input: UsdShade.Input):
        """The input's value, following connections to material interface inputs; a texture gives a warning."""
        if shader_input.HasConnectedSource():
            for attr in shader_input.GetValueProducingAttributes():
                if UsdShade.Utils.GetType(attr.GetName()) == UsdShade.AttributeType.Output:
                    self.warn(f"{material_name}: {shader_input.GetBaseName()} is connected to "
                              f"{attr.GetPrim().GetPath()} (textures and shader networks are not supported); "
                              "its own value is used")
                    break
                if attr.HasAuthoredValue():
                    return _plain(attr.Get(self.time))
        value = shader_input.Get(self.time)
        return None if value is None else _plain(value)

    # --- lights --------------------------------------------------------------------------------------------------
    def _add_light(self, prim: Usd.Prim, kind: int) -> None:
        light = UsdLux.LightAPI(prim)
        path = prim.GetPath()
        scalar = _get(light.GetIntensityAttr(), self.time, 1.0) * 2.0 ** _get(light.GetExposureAttr(), self.time, 0.0)
        color = np.array(_get(light.GetColorAttr(), self.time, (1.0, 1.0, 1.0)), dtype=np.float64)
        if _get(light.GetEnableColorTemperatureAttr(), self.time, False):
            kelvin = _get(light.GetColorTemperatureAttr(), self.time, 6500.0)
            color = color * (np.array(UsdLux.BlackbodyTemperatureAsRgb(kelvin))
                             / np.array(UsdLux.BlackbodyTemperatureAsRgb(6500.0)))
        radiance = color * scalar
        normalize = bool(_get(light.GetNormalizeAttr(), self.time, False))
        cone = self._cone(prim, kind)
        rigid, axis_scale = _orthonormal(self._world(prim))
        if rigid is None:
            self.warn(f"{path}: singular transform; light skipped")
            return

        if kind == RECT:
            rect = UsdLux.RectLight(prim)
            if rect.GetTextureFileAttr().Get(self.time):
                self.warn(f"{path}: RectLight texture:file is not supported; its colour is used")
            size = (_get(rect.GetWidthAttr(), self.time, 1.0) * axis_scale[0],
                    _get(rect.GetHeightAttr(), self.time, 1.0) * axis_scale[1])
            area = size[0] * size[1]
        elif kind == DISK:
            radius = _get(UsdLux.DiskLight(prim).GetRadiusAttr(), self.time, 0.5)
            if not math.isclose(axis_scale[0], axis_scale[1], rel_tol=1e-6):
                self.warn(f"{path}: non-uniform scale of a DiskLight; rendered as a disk of the same area")
            size = (radius * math.sqrt(axis_scale[0] * axis_scale[1]), 0.0)
            area = math.pi * size[0] ** 2
        elif kind == SPHERE:
            sphere = UsdLux.SphereLight(prim)
            if not (math.isclose(axis_scale[0], axis_scale[1], rel_tol=1e-6)
                    and math.isclose(axis_scale[0], axis_scale[2], rel_tol=1e-6)):
                self.warn(f"{path}: non-uniform scale of a SphereLight; rendered with the mean radius")
            radius = _get(sphere.GetRadiusAttr(), self.time, 0.5) * float(np.mean(axis_scale))
            area = 4.0 * math.pi * radius ** 2
            if _get(sphere.GetTreatAsPointAttr(), self.time, False) or radius == 0.0:
                if radius > 0.0:  # a point with the sphere's power: intensity = L * projected area
                    radiance = radiance * (math.pi * radius ** 2) / (area if normalize else 1.0)
                normalize, size = False, (0.0, 0.0)
            else:
                size = (radius, 0.0)
        elif kind == DISTANT:
            angle = math.radians(_get(UsdLux.DistantLight(prim).GetAngleAttr(), self.time, 0.53))
            if not normalize and angle > 0.0:  # a disk of this radiance, seen by a surface facing it
                radiance = radiance * math.pi * math.sin(angle / 2.0) ** 2
            normalize, size = False, (angle / 2.0, 0.0)
        else:  # DOME
            normalize, size = False, (1.0 if self._environment_of(prim, rigid) else 0.0, 0.0)
        if normalize:
            if area <= 0.0:
                self.warn(f"{path}: normalized light has zero area; skipped")
                return
            radiance = radiance / area
        if not np.isfinite(radiance).all() or not all(math.isfinite(s) for s in size):
            self.warn(f"{path}: non-finite light parameters; skipped")
            return
        self.lights.append((kind, rigid, radiance, size))
        self.cones.append(cone)
        seen = self._ray_visibility(prim)
        if seen | SEEN_BY_CAMERA != SEEN_BY_ALL:
            self.warn(f"{path}: a light hidden from {_ray_kinds(SEEN_BY_ALL & ~(seen | SEEN_BY_CAMERA))} rays is "
                      "not supported; only its camera visibility is applied")
        self.light_visibility.append(seen | (SEEN_BY_ALL & ~SEEN_BY_CAMERA))

    def _environment_of(self, prim: Usd.Prim, rigid) -> bool:
        """Read a DomeLight's lat-long texture as the scene's environment map; False if it shows none (no texture,
        another format, or another dome's map already taken)."""
        dome = UsdLux.DomeLight(prim)
        texture = dome.GetTextureFileAttr().Get(self.time) if dome else None
        if not (texture and texture.path):
            return False
        path = prim.GetPath()
        texture_format = _get(dome.GetTextureFormatAttr(), self.time, "automatic")
        if texture_format not in ("automatic", "latlong"):
            self.warn(f"{path}: DomeLight texture:format {texture_format!r} is not supported (only latlong); its "
                      "colour is used")
            return False
        if self.environment is not None:
            self.warn(f"{path}: a second DomeLight with a texture; only the first one's map is shown, this one "
                      "gives its colour")
            return False
        file = texture.resolvedPath or str(Path(self.stage.GetRootLayer().realPath).parent / texture.path)
        from .images import ImageError, read_image  # OpenImageIO is loaded only for scenes with images

        try:
            image = read_image(file, "auto", used_by=f"DomeLight {path}")
        except ImageError as err:
            if self.textures.missing != "magenta":
                raise SceneError(str(err)) from None
            self.warn(f"{err}; rendered magenta, as Cycles renders an image it cannot read")
            image = np.array(MISSING_RGBA, np.float32).reshape(1, 1, 4)
        world_from_map = np.asarray(rigid, np.float64).T[:3, :3]
        self.environment = (np.ascontiguousarray(image[..., :3]), world_from_map)
        return True

    def _cone(self, prim: Usd.Prim, kind: int) -> tuple[float, float]:
        """(cos of the cone's half angle, softness) of a shaped light; (-1, 0) for an unshaped one."""
        if not prim.HasAPI(UsdLux.ShapingAPI):
            return (-1.0, 0.0)
        shaping = UsdLux.ShapingAPI(prim)
        path = prim.GetPath()
        if _get(shaping.GetShapingFocusAttr(), self.time, 0.0) != 0.0 or \
                _get(shaping.GetShapingIesFileAttr(), self.time, None):
            self.warn(f"{path}: light shaping focus and IES profiles are not supported; only the cone is used")
        if kind != SPHERE:
            self.warn(f"{path}: a shaping cone is supported on SphereLights only; emitted as unshaped")
            return (-1.0, 0.0)
        angle = float(np.clip(_get(shaping.GetShapingConeAngleAttr(), self.time, 90.0), 0.0, 180.0))
        softness = float(np.clip(_get(shaping.GetShapingConeSoftnessAttr(), self.time, 0.0), 0.0, 1.0))
        return (math.cos(math.radians(angle)), softness)

    # --- camera ------------------------------------------------------------------------------------------------
    def _camera(self) -> Camera:
        settings = UsdRender.Settings.GetStageRenderSettings(self.stage)
        if not settings and self.settings:
            settings = UsdRender.Settings(self.settings[0])
        prim = None
        if self.camera_path is not None:
            prim = self._named_camera(self.camera_path)
        elif settings:
            targets = settings.GetCameraRel().GetForwardedTargets()
            if targets:
                prim = self.stage.GetPrimAtPath(targets[0])
                if not (prim and prim.IsA(UsdGeom.Camera)):
                    raise SceneError(f"{self.name}: {settings.GetPath()}: camera {targets[0]} is not a Camera")
        if prim is None:
            if not self.cameras:
                return self._free_camera(settings)
            prim = self.cameras[0]
        camera = UsdGeom.Camera(prim)
        path = prim.GetPath()
        t = self.time
        if camera.GetProjectionAttr().Get(t) != UsdGeom.Tokens.perspective:
            self.warn(f"{path}: {camera.GetProjectionAttr().Get(t)} projection is not supported; rendered as "
                      "perspective")
        focal = _get(camera.GetFocalLengthAttr(), t, 50.0)
        h_ap = _get(camera.GetHorizontalApertureAttr(), t, _FALLBACK_APERTURE[0])
        v_ap = _get(camera.GetVerticalApertureAttr(), t, _FALLBACK_APERTURE[1])
        if not (focal > 0 and h_ap > 0 and v_ap > 0):
            raise SceneError(f"{self.name}: {path}: focalLength and apertures must be positive")
        rigid, axis_scale = _orthonormal(self._world(prim))
        if rigid is None:
            raise SceneError(f"{self.name}: {path}: the camera's transform is singular")
        if not np.allclose(axis_scale, axis_scale[0], rtol=1e-6):
            self.warn(f"{path}: non-uniform camera scale is not supported; its mean is used for distances")
        scale = float(np.mean(axis_scale))
        near, far = _get(camera.GetClippingRangeAttr(), t, (1.0, 1e6))
        f_stop = _get(camera.GetFStopAttr(), t, 0.0)
        focus = _get(camera.GetFocusDistanceAttr(), t, 0.0)
        lens_radius = focal * 0.1 / (2.0 * f_stop) if f_stop > 0 else 0.0
        if lens_radius > 0 and focus <= 0:
            self.warn(f"{path}: fStop > 0 without a focusDistance; rendered as a pinhole")
            lens_radius = 0.0
        return Camera(
            to_world=rigid.T.copy(),  # row-vector USD matrix -> column-vector convention
            tan_half_x=h_ap / (2.0 * focal), tan_half_y=v_ap / (2.0 * focal),
            shift_x=_get(camera.GetHorizontalApertureOffsetAttr(), t, 0.0) / focal,
            shift_y=_get(camera.GetVerticalApertureOffsetAttr(), t, 0.0) / focal,
            near=float(near) * scale, far=float(far) * scale,
            lens_radius=lens_radius * scale, focus_distance=(focus if focus > 0 else 1.0) * scale,
            resolution=self._resolution(settings, h_ap / v_ap),
        )

    def _resolution(self, settings, aspect: float) -> tuple[int, int]:
        """The RenderSettings' authored resolution, else DEFAULT_WIDTH wide at the aperture's aspect (width/height)."""
        resolution = (DEFAULT_WIDTH, max(1, round(DEFAULT_WIDTH / aspect)))
        if settings and settings.GetResolutionAttr().HasAuthoredValue():
            width, height = settings.GetResolutionAttr().Get(self.time)
            if width > 0 and height > 0:
                resolution = (int(width), int(height))
            pixel_aspect = settings.GetPixelAspectRatioAttr().Get(self.time)
            if pixel_aspect is not None and abs(pixel_aspect - 1.0) > 1e-6:
                self.warn(f"{settings.GetPath()}: pixelAspectRatio {pixel_aspect} is not supported; square pixels")
        return resolution

    def _named_camera(self, text: str) -> Usd.Prim:
        """The camera prim the caller named (`camera=`, `troupe render --camera`); the error lists the cameras."""
        prim = None
        if Sdf.Path.IsValidPathString(text):
            prim = self.stage.GetPrimAtPath(Sdf.Path(text).MakeAbsolutePath(Sdf.Path.absoluteRootPath))
            if prim and prim.IsA(UsdGeom.Camera):
                return prim
        what = (f"a {prim.GetTypeName() or 'typeless prim'}, not a Camera" if prim
                else "not a prim of the stage" if Sdf.Path.IsValidPathString(text) else "not a prim path")
        cameras = [str(p.GetPath()) for p in Usd.PrimRange.Stage(self.stage, Usd.TraverseInstanceProxies())
                   if p.IsA(UsdGeom.Camera)]
        listed = f"its cameras are {', '.join(cameras)}" if cameras else "it has no cameras"
        raise SceneError(f"{self.name}: camera {text!r} is {what}; {listed}")

    def _free_camera(self, settings) -> Camera:
        """A stage without a camera: frame its bounds as usdview does when it opens such a stage.

        usdview (OpenUSD pxr/usdImaging/usdviewq/freeCamera.py, FreeCamera.frameSelection, called by stageView.py's
        resetCam with frameFit 1.1; the free camera's field of view is viewSettingsDataModel.py's freeCameraFOV, 60
        degrees vertical, kept vertical when the window's aspect differs) looks at the centre of the world bounds
        from along +Z on a Y-up stage and from along -Y (Z up) on a Z-up one, at the distance
        (largest side of the bounds) x frameFit / 2 / atan(radians(fov / 2)); the atan is usdview's own. An empty
        stage bound is replaced by the box -10..10. Two differences, both because this is an offline render with
        no viewer to zoom out in: usdview's clause that moves a small scene's camera out past its fixed near plane
        of 1 is left out (the near plane here is put in front of the bounds instead), and where the bounds are deep
        enough for a corner to leave the view (a cube's front face does, in usdview) the camera backs off until
        every corner of the bounds is inside the view with the same 10% margin.
        """
        purposes = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render]
        aligned = UsdGeom.BBoxCache(self.time, purposes).ComputeWorldBound(self.stage.GetPseudoRoot()) \
            .ComputeAlignedRange()
        lo, hi = np.array(aligned.GetMin(), np.float64), np.array(aligned.GetMax(), np.float64)
        source = "the bounds of its prims (UsdGeom.BBoxCache, purposes default and render)"
        if aligned.IsEmpty() or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            if self.tri_chunks:  # geometry that BBoxCache cannot bound (it should not happen): the triangles' box
                points = np.concatenate(self.tri_chunks).reshape(-1, 3).astype(np.float64)
                lo, hi = points.min(axis=0), points.max(axis=0)
                source = "the bounds of its triangles"
            elif self.lights:
                lo, hi = np.full(3, -10.0), np.full(3, 10.0)
                source = "usdview's default box for a stage without bounds (its lights have none)"
            else:
                raise SceneError(f"{self.name}: no camera, and nothing to frame: the scene has no triangles and no "
                                 "lights")
        centre = (lo + hi) / 2.0  # BBox3d.ComputeCentroid, which usdview uses: the middle of the aligned range too
        if not (hi > lo).any():  # a single point: usdview frames nothing; the default box's size around it
            lo, hi = centre - 10.0, centre + 10.0
        z_up = UsdGeom.GetStageUpAxis(self.stage) == UsdGeom.Tokens.z
        right = np.array([1.0, 0.0, 0.0])
        up, back = (np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])) if z_up else \
            (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
        tan_y = math.tan(math.radians(_FREE_CAMERA_FOV / 2.0))
        aspect = _FALLBACK_APERTURE[0] / _FALLBACK_APERTURE[1]  # the loader's UsdGeomCamera fallback apertures
        tan_x = tan_y * aspect
        size = float((hi - lo).max())
        distance = size * _FRAME_FIT * 0.5 / math.atan(math.radians(_FREE_CAMERA_FOV / 2.0))
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        corners -= centre
        depth_offset = corners @ back  # how much nearer the camera each corner is than the centre
        lateral = np.maximum(np.abs(corners @ right) / tan_x, np.abs(corners @ up) / tan_y)
        distance = max(distance, float((depth_offset + _FRAME_FIT * lateral).max()))
        nearest = distance - float(depth_offset.max())
        to_world = np.eye(4)
        to_world[:3, 0], to_world[:3, 1], to_world[:3, 2] = right, up, back
        to_world[:3, 3] = centre + distance * back
        self.warn(f"no camera in the stage: framed {source}, {_vec(lo)} to {_vec(hi)}, from "
                  f"{'-Y' if z_up else '+Z'} as usdview's free camera does ({_FREE_CAMERA_FOV:g} degrees vertical "
                  "field of view); --camera PRIM picks a camera")
        return Camera(
            to_world=to_world, tan_half_x=tan_x, tan_half_y=tan_y,
            near=min(_FREE_CAMERA_NEAR, 0.5 * nearest) if nearest > 0 else 1e-3 * distance,
            far=max(_FREE_CAMERA_FAR, 2.0 * (distance + float(np.linalg.norm(hi - lo)))),
            focus_distance=distance, resolution=self._resolution(settings, aspect),
        )

    def _default_light_allowed(self) -> bool:
        default = self.stage.GetDefaultPrim()
        attribute = default.GetAttribute("troupe:defaultLight") if default else None
        return not (attribute and attribute.Get(self.time) is False)

    def _missing_textures(self, asked: str | None) -> str:
        """The caller's choice for images that cannot be read, else the default prim's troupe:missingTextures."""
        if asked is not None:
            if asked not in MISSING_MODES:
                raise ValueError(f"missing_textures {asked!r} is none of {', '.join(MISSING_MODES)}")
            return asked
        default = self.stage.GetDefaultPrim()
        attribute = default.GetAttribute("troupe:missingTextures") if default else None
        authored = attribute.Get(self.time) if attribute else None
        if authored is None:
            return "error"
        if str(authored) not in MISSING_MODES:
            self.warn(f"{default.GetPath()}: troupe:missingTextures {str(authored)!r} is none of "
                      f"{', '.join(MISSING_MODES)}; an image that cannot be read is an error")
            return "error"
        return str(authored)

    def _add_camera_light(self, camera: Camera) -> None:
        """usdview's default lighting for a stage with no light at all: a light from the camera (Storm's camera
        light), here a distant light along the view whose irradiance π shows a white surface facing the camera
        white, as usdview's does."""
        rigid = np.array(camera.to_world, np.float64).T  # a row-vector matrix: the light emits along its −Z
        self.lights.append((DISTANT, rigid, np.full(3, math.pi), (0.0, 0.0)))
        self.cones.append((-1.0, 0.0))
        self.light_visibility.append(SEEN_BY_ALL)
        self.warn("no lights in the stage and nothing emits: lit by a default light from the camera, as usdview's "
                  "camera light (a distant light along the view; a white surface facing the camera shows white)")

    # --- output --------------------------------------------------------------------------------------------------
    def _assemble(self) -> SceneData:
        camera = self._camera()
        triangles = np.concatenate(self.tri_chunks) if self.tri_chunks else np.zeros((0, 3, 3), np.float32)
        if len(triangles) == 0 and not self.lights:
            raise SceneError(f"{self.name}: the scene has no triangles and no lights")
        material_ids = (np.concatenate(self.material_chunks).astype(np.int32) if self.material_chunks
                        else np.zeros(0, np.int32))
        if not self.any_light_prim and self._default_light_allowed() and \
                not any(self._emits(row) for row in np.unique(material_ids)):
            self._add_camera_light(camera)
        normals = np.concatenate(self.normal_chunks) if self.normal_chunks else np.zeros((0, 3, 3), np.float32)
        double_sided = np.concatenate(self.sided_chunks) if self.sided_chunks else np.zeros(0, bool)
        ray_visibility = np.concatenate(self.visibility_chunks) if self.visibility_chunks else np.zeros(0, np.uint8)
        light_visibility = np.array(self.light_visibility, np.uint8)
        rows = self.materials
        base = np.array([_rgb(m["diffuseColor"]) for m in rows], np.float32).reshape(-1, 3)
        emission = np.array([_rgb(m["emissiveColor"]) for m in rows], np.float32).reshape(-1, 3)
        specular_workflow = np.array([bool(m["useSpecularWorkflow"]) for m in rows], bool)
        metallic = np.where(specular_workflow, 0.0, [float(m["metallic"]) for m in rows]).astype(np.float32)
        ior = np.array([float(m["ior"]) for m in rows], np.float64)
        dielectric = ((ior - 1.0) / (ior + 1.0)) ** 2
        f0 = np.where(specular_workflow[:, None], [_rgb(m["specularColor"]) for m in rows] or np.zeros((0, 3)),
                      dielectric[:, None]).astype(np.float32).reshape(-1, 3)
        roughness = np.array([float(m["roughness"]) for m in rows], np.float32)
        # Opacity below 1 (without a cut-out threshold) is glass of that transmission weight; with a threshold it
        # is a mask, which `_cut_outs` reads.
        threshold = np.array([max(float(m["opacityThreshold"]), 0.0) for m in rows], np.float32)
        transmission = np.clip([1.0 - float(m["opacity"]) for m in rows], 0.0, 1.0).astype(np.float32)
        transmission[threshold > 0] = 0.0
        textures = self._texture_arrays(len(rows), len(triangles))
        glass_textured = textures["material_textures"] is not None and bool(
            ((textures["material_textures"][:, layout.OPACITY, layout.IMAGE] != layout.NO_IMAGE) &
             (threshold == 0)).any())
        glass = bool(transmission.any()) or glass_textured
        glossy = np.array([bool(m["troupe:glossy"]) for m in rows], bool)
        return SceneData(
            triangles=triangles, normals=normals, material_ids=material_ids, double_sided=double_sided,
            base_color=_clean(base, 1.0), emission=_clean(emission, None), metallic=_clean(metallic, 1.0),
            roughness=_clean(roughness, 1.0), specular_f0=_clean(f0, 1.0),
            transmission=transmission if glass else None,
            ior=np.maximum(ior, 1.0).astype(np.float32) if glass else None,
            transmission_color=_clean(np.array([_rgb(m["troupe:transmissionColor"]) for m in rows], np.float32)
                                      .reshape(-1, 3), 1.0) if glass else None,
            thin_walled=np.array([bool(m["troupe:thinWalled"]) for m in rows], bool) if glass else None,
            glossy=glossy if glossy.any() else None,
            opacity_threshold=threshold if (threshold > 0).any() else None,
            closures=np.array(self.closures, np.float64).reshape(-1, 9) if self.closures else None,
            ray_visibility=ray_visibility if (ray_visibility != SEEN_BY_ALL).any() else None,
            light_visibility=light_visibility if (light_visibility != SEEN_BY_ALL).any() else None,
            **textures,
            light_kind=np.array([k for k, *_ in self.lights], np.int32),
            light_to_world=np.array([m.T for _, m, *_ in self.lights], np.float64).reshape(-1, 4, 4),
            light_radiance=np.array([r for _, _, r, _ in self.lights], np.float32).reshape(-1, 3),
            light_size=np.array([s for *_, s in self.lights], np.float32).reshape(-1, 2),
            light_cone=(np.array(self.cones, np.float32).reshape(-1, 2)
                        if any(c[0] > -1.0 for c in self.cones) else None),
            light_environment=None if self.environment is None else self.environment[0],
            light_environment_to_world=None if self.environment is None else self.environment[1],
            camera=camera,
            meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(self.stage)),
            up_axis=str(UsdGeom.GetStageUpAxis(self.stage)),
            material_names=list(self.material_names),
            warnings=list(self.warnings),
        )


    def _texture_arrays(self, material_count: int, triangle_count: int) -> dict:
        """SceneData's texture fields: the st of every triangle (0 where a mesh reads none), the packed images,
        and each material's bindings (image −1 where an input has no texture); all None without textures."""
        names = ("texcoords", "corner_values", "texture_texels", "texture_table", "material_textures",
                 "shading_programs")
        if not self.textures:
            return dict.fromkeys(names)
        texcoords = np.concatenate([np.zeros((len(tris), 3, 2)) if st is None else st
                                    for tris, st in zip(self.tri_chunks, self.st_chunks)]) if self.tri_chunks \
            else np.zeros((triangle_count, 3, 2))
        corner_values = None
        if self.textures.primvars:
            corner_values = np.concatenate([np.zeros((len(tris), 3, 3)) if values is None else values
                                            for tris, values in zip(self.tri_chunks, self.value_chunks)]) \
                if self.tri_chunks else np.zeros((triangle_count, 3, 3))
            corner_values = corner_values.astype(np.float32)
        bindings = layout.unbound(material_count)
        for row, channels in self.textures.bindings.items():
            for channel, binding in channels.items():
                bindings[row, channel] = binding
        texels, table = self.textures.images.pack()
        programs = np.concatenate(self.textures.programs) if self.textures.programs else None
        return dict(zip(names, (texcoords.astype(np.float32), corner_values, texels, table, bindings, programs)))


# ---------------------------------------------------------------------------------------------------------------
def _per_placement(corners: np.ndarray, mirrored: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """A mesh's per-corner values (T, 3, C) for each of its placements, in the corner order of its placed
    triangles (a mirroring placement reverses them) and without the triangles dropped (`keep`)."""
    placed = np.repeat(corners[None], len(mirrored), axis=0)
    placed[mirrored] = placed[mirrored][:, :, ::-1]
    return placed.reshape(-1, 3, corners.shape[-1])[keep]


def _connected_shader(shader_input) -> UsdShade.Shader | None:
    """The shader whose output drives `shader_input` (a mixture's side), or None."""
    if not shader_input or not shader_input.HasConnectedSource():
        return None
    source = shader_input.GetConnectedSource()[0]
    shader = UsdShade.Shader(source.GetPrim())
    return shader if shader else None


def _scatters(values: dict) -> bool:
    """Whether a UsdPreviewSurface reflects or transmits anything (an Emission alone does not)."""
    specular = _rgb(values["specularColor"]) if bool(values["useSpecularWorkflow"]) else (1.0,)
    return max(_rgb(values["diffuseColor"])) > 0.0 or float(values["metallic"]) > 0.0 or max(specular) > 0.0 or \
        float(values["opacity"]) < 1.0


def _surface_source(material: UsdShade.Material, context: str):
    """The shader behind the material's surface output for one render context (pxr's signature takes one token or,
    in some releases, a list of them)."""
    try:
        return material.ComputeSurfaceSource(context)[0]
    except TypeError:  # Boost.Python.ArgumentError
        return material.ComputeSurfaceSource([context])[0]


def _ray_kinds(bits: int) -> str:
    return ", ".join(kind for bit, kind in enumerate(RAY_KINDS) if bits & (1 << bit))


def _vec(values) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in values) + ")"


def _get(attr: Usd.Attribute, time, fallback):
    value = attr.Get(time) if attr else None
    return fallback if value is None else _plain(value)


def _plain(value):
    """Gf vectors and Vt arrays to tuples, numbers to floats or ints: values the material table can hold."""
    if isinstance(value, (bool, int, float, str)):
        return value
    try:
        return tuple(float(c) for c in value)
    except TypeError:
        return value


def _clean(values: np.ndarray, upper: float | None) -> np.ndarray:
    """Authored material values clipped to their physical range, so that none reaches the tracer as NaN."""
    return np.clip(np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0), 0.0, upper).astype(np.float32)


def _rgb(value) -> tuple[float, float, float]:
    values = tuple(value) if isinstance(value, tuple) else (float(value),) * 3
    return values[:3]


def _orthonormal(row_matrix: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """Split a row-vector transform into an orthonormal one (keeping translation and any mirror) and axis scales;
    None for a singular or non-finite transform."""
    axes = row_matrix[:3, :3]
    scale = np.linalg.norm(axes, axis=1)
    if not (np.isfinite(row_matrix).all() and abs(np.linalg.det(axes)) > 0):
        return None, scale
    x = axes[0] / scale[0]
    y = axes[1] - axes[1].dot(x) * x
    y /= np.linalg.norm(y)
    z = np.cross(x, y) * (1.0 if np.linalg.det(axes) > 0 else -1.0)
    rigid = np.eye(4)
    rigid[0, :3], rigid[1, :3], rigid[2, :3], rigid[3, :3] = x, y, z, row_matrix[3, :3]
    return rigid, scale


def _non_degenerate(tris: np.ndarray) -> np.ndarray:
    """False for triangles whose area vanishes against their longest edge (repeated or collinear vertices)."""
    t = tris.astype(np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    double_area = np.linalg.norm(np.cross(e1, e2), axis=1)
    longest = np.max(np.stack([(e1 ** 2).sum(1), (e2 ** 2).sum(1), ((t[:, 2] - t[:, 1]) ** 2).sum(1)]), axis=0)
    return double_area > 1e-10 * longest


def _face_normals(tris: np.ndarray) -> np.ndarray:
    t = tris.astype(np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _unit_or_fallback(normals: np.ndarray, face_normals: np.ndarray) -> tuple[np.ndarray, int]:
    length = np.linalg.norm(normals, axis=2, keepdims=True)
    good = np.isfinite(normals).all(axis=2, keepdims=True) & (length > 1e-30)
    unit = np.where(good, normals / np.where(good, length, 1.0), face_normals[:, None, :])
    return unit, int((~good).sum())


def _creases(mesh: UsdGeom.Mesh, time, point_count: int) -> tuple[np.ndarray, np.ndarray] | None:
    """A mesh's creases as (K, 2) point pairs and their sharpness: each crease a chain of creaseLengths points of
    creaseIndices, sharp by one creaseSharpnesses value, or by one a pair; None when they do not fit."""
    ids = np.asarray(mesh.GetCreaseIndicesAttr().Get(time) or [], np.int64)
    lengths = np.asarray(mesh.GetCreaseLengthsAttr().Get(time) or [], np.int64)
    sharpness = np.asarray(mesh.GetCreaseSharpnessesAttr().Get(time) or [], np.float64)
    if lengths.sum() != len(ids) or (lengths < 2).any() or \
            (len(ids) and (ids.min() < 0 or ids.max() >= point_count)):
        return None
    pairs_per = lengths - 1
    if len(sharpness) == len(lengths):
        sharpness = np.repeat(sharpness, pairs_per)
    elif len(sharpness) != pairs_per.sum():
        return None
    starts = np.repeat(np.cumsum(lengths) - lengths, pairs_per)
    along = np.arange(pairs_per.sum()) - np.repeat(np.cumsum(pairs_per) - pairs_per, pairs_per)
    return np.stack([ids[starts + along], ids[starts + along + 1]], axis=1), sharpness


def _smooth_normals(positions: np.ndarray, vertex_ids: np.ndarray, creased: np.ndarray, point_count: int):
    """(T, 3, 3) normals of a subdivided mesh's triangles: at each point the area-weighted mean of its triangles',
    except at points on a crease between two faces, where each triangle keeps its own (a crease is a hard edge)."""
    face = np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0])
    face = np.nan_to_num(face)
    at_points = np.stack([np.bincount(vertex_ids.reshape(-1), np.repeat(face[:, k], 3), minlength=point_count)
                          for k in range(3)], axis=1)
    normals = at_points[vertex_ids]
    hard = creased[vertex_ids]
    normals[hard] = np.repeat(face[:, None], 3, axis=1)[hard]
    return normals

