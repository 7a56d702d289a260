"""Blender's evaluated depsgraph → a USD stage that `troupe render` (through `load_usd`/`load_stage`) renders.

The export is pure: it reads the depsgraph and writes a new in-memory stage; Blender's data is left untouched. One
small converter per Blender data type (mesh, material, light, camera, world) returns plain data and records, by
name, every input it cannot carry over; `export_depsgraph` writes that data as UsdGeom, UsdShade
(UsdPreviewSurface) and UsdLux prims. A Mix Shader or Add Shader at a material's output is written as Troupe's own
troupe:MixShader / troupe:AddShader shaders over the UsdPreviewSurfaces of its sides (see the loader's MIX_SHADER),
each side in a NodeGraph of its own with its textures.

Units follow Cycles, so that a scene renders equally bright in Troupe and in Cycles:
- point and spot lights of power P emit a radiant intensity of P / (4π) in every direction (a spot's cone only
  masks it); with a radius r the sphere's radiance is that over π r² (Cycles' default "soft falloff" dims such a
  light at distance d by d² / (d² + r²) against a true sphere: 1% at ten radii);
- an area light of power P and area A has radiance P / (π A) (P / π when the light's power is not normalised);
- a sun's strength is the irradiance it gives a surface facing it;
- world and emission colours × strength are radiance.

Ray visibility (Object › Visibility › Ray Visibility, and the world's) travels as `troupe:visibility:<kind>` bool
attributes, kind camera, diffuse, glossy, transmission or shadow, authored false on an object's instance prim,
a light's prim or the environment's DomeLight for each kind that is off (the loader's module doc gives their
meaning); a light's Cast Shadow off is warned about. `/World` says `troupe:defaultLight = false`: a scene without
lights is black in Cycles, not lit from the camera as the loader lights other such stages; and it says
`troupe:missingTextures = "magenta"`: an image that is missing or cannot be read (a path to nowhere, packed data
that does not decode) renders magenta with a warning naming the file and the material, as in Cycles, instead of
failing the render.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import bpy
import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

from .programs import GENERATED, BumpInput, ProgramInput, bump_input, program_input, write_bump, write_program
from .textures import (TextureInput, attribute_input, color_primvar, from_socket, normal_map_input, texture_input,
                       uv_primvar, write_textures)

WORLD = Sdf.Path("/World")
PROTOTYPES = Sdf.Path("/Prototypes")
LOOKS = WORLD.AppendChild("Looks")
OBJECTS = WORLD.AppendChild("Objects")
LIGHTS = WORLD.AppendChild("Lights")
CAMERA = WORLD.AppendChild("Camera")
ENVIRONMENT = WORLD.AppendChild("Environment")
RENDER_SETTINGS = Sdf.Path("/Render/Settings")

# Object types whose evaluated geometry `Object.to_mesh` turns into triangles.
MESH_LIKE = {"MESH", "CURVE", "SURFACE", "META", "FONT"}
# Object types that render nothing, so skipping them needs no warning.
NOT_RENDERED = {"EMPTY", "CAMERA", "ARMATURE", "LATTICE", "SPEAKER", "LIGHT_PROBE", "LIGHTPROBE"}
# Blender 5 always uses nodes for materials and worlds and deprecates the switch.
HAS_USE_NODES = bpy.app.version < (5, 0, 0)
# The kinds of ray of troupe:visibility:<kind>, in scene_data.RAY_KINDS' order, and the Object property of each.
RAY_VISIBILITY = {"camera": "visible_camera", "diffuse": "visible_diffuse", "glossy": "visible_glossy",
                  "transmission": "visible_transmission", "shadow": "visible_shadow"}


class ExportError(Exception):
    """The scene cannot be exported at all (for example, it has no camera)."""


class Warnings:
    """Messages about inputs the export could not carry over, each once, in the order they arose."""

    def __init__(self):
        self._messages: dict[str, None] = {}

    def __call__(self, message: str) -> None:
        self._messages.setdefault(message, None)

    def __iter__(self):
        return iter(self._messages)

    def __len__(self):
        return len(self._messages)


@dataclass
class Export:
    stage: Usd.Stage
    warnings: list[str]


# --- plain data the converters return -------------------------------------------------------------------------

@dataclass
class Surface:
    """The UsdPreviewSurface inputs of one material; `specular` set means the specular workflow (F0 colour)."""

    name: str
    diffuse: tuple[float, float, float] = (0.8, 0.8, 0.8)
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular: tuple[float, float, float] | None = None
    # Glass: UsdPreviewSurface's opacity below 1 refracts with ior; the colour of the light let through has no
    # input in the specification and travels as troupe:transmissionColor, a thin sheet (Blender 5.1+'s Thin Wall)
    # as troupe:thinWalled.
    opacity: float = 1.0
    transmission_color: tuple[float, float, float] | None = None
    thin_walled: bool = False
    # Cycles' Glossy BSDF: a metal-like lobe of its colour without Fresnel (troupe:glossy).
    glossy: bool = False
    # Image textures by UsdPreviewSurface input; a textured opacity with a threshold is a cut-out (Principled Alpha).
    textures: dict[str, TextureInput] = field(default_factory=dict)
    opacity_threshold: float = 0.0


@dataclass
class Mixture:
    """A Mix Shader (`fac`: 0 the first side alone, 1 the second) or an Add Shader (`fac` None) of two sides, each
    a Surface, another Mixture, or None where nothing is connected. `angle`: the Fac read from a Fresnel node
    ("fresnel", its IOR) or a Layer Weight node ("layer_fresnel" or "layer_facing", its Blend) instead."""

    name: str
    first: Surface | Mixture | None
    second: Surface | Mixture | None
    fac: float | None = None
    angle: tuple[str, float] | None = None


# The Fac sources a Mix Shader's closures evaluate at each hit: Blender's node and output (identifier) → the kind,
# and the node's input that is its parameter (see the loader's FRESNEL_NODE).
ANGLE_FACS = {("ShaderNodeFresnel", "Fac"): ("fresnel", "IOR"), ("ShaderNodeLayerWeight", "Fresnel"):
              ("layer_fresnel", "Blend"), ("ShaderNodeLayerWeight", "Facing"): ("layer_facing", "Blend")}


@dataclass
class MeshPart:
    """The triangles of one mesh that share a material slot, in the object's local space."""

    slot: int
    points: np.ndarray  # (V, 3) float32
    indices: np.ndarray  # (T * 3,) int32, counter-clockwise seen from the front
    normals: np.ndarray | None  # (T * 3, 3) float32 per face corner, None when every face is flat
    uvs: dict[str, np.ndarray] = field(default_factory=dict)  # st primvar name -> (T * 3, 2) float32 per corner
    colors: dict[str, np.ndarray] = field(default_factory=dict)  # colour primvar name -> (T * 3, 3) float32 per corner


@dataclass
class Light:
    """One UsdLux light: `kind` is the schema name; the transform has no scale (sizes carry it); `hidden` the kinds
    of ray that do not see it."""

    name: str
    kind: str  # "SphereLight", "RectLight", "DiskLight", "DistantLight"
    to_world: np.ndarray  # (4, 4) column vectors, rotation and translation only
    color: tuple[float, float, float]
    intensity: float  # radiance; DistantLight: irradiance; a point (radius 0) SphereLight: radiant intensity
    width: float = 0.0
    height: float = 0.0
    radius: float = 0.0
    angle: float = 0.0  # DistantLight: angular diameter in degrees
    cone: tuple[float, float] | None = None  # spot: (cone half angle in degrees, softness)
    hidden: tuple[str, ...] = ()


@dataclass
class CameraData:
    """A UsdGeom.Camera: apertures and focal length in tenths of a scene unit (USD's convention)."""

    name: str
    to_world: np.ndarray
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    horizontal_offset: float
    vertical_offset: float
    clipping: tuple[float, float]
    f_stop: float  # 0 is a pinhole
    focus_distance: float
    resolution: tuple[int, int]


@dataclass
class Dome:
    color: tuple[float, float, float]
    hidden: tuple[str, ...] = ()  # the kinds of ray that do not see the world (its Ray Visibility)
    texture: str | None = None  # a lat-long image file: the world's Environment Texture
    world_from_map: np.ndarray | None = None  # (3, 3): the texture's UsdLux lat-long frame in Blender's world


@dataclass
class _Prototype:
    path: Sdf.Path
    parts: list[tuple[str, int]] = field(default_factory=list)  # (child prim name, material slot)


# --- converters -----------------------------------------------------------------------------------------------

MM_PER_TENTH_OF_METRE = 100.0  # Blender's lens and sensor are in millimetres; the stage is in metres
ALPHA_CUTOFF = 0.5  # the opacityThreshold of a Principled BSDF whose Alpha an image drives


def _linked_from(socket):
    """The node feeding a linked input, through reroutes; None when the input is not linked."""
    source = from_socket(socket)
    return None if source is None else source.node


def _input(node, *names):
    """The first of `names` that the node has (socket names changed between Blender 3 and 4)."""
    for name in names:
        socket = node.inputs.get(name)
        if socket is not None:
            return socket
    return None


def _value(node, material_name, warn, *names, default=None):
    """A socket's own value; a linked input (a texture, say) is warned about and its own value used instead."""
    socket = _input(node, *names)
    if socket is None:
        return default
    source = _linked_from(socket)
    if source is not None and source.bl_idname in CONSTANT_NODES and socket.type in ("RGBA", "VALUE"):
        return _constant(source, socket.type)
    if source is not None:
        warn(f"material '{material_name}': input '{socket.name}' of '{node.name}' is driven by '{source.name}' "
             f"({source.bl_idname}), which Troupe does not evaluate; using the input's own value")
    value = socket.default_value
    try:
        return tuple(value)[:3]
    except TypeError:
        return float(value)


CONSTANT_NODES = ("ShaderNodeRGB", "ShaderNodeValue")
PROGRAM_INPUTS = ("diffuseColor", "roughness", "metallic", "opacity")  # what a shading program may compute
# Blender's implicit conversion of a colour to a float socket: the scene-linear (Rec. 709) luminance.
LUMINANCE = (0.2126, 0.7152, 0.0722)


def _constant(node, socket_type: str):
    """An RGB or Value node's output as the socket it feeds reads it (a colour or a float), converted as Blender
    converts a link between the two."""
    value = node.outputs[0].default_value
    if node.bl_idname == "ShaderNodeValue":
        return float(value) if socket_type == "VALUE" else (float(value),) * 3
    rgb = tuple(float(c) for c in tuple(value)[:3])
    return rgb if socket_type == "RGBA" else sum(w * c for w, c in zip(LUMINANCE, rgb))


def _ior_from_f0(f0: float) -> float:
    root = math.sqrt(min(max(f0, 0.0), 0.999))
    return (1.0 + root) / (1.0 - root)


def _textured(node, name, warn, surface: Surface, usd_input: str, *names, scalar=False) -> bool:
    """Record the Image Texture (or, for a colour, the colour attribute; or a network of colour and value nodes,
    programs.py) that feeds the node's input `names` as `usd_input`'s texture; False when none does (the caller
    then reads the input's value)."""
    socket = _input(node, *names)
    texture = None if socket is None else texture_input(socket, f"material '{name}'", warn, scalar=scalar)
    if texture is None and socket is not None and socket.type == "RGBA" and usd_input == "diffuseColor":
        texture = attribute_input(socket, f"material '{name}'", warn)
    if texture is None and socket is not None and usd_input in PROGRAM_INPUTS:
        texture = program_input(socket, f"material '{name}'", warn)
    if texture is not None:
        surface.textures[usd_input] = texture
    return texture is not None


def _own_value(node, name, warn, surface, usd_input, *names, scalar=False, default=None):
    """The input's own value, after recording its texture if one feeds it (the value stays as a fallback)."""
    if _textured(node, name, warn, surface, usd_input, *names, scalar=scalar):
        socket = _input(node, *names)
        value = socket.default_value
        try:
            return tuple(value)[:3]
        except TypeError:
            return float(value)
    return _value(node, name, warn, *names, default=default)


def _bent_normal(node, name, warn, surface: Surface) -> None:
    """Record what bends the shader's Normal: a Bump node's height network, or a Normal Map of an image."""
    socket = node.inputs["Normal"]
    if _linked_from(socket) is not None and _linked_from(socket).bl_idname == "ShaderNodeBump":
        normal = bump_input(socket, f"material '{name}'", warn)
    else:
        normal = normal_map_input(socket, f"material '{name}'", warn)
    if normal is not None:
        surface.textures["normal"] = normal


def convert_principled(node, name, warn) -> Surface:
    surface = Surface(name=name)
    surface.diffuse = _own_value(node, name, warn, surface, "diffuseColor", "Base Color")
    surface.metallic = _own_value(node, name, warn, surface, "metallic", "Metallic", scalar=True)
    surface.roughness = _own_value(node, name, warn, surface, "roughness", "Roughness", scalar=True)
    ior = _value(node, name, warn, "IOR", default=1.5)
    level = _value(node, name, warn, "Specular IOR Level")  # Blender 4+: 0.5 keeps the IOR's reflectance
    specular = _value(node, name, warn, "Specular")  # Blender 3: F0 = 0.08 × specular
    if level is not None:
        f0 = ((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * level
    else:
        f0 = 0.08 * (specular if specular is not None else 0.5)
    surface.ior = _ior_from_f0(f0)
    transmission = _value(node, name, warn, "Transmission Weight", "Transmission", default=0.0)
    if transmission > 0.0:
        # Cycles refracts with the IOR itself (the specular level only scales the reflection of the opaque part)
        # and tints what passes through by the base colour.
        surface.opacity, surface.ior = 1.0 - min(transmission, 1.0), ior
        surface.transmission_color = surface.diffuse
        # Blender 5.1+: a thin wall is a sheet, which Cycles, like Troupe, sums as a pane's two faces.
        surface.thin_walled = bool(_value(node, name, warn, "Thin Wall", default=0.0))
        if "diffuseColor" in surface.textures:
            warn(f"material '{name}': a textured Base Color tints the transmitted light by its own value only")
    color = _own_value(node, name, warn, surface, "emissiveColor", "Emission Color", "Emission",
                       default=(0.0, 0.0, 0.0))
    strength = _value(node, name, warn, "Emission Strength", default=1.0)
    surface.emission = tuple(c * strength for c in color)
    if "emissiveColor" in surface.textures:
        surface.textures["emissiveColor"].scale = (strength, strength, strength, 1.0)
    # Cycles lets a Principled BSDF's Alpha through as transparency; an image's alpha is mostly a mask (leaves,
    # fences), which UsdPreviewSurface writes as opacity with a threshold: half, as glTF's alpha cut-off.
    if _textured(node, name, warn, surface, "opacity", "Alpha", scalar=True):
        surface.opacity_threshold = ALPHA_CUTOFF
    for label, names, neutral in (
        ("subsurface", ("Subsurface Weight", "Subsurface"), 0.0),
        ("coat", ("Coat Weight", "Clearcoat"), 0.0),
        ("sheen", ("Sheen Weight", "Sheen"), 0.0),
        ("anisotropy", ("Anisotropic",), 0.0),
        ("alpha", ("Alpha",), 1.0),
    ):
        if label == "alpha" and ("opacity" in surface.textures or _is_one_minus_camera_ray(node.inputs["Alpha"])):
            continue  # a cut-out's texture, or the camera's ray visibility (hidden_from)
        value = _value(node, name, warn, *names, default=neutral)
        if value != neutral:
            warn(f"material '{name}': Principled BSDF {label} ({value:g}) is not supported; rendered without it")
    _bent_normal(node, name, warn, surface)
    socket = _input(node, "Coat Normal", "Clearcoat Normal")
    if socket is not None and _linked_from(socket) is not None:
        warn(f"material '{name}': '{socket.name}' of '{node.name}' is linked; a coat is not supported")
    return surface


def convert_diffuse(node, name, warn) -> Surface:
    # No specular layer: Cycles' Diffuse BSDF is pure Lambert (its roughness, Oren-Nayar, is not modelled).
    roughness = _value(node, name, warn, "Roughness", default=0.0)
    if roughness:
        warn(f"material '{name}': Diffuse BSDF roughness {roughness:g} (Oren-Nayar) is rendered as Lambertian")
    surface = Surface(name=name, roughness=1.0, specular=(0.0, 0.0, 0.0))
    surface.diffuse = _own_value(node, name, warn, surface, "diffuseColor", "Color")
    _bent_normal(node, name, warn, surface)
    return surface


def convert_glass(node, name, warn) -> Surface:
    """Cycles' Glass BSDF: a dielectric interface of its roughness and IOR, the transmitted light tinted by its
    colour (Cycles' glass reflects untinted white)."""
    return Surface(name=name, diffuse=(0.0, 0.0, 0.0), roughness=_value(node, name, warn, "Roughness"),
                   ior=_value(node, name, warn, "IOR"), specular=(0.0, 0.0, 0.0), opacity=0.0,
                   transmission_color=_value(node, name, warn, "Color"))


def convert_glossy(node, name, warn) -> Surface:
    """Cycles' Glossy BSDF (Blender 4+'s merges the Anisotropic BSDF into it): GGX of its roughness reflecting its
    colour at every angle; an anisotropy is not modelled."""
    surface = Surface(name=name, metallic=1.0, roughness=_value(node, name, warn, "Roughness"), glossy=True)
    surface.diffuse = _own_value(node, name, warn, surface, "diffuseColor", "Color")
    anisotropy = _value(node, name, warn, "Anisotropy", default=0.0)
    if anisotropy:
        warn(f"material '{name}': Glossy BSDF anisotropy {anisotropy:g} is rendered isotropic")
    _bent_normal(node, name, warn, surface)
    return surface


def convert_emission(node, name, warn) -> Surface:
    surface = Surface(name=name, diffuse=(0.0, 0.0, 0.0), roughness=1.0, specular=(0.0, 0.0, 0.0))
    color = _own_value(node, name, warn, surface, "emissiveColor", "Color")
    strength = _value(node, name, warn, "Strength")
    surface.emission = tuple(c * strength for c in color)
    if "emissiveColor" in surface.textures:
        surface.textures["emissiveColor"].scale = (strength, strength, strength, 1.0)
    return surface


SHADER_CONVERTERS = {
    "ShaderNodeBsdfPrincipled": convert_principled,
    "ShaderNodeBsdfDiffuse": convert_diffuse,
    "ShaderNodeBsdfGlass": convert_glass,
    "ShaderNodeBsdfGlossy": convert_glossy,  # Blender 3.x
    "ShaderNodeBsdfAnisotropic": convert_glossy,
    "ShaderNodeEmission": convert_emission,
}


def _active_output(node_tree, output_type):
    outputs = [n for n in node_tree.nodes if n.type == output_type and getattr(n, "target", "ALL") in
               ("ALL", "CYCLES")]
    active = [n for n in outputs if n.is_active_output]
    return (active or outputs or [None])[0]


def convert_material(material, warn) -> Surface | Mixture:
    """A Blender material → UsdPreviewSurface inputs (Principled BSDF, Diffuse BSDF, Glass BSDF or Emission at the
    output), or a Mixture of them (Mix Shader, Add Shader)."""
    if material is None:
        return Surface(name="Default", diffuse=(0.8, 0.8, 0.8), roughness=1.0, specular=(0.0, 0.0, 0.0))
    name = material.name
    tree = material.node_tree if not HAS_USE_NODES or material.use_nodes else None
    if tree is None:
        # A material without nodes renders in Cycles as a diffuse surface of its viewport colour.
        return Surface(name=name, diffuse=tuple(material.diffuse_color)[:3], roughness=1.0,
                       specular=(0.0, 0.0, 0.0))
    output = _active_output(tree, "OUTPUT_MATERIAL")
    shader = _linked_from(output.inputs["Surface"]) if output is not None else None
    if shader is None:
        warn(f"material '{name}': nothing is connected to its Material Output's Surface; rendered black")
        return Surface(name=name, diffuse=(0.0, 0.0, 0.0), specular=(0.0, 0.0, 0.0))
    for socket, what in (("Displacement", "displacement"), ("Volume", "a volume (its Volume output)")):
        if output.inputs.get(socket) is not None and _linked_from(output.inputs[socket]) is not None:
            warn(f"material '{name}': {what} is not supported; rendered without it")
    return convert_shader(shader, name, warn)


def convert_shader(shader, name, warn) -> Surface | Mixture:
    """The shader node `shader` and, for a Mix Shader or Add Shader, the shaders it combines."""
    if shader.bl_idname in ("ShaderNodeMixShader", "ShaderNodeAddShader"):
        sides = [_linked_from(socket) for socket in shader.inputs if socket.type == "SHADER"]
        first, second = (None if side is None else convert_shader(side, name, warn) for side in sides[:2])
        if shader.bl_idname == "ShaderNodeAddShader":
            return Mixture(name=name, first=first, second=second)
        source = from_socket(shader.inputs["Fac"])
        angle = ANGLE_FACS.get((source.node.bl_idname, source.identifier)) if source is not None else None
        if angle is None:
            return Mixture(name=name, first=first, second=second, fac=_value(shader, name, warn, "Fac"))
        kind, parameter = angle
        node = source.node
        if _linked_from(node.inputs["Normal"]) is not None:
            warn(f"material '{name}': the Normal of '{node.name}' ({node.bl_idname}) is not read; the shading "
                 "normal is used")
        return Mixture(name=name, first=first, second=second, fac=shader.inputs["Fac"].default_value,
                       angle=(kind, _value(node, name, warn, parameter)))
    converter = SHADER_CONVERTERS.get(shader.bl_idname)
    if converter is None:
        warn(f"material '{name}': shader node '{shader.name}' ({shader.bl_idname}) is not supported; "
             f"rendered as a grey diffuse surface")
        return Surface(name=name, diffuse=(0.8, 0.8, 0.8), roughness=1.0, specular=(0.0, 0.0, 0.0))
    return converter(shader, name, warn)


def _warn_hair(obj, warn) -> None:
    """Hair particle systems render in Cycles as curves, which Troupe does not trace."""
    for system in getattr(obj, "particle_systems", ()):
        settings = system.settings
        if settings.type == "HAIR" and settings.render_type == "PATH":
            warn(f"object '{obj.name}': hair (particle system '{system.name}') is not supported; rendered without "
                 "it")


def _corner_normals(mesh) -> np.ndarray:
    corners = np.empty(len(mesh.loops) * 3, np.float32)
    if hasattr(mesh, "corner_normals"):  # Blender 4.1+
        mesh.corner_normals.foreach_get("vector", corners)
    else:
        mesh.calc_normals_split()
        mesh.loops.foreach_get("normal", corners)
    return corners.reshape(-1, 3)


def mesh_parts(mesh, texture_space=None) -> list[MeshPart]:
    """A Blender mesh → its triangles, split by material slot, with corner normals where any face is smooth; with
    a `texture_space` (location, size), also its Generated texture coordinates (programs.GENERATED)."""
    mesh.calc_loop_triangles()
    count = len(mesh.loop_triangles)
    if count == 0:
        return []
    points = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", points)
    points = points.reshape(-1, 3)
    vertices = np.empty(count * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", vertices)
    loops = np.empty(count * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    slots = np.empty(count, np.int32)
    mesh.loop_triangles.foreach_get("material_index", slots)
    smooth = np.empty(count, bool)
    mesh.loop_triangles.foreach_get("use_smooth", smooth)
    corners = _corner_normals(mesh) if smooth.any() or mesh.has_custom_normals else None
    uv_layers = _corner_uvs(mesh)
    color_layers = _corner_colors(mesh)
    if texture_space is not None:
        loop_vertices = np.empty(len(mesh.loops), np.int32)
        mesh.loops.foreach_get("vertex_index", loop_vertices)
        location, size = (np.asarray(v, np.float32) for v in texture_space)
        color_layers[GENERATED] = ((points - location) / np.where(size != 0, size, 1) * 0.5 + 0.5)[loop_vertices]
    # Blender clamps a material index past the last slot to the last slot.
    slots = np.clip(slots, 0, max(len(mesh.materials) - 1, 0))
    parts = []
    for slot in np.unique(slots):
        chosen = np.repeat(slots == slot, 3)
        used, indices = np.unique(vertices[chosen], return_inverse=True)
        normals = corners[loops[chosen]] if corners is not None else None
        uvs = {name: layer[loops[chosen]] for name, layer in uv_layers.items()}
        colors = {name: layer[loops[chosen]] for name, layer in color_layers.items()}
        parts.append(MeshPart(int(slot), points[used], indices.astype(np.int32), normals, uvs, colors))
    return parts


def _corner_uvs(mesh) -> dict[str, np.ndarray]:
    """Every UV map's coordinates per loop, by st primvar name: the active render map is `st` (and also keeps
    its own name, which a UV Map node may give)."""
    layers = {}
    for layer in mesh.uv_layers:
        uvs = np.empty(len(mesh.loops) * 2, np.float32)
        layer.data.foreach_get("uv", uvs)
        uvs = uvs.reshape(-1, 2)
        layers[uv_primvar(layer.name)] = uvs
        if layer.active_render:
            layers[uv_primvar("")] = uvs
    return layers


def _corner_colors(mesh) -> dict[str, np.ndarray]:
    """Every colour attribute per loop (scene linear, as Cycles reads it), by colour primvar name: the render colour
    attribute is also `displayColor`."""
    attributes = getattr(mesh, "color_attributes", None)
    if attributes is None or len(attributes) == 0:
        return {}
    loop_vertices = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", loop_vertices)
    render = getattr(attributes, "render_color_index", 0)  # a Blender without it renders with the first
    layers = {}
    for index, attribute in enumerate(attributes):
        if attribute.domain not in ("CORNER", "POINT"):
            continue
        values = np.empty(len(attribute.data) * 4, np.float32)
        attribute.data.foreach_get("color", values)
        values = values.reshape(-1, 4)[:, :3]
        per_loop = values if attribute.domain == "CORNER" else values[loop_vertices]
        layers[color_primvar(attribute.name)] = per_loop
        if index == render:
            layers[color_primvar("")] = per_loop
    return layers


def convert_geometry(obj, generated: bool = False) -> list[MeshPart]:
    """An evaluated object's geometry, modifiers applied → mesh parts in its local space; `generated`: with the
    Generated texture coordinates of its mesh's texture space (Blender's: the original mesh's bounds)."""
    texture_space = None
    if generated:
        data = obj.original.data
        if hasattr(data, "texspace_location"):
            texture_space = (tuple(data.texspace_location), tuple(data.texspace_size))
    mesh = obj.to_mesh()
    try:
        return mesh_parts(mesh, texture_space) if mesh is not None else []
    finally:
        obj.to_mesh_clear()


def _decompose(matrix) -> tuple[np.ndarray, np.ndarray]:
    """A Blender world matrix → (the matrix without scale, the scale along each local axis)."""
    m = np.array(matrix, dtype=np.float64)
    scale = np.linalg.norm(m[:3, :3], axis=0)
    rigid = m.copy()
    rigid[:3, :3] = m[:3, :3] / np.where(scale > 0, scale, 1.0)
    return rigid, scale


def _light_color(light) -> tuple[float, float, float]:
    color = np.array(light.color, dtype=np.float64)
    if getattr(light, "use_temperature", False):
        color = color * np.array(light.temperature_color, dtype=np.float64)
    return tuple(float(c) for c in color)


def hidden_from(obj, materials=()) -> tuple[str, ...]:
    """The kinds of ray (RAY_VISIBILITY's) that an object's Ray Visibility turns off, and the camera where every
    one of its `materials` is see-through to camera rays alone (`transparent_to_camera`)."""
    hidden = tuple(kind for kind, prop in RAY_VISIBILITY.items() if not getattr(obj, prop, True))
    if "camera" not in hidden and materials and all(transparent_to_camera(m) for m in materials):
        hidden += ("camera",)
    return hidden


def transparent_to_camera(material) -> bool:
    """Whether `material` is a Principled BSDF whose Alpha is 1 − Light Path's Is Camera Ray: the floor of
    Blender's own preview scene (and artists' shadow-and-reflection-only floors), which camera rays pass through
    and every other ray sees, exactly what the camera's ray visibility off does."""
    tree = None if material is None else material.node_tree
    output = None if tree is None else _active_output(tree, "OUTPUT_MATERIAL")
    shader = None if output is None else _linked_from(output.inputs["Surface"])
    if shader is None or shader.bl_idname != "ShaderNodeBsdfPrincipled":
        return False
    return _is_one_minus_camera_ray(shader.inputs["Alpha"])


def _is_one_minus_camera_ray(socket) -> bool:
    source = from_socket(socket)
    if source is None or source.node.bl_idname != "ShaderNodeMath" or source.node.operation != "SUBTRACT":
        return False
    minuend, subtrahend = source.node.inputs[0], source.node.inputs[1]
    camera = from_socket(subtrahend)
    return (from_socket(minuend) is None and minuend.default_value == 1.0 and camera is not None
            and camera.node.bl_idname == "ShaderNodeLightPath" and camera.name == "Is Camera Ray")


def convert_light_object(obj, matrix, name, warn) -> Light | None:
    """A light object: its light data (`convert_light`) and its Ray Visibility. A light's own shadow ray is its Cast
    Shadow, not the object's Shadow visibility (Cycles shows none for a light)."""
    light = convert_light(obj.data, matrix, name, warn)
    if light is not None:
        light.hidden = tuple(kind for kind in hidden_from(obj) if kind != "shadow")
        if not getattr(obj.data, "use_shadow", True):
            warn(f"light '{name}': Cast Shadow off is not supported; it casts shadows")
    return light


def convert_light(light, matrix, name, warn) -> Light | None:
    """A Blender light and its world matrix → a UsdLux light with Cycles' brightness (see the module doc)."""
    power = light.energy * 2.0 ** getattr(light, "exposure", 0.0)
    normalize = getattr(light, "normalize", True)
    rigid, scale = _decompose(matrix)
    base = dict(name=name, to_world=rigid, color=_light_color(light))
    if light.type in ("POINT", "SPOT"):
        radius = light.shadow_soft_size
        intensity = power / (4.0 * math.pi)
        if radius > 0.0 and normalize:
            intensity /= math.pi * radius * radius
        cone = None
        if light.type == "SPOT":
            cone = (math.degrees(light.spot_size) / 2.0, float(light.spot_blend))
        return Light(kind="SphereLight", intensity=intensity, radius=radius, cone=cone, **base)
    if light.type == "SUN":
        return Light(kind="DistantLight", intensity=power, angle=math.degrees(light.angle), **base)
    if light.type == "AREA":
        spread = getattr(light, "spread", math.pi)
        if spread < math.pi - 1e-6:
            warn(f"light '{name}': area light spread {math.degrees(spread):g}° is not supported; it spreads 180°")
        width = light.size * scale[0]
        height = (light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else light.size) * scale[1]
        if light.shape in ("DISK", "ELLIPSE"):
            if light.shape == "ELLIPSE" or not math.isclose(width, height, rel_tol=1e-4):
                warn(f"light '{name}': an elliptic area light is rendered as a disk of the same area")
            radius = 0.5 * math.sqrt(width * height)
            area = math.pi * radius * radius
            kind, size = "DiskLight", dict(radius=radius)
        else:
            area = width * height
            kind, size = "RectLight", dict(width=width, height=height)
        if area <= 0.0:
            warn(f"light '{name}': an area light of zero size emits nothing; skipped")
            return None
        intensity = power / (math.pi * area) if normalize else power / math.pi
        return Light(kind=kind, intensity=intensity, **size, **base)
    warn(f"light '{name}': light type {light.type} is not supported; skipped")
    return None


def _sensor(camera, width: int, height: int) -> tuple[str, float]:
    """Which image axis the sensor size fits ('H' or 'V') and that size in millimetres, as Blender decides."""
    if camera.sensor_fit == "VERTICAL":
        return "V", camera.sensor_height
    if camera.sensor_fit == "HORIZONTAL" or width >= height:
        return "H", camera.sensor_width
    return "V", camera.sensor_width


def convert_camera(camera_object, render, warn) -> CameraData:
    """The scene camera → a UsdGeom.Camera whose aperture has the render's aspect, so nothing is conformed."""
    camera = camera_object.data
    name = camera_object.name
    scale = render.resolution_percentage / 100.0
    width = max(1, int(render.resolution_x * scale))
    height = max(1, int(render.resolution_y * scale))
    if camera.type != "PERSP":
        warn(f"camera '{name}': {camera.type} projection is not supported; rendered as a perspective camera")
    if not math.isclose(render.pixel_aspect_x, render.pixel_aspect_y):
        warn(f"camera '{name}': non-square pixels (pixel aspect {render.pixel_aspect_x:g}:"
             f"{render.pixel_aspect_y:g}) are not supported; rendered with square pixels")
    axis, sensor = _sensor(camera, width, height)
    if axis == "H":
        horizontal, vertical = sensor, sensor * height / width
    else:
        horizontal, vertical = sensor * width / height, sensor
    # Blender's shift is in units of the fitted sensor size.
    f_stop, focus = 0.0, 10.0
    dof = camera.dof
    matrix = np.array(camera_object.matrix_world, dtype=np.float64)
    if dof.use_dof:
        f_stop = dof.aperture_fstop
        focus = dof.focus_distance
        if dof.focus_object is not None:
            target = np.array(dof.focus_object.matrix_world.translation, dtype=np.float64)
            view = -matrix[:3, 2] / np.linalg.norm(matrix[:3, 2])
            focus = float(np.dot(target - matrix[:3, 3], view))
        if dof.aperture_blades >= 3:
            warn(f"camera '{name}': a {dof.aperture_blades}-bladed aperture is rendered round")
        if not math.isclose(dof.aperture_ratio, 1.0):
            warn(f"camera '{name}': an anamorphic aperture (ratio {dof.aperture_ratio:g}) is rendered round")
    rigid, _ = _decompose(matrix)
    return CameraData(
        name=name,
        to_world=rigid,
        focal_length=camera.lens / MM_PER_TENTH_OF_METRE,
        horizontal_aperture=horizontal / MM_PER_TENTH_OF_METRE,
        vertical_aperture=vertical / MM_PER_TENTH_OF_METRE,
        horizontal_offset=camera.shift_x * sensor / MM_PER_TENTH_OF_METRE,
        vertical_offset=camera.shift_y * sensor / MM_PER_TENTH_OF_METRE,
        clipping=(camera.clip_start, camera.clip_end),
        f_stop=f_stop,
        focus_distance=max(focus, 1e-4),
        resolution=(width, height),
    )


# Cycles' equirectangular map is UsdLux's lat-long map with the axes relabelled: the map's +Z (the image centre)
# looks along Blender's +X, its +Y (the top) along +Z, its +X (a quarter in from the left) along +Y.
LATLONG_IN_BLENDER = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def convert_world(world, warn) -> Dome | None:
    """The world's background (`_world_background`) and its Ray Visibility (the Cycles add-on's)."""
    dome = _world_background(world, warn)
    visibility = getattr(world, "cycles_visibility", None) if world is not None else None
    if dome is not None and visibility is not None:
        dome.hidden = tuple(kind for kind in RAY_VISIBILITY if not getattr(visibility, kind, True))
    return dome


def _world_background(world, warn) -> Dome | None:
    """The world's background → a DomeLight: a constant colour × strength, or an Environment Texture (an
    equirectangular image, optionally turned by a Mapping node) × strength; None when it is black."""
    if world is None:
        return None
    tree = world.node_tree if not HAS_USE_NODES or world.use_nodes else None
    if tree is None:
        color = tuple(world.color)[:3]
    else:
        output = _active_output(tree, "OUTPUT_WORLD")
        if output is not None and output.inputs.get("Volume") is not None and _linked_from(output.inputs["Volume"]):
            warn(f"world '{world.name}': a world volume (fog) is not supported; rendered without it")
        background = _linked_from(output.inputs["Surface"]) if output is not None else None
        if background is None:
            return None
        if background.bl_idname != "ShaderNodeBackground":
            warn(f"world '{world.name}': node '{background.name}' ({background.bl_idname}) is not supported; "
                 f"the world is black")
            return None
        strength = _value(background, world.name, warn, "Strength")
        texture = _linked_from(background.inputs["Color"])
        if texture is not None and texture.bl_idname == "ShaderNodeTexEnvironment":
            return _environment_dome(world, texture, strength, warn)
        color = _value(background, world.name, warn, "Color")
        color = tuple(c * strength for c in color)
    return Dome(color=tuple(float(c) for c in color)) if max(color) > 0.0 else None


def _environment_dome(world, node, strength: float, warn) -> Dome | None:
    """A world's Environment Texture as a textured DomeLight, oriented as Cycles shows it."""
    where = f"world '{world.name}': Environment Texture '{node.name}'"
    image = node.image
    if image is None:
        warn(f"{where} has no image; the world is black")
        return None
    if node.projection != "EQUIRECTANGULAR":
        warn(f"{where}: the {node.projection.lower()} projection is not supported; the world is black")
        return None
    if image.packed_file is not None or image.source != "FILE":
        warn(f"{where}: image '{image.name}' is not a file on disk (packed or generated); save it as a file to "
             "render it with Troupe; the world is black")
        return None
    lookup = _mapping_rotation(_linked_from(node.inputs["Vector"]), where, warn)
    # Cycles shows in world direction d the texel of direction lookup·d; the dome shows the texel of its map frame's
    # direction world_from_map⁻¹·d: so world_from_map = lookup⁻¹ · LATLONG_IN_BLENDER.
    return Dome(color=(float(strength),) * 3, texture=bpy.path.abspath(image.filepath, library=image.library),
                world_from_map=lookup.T @ LATLONG_IN_BLENDER)


def _mapping_rotation(node, where: str, warn) -> np.ndarray:
    """The rotation a Mapping node applies to the direction an Environment Texture looks up (identity without
    one); its scale and location, which do not turn a direction, are warned about."""
    if node is None or node.bl_idname == "ShaderNodeTexCoord":
        return np.eye(3)
    if node.bl_idname != "ShaderNodeMapping":
        warn(f"{where}: its Vector comes from '{node.name}' ({node.bl_idname}), which Troupe does not evaluate; "
             "the image is mapped as without it")
        return np.eye(3)
    from mathutils import Euler

    rotation = np.array(Euler(tuple(node.inputs["Rotation"].default_value), "XYZ").to_matrix(), np.float64)
    location, scale = (tuple(node.inputs[name].default_value) for name in ("Location", "Scale"))
    if any(abs(v) > 1e-9 for v in location) or any(abs(v - 1.0) > 1e-9 for v in scale):
        warn(f"{where}: Mapping '{node.name}' location and scale are not supported for an environment; only its "
             "rotation is used")
    return rotation.T if node.vector_type == "TEXTURE" else rotation


# --- writing the stage ----------------------------------------------------------------------------------------

def _matrix(m: np.ndarray) -> Gf.Matrix4d:
    # USD matrices act on row vectors: the transpose of Blender's column-vector matrices.
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


class _Names:
    """Valid, unique prim names under each parent path."""

    def __init__(self):
        self._used: dict[Sdf.Path, set[str]] = {}

    def child(self, parent: Sdf.Path, name: str) -> Sdf.Path:
        used = self._used.setdefault(parent, set())
        base = Tf.MakeValidIdentifier(name) or "_"
        candidate, n = base, 1
        while candidate in used:
            n += 1
            candidate = f"{base}_{n}"
        used.add(candidate)
        return parent.AppendChild(candidate)


def _set_transform(xformable, matrix: np.ndarray) -> None:
    xformable.AddTransformOp().Set(_matrix(matrix))


def write_material(stage, path: Sdf.Path, surface: Surface | Mixture) -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, path)
    if isinstance(surface, Mixture):
        top = _write_mixture(stage, path, surface, [0])
    else:
        top = _write_preview_surface(stage, path, surface)
    material.CreateSurfaceOutput().ConnectToSource(top.ConnectableAPI(), "surface")
    return material


def _write_mixture(stage, path: Sdf.Path, mixture: Mixture, count: list[int]) -> UsdShade.Shader:
    """troupe:MixShader / troupe:AddShader under the material, its sides' UsdPreviewSurfaces each in a NodeGraph
    of its own (Closure0, Closure1, …) with their textures; `count` numbers them."""
    index = count[0]
    count[0] += 1
    shader = UsdShade.Shader.Define(stage, path.AppendChild(f"Mix{index}" if mixture.fac is not None
                                                            else f"Add{index}"))
    shader.CreateIdAttr("troupe:MixShader" if mixture.fac is not None else "troupe:AddShader")
    if mixture.fac is not None:
        fac = shader.CreateInput("fac", Sdf.ValueTypeNames.Float)
        fac.Set(mixture.fac)
        if mixture.angle is not None:
            kind, parameter = mixture.angle
            node = UsdShade.Shader.Define(stage, path.AppendChild(f"Fac{index}"))
            node.CreateIdAttr("troupe:Fresnel" if kind == "fresnel" else "troupe:LayerWeight")
            node.CreateInput("ior" if kind == "fresnel" else "blend", Sdf.ValueTypeNames.Float).Set(parameter)
            output = {"fresnel": "fac", "layer_fresnel": "fresnel", "layer_facing": "facing"}[kind]
            fac.ConnectToSource(node.ConnectableAPI(), output)
    for input_name, side in (("shader1", mixture.first), ("shader2", mixture.second)):
        if side is None:
            continue
        if isinstance(side, Mixture):
            source = _write_mixture(stage, path, side, count)
        else:
            scope = path.AppendChild(f"Closure{count[0]}")
            count[0] += 1
            UsdShade.NodeGraph.Define(stage, scope)
            source = _write_preview_surface(stage, scope, side)
        shader.CreateInput(input_name, Sdf.ValueTypeNames.Token).ConnectToSource(source.ConnectableAPI(), "surface")
    shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    return shader


def _write_preview_surface(stage, path: Sdf.Path, surface: Surface) -> UsdShade.Shader:
    """The UsdPreviewSurface of `surface` and its textures, under `path`."""
    shader = UsdShade.Shader.Define(stage, path.AppendChild("PreviewSurface"))
    shader.CreateIdAttr("UsdPreviewSurface")
    inputs = (
        ("diffuseColor", Sdf.ValueTypeNames.Color3f, Gf.Vec3f(*surface.diffuse)),
        ("emissiveColor", Sdf.ValueTypeNames.Color3f, Gf.Vec3f(*surface.emission)),
        ("metallic", Sdf.ValueTypeNames.Float, surface.metallic),
        ("roughness", Sdf.ValueTypeNames.Float, surface.roughness),
        ("ior", Sdf.ValueTypeNames.Float, surface.ior),
    )
    for name, type_name, value in inputs:
        shader.CreateInput(name, type_name).Set(value)
    if surface.specular is not None:
        shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*surface.specular))
    if surface.opacity < 1.0:
        shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(surface.opacity)
        shader.CreateInput("troupe:transmissionColor", Sdf.ValueTypeNames.Color3f).Set(
            Gf.Vec3f(*surface.transmission_color))
        if surface.thin_walled:
            shader.CreateInput("troupe:thinWalled", Sdf.ValueTypeNames.Bool).Set(True)
    if surface.glossy:
        shader.CreateInput("troupe:glossy", Sdf.ValueTypeNames.Bool).Set(True)
    if surface.opacity_threshold > 0.0:
        shader.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(surface.opacity_threshold)
    write_textures(stage, path, shader, {k: t for k, t in surface.textures.items()
                                         if not isinstance(t, (ProgramInput, BumpInput))})
    for input_name, program in sorted(surface.textures.items()):
        if isinstance(program, ProgramInput):
            write_program(stage, path, shader, input_name, program)
        elif isinstance(program, BumpInput):
            write_bump(stage, path, shader, program)
    shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    return shader


def write_mesh(stage, path: Sdf.Path, part: MeshPart) -> None:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    # Cycles shades and emits from both sides of every face.
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(part.points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(part.indices) // 3, 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(part.indices))
    lo, hi = part.points.min(axis=0), part.points.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    if part.normals is not None:
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(part.normals)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    primvars = UsdGeom.PrimvarsAPI(mesh)
    for name, uvs in part.uvs.items():
        primvars.CreatePrimvar(name, Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying).Set(
            Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uvs)))
    for name, colors in part.colors.items():
        primvars.CreatePrimvar(name, Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.faceVarying).Set(
            Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(colors)))


def write_visibility(prim: Usd.Prim, hidden) -> None:
    for kind in hidden:
        prim.CreateAttribute(f"troupe:visibility:{kind}", Sdf.ValueTypeNames.Bool).Set(False)


def write_light(stage, path: Sdf.Path, light: Light) -> None:
    schema = getattr(UsdLux, light.kind).Define(stage, path)
    write_visibility(schema.GetPrim(), light.hidden)
    _set_transform(schema, light.to_world)
    schema.CreateColorAttr(Gf.Vec3f(*light.color))
    schema.CreateIntensityAttr(light.intensity)
    if light.kind == "SphereLight":
        schema.CreateRadiusAttr(light.radius)
        schema.CreateTreatAsPointAttr(light.radius == 0.0)
    elif light.kind == "RectLight":
        schema.CreateWidthAttr(light.width)
        schema.CreateHeightAttr(light.height)
    elif light.kind == "DiskLight":
        schema.CreateRadiusAttr(light.radius)
    elif light.kind == "DistantLight":
        schema.CreateAngleAttr(light.angle)
        # Normalised, a distant light's intensity is the irradiance it gives, which is what a sun's strength is.
        schema.CreateNormalizeAttr(True)
    if light.cone is not None:
        shaping = UsdLux.ShapingAPI.Apply(schema.GetPrim())
        shaping.CreateShapingConeAngleAttr(light.cone[0])
        shaping.CreateShapingConeSoftnessAttr(light.cone[1])


def write_camera(stage, camera: CameraData) -> UsdGeom.Camera:
    usd = UsdGeom.Camera.Define(stage, CAMERA)
    _set_transform(usd, camera.to_world)
    usd.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    usd.CreateFocalLengthAttr(camera.focal_length)
    usd.CreateHorizontalApertureAttr(camera.horizontal_aperture)
    usd.CreateVerticalApertureAttr(camera.vertical_aperture)
    usd.CreateHorizontalApertureOffsetAttr(camera.horizontal_offset)
    usd.CreateVerticalApertureOffsetAttr(camera.vertical_offset)
    usd.CreateClippingRangeAttr(Gf.Vec2f(*camera.clipping))
    usd.CreateFStopAttr(camera.f_stop)
    usd.CreateFocusDistanceAttr(camera.focus_distance)
    settings = UsdRender.Settings.Define(stage, RENDER_SETTINGS)
    settings.CreateResolutionAttr(Gf.Vec2i(*camera.resolution))
    settings.CreateCameraRel().SetTargets([CAMERA])
    return usd


class _StageWriter:
    """Writes converted data to a new stage; shares one prototype per distinct evaluated geometry and material
    list, and one material prim per Blender material."""

    def __init__(self, warn: Warnings):
        self.warn = warn
        self.stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageMetersPerUnit(self.stage, 1.0)
        UsdGeom.SetStageUpAxis(self.stage, UsdGeom.Tokens.z)
        world = UsdGeom.Xform.Define(self.stage, WORLD)
        self.stage.SetDefaultPrim(world.GetPrim())
        world.GetPrim().CreateAttribute("troupe:defaultLight", Sdf.ValueTypeNames.Bool).Set(False)
        world.GetPrim().CreateAttribute("troupe:missingTextures", Sdf.ValueTypeNames.Token).Set("magenta")
        for path in (LOOKS, OBJECTS, LIGHTS):
            UsdGeom.Scope.Define(self.stage, path)
        # A class prim: composed into each instance by reference, never rendered itself.
        self.stage.CreateClassPrim(PROTOTYPES)
        self.names = _Names()
        self.materials: dict[object, Sdf.Path] = {}
        self.generated: set[object] = set()  # the materials that read Generated texture coordinates
        self.prototypes: dict[object, _Prototype | None] = {}

    def material(self, material) -> Sdf.Path:
        key = material.original.name_full if material is not None else None
        if key not in self.materials:
            surface = convert_material(material, self.warn)
            path = self.names.child(LOOKS, surface.name)
            write_material(self.stage, path, surface)
            self.materials[key] = path
            if _reads_generated(surface):
                self.generated.add(key)
        return self.materials[key]

    def reads_generated(self, material) -> bool:
        self.material(material)
        return (material.original.name_full if material is not None else None) in self.generated

    def prototype(self, obj, materials) -> _Prototype | None:
        key = (obj.data.as_pointer() if obj.data is not None else obj.as_pointer(),
               tuple(m.as_pointer() if m is not None else 0 for m in materials))
        if key not in self.prototypes:
            parts = convert_geometry(obj, any(self.reads_generated(m) for m in materials))
            if not parts:
                self.prototypes[key] = None
            else:
                proto = _Prototype(self.names.child(PROTOTYPES, obj.name))
                UsdGeom.Xform.Define(self.stage, proto.path)
                for part in parts:
                    part_path = self.names.child(proto.path, f"slot{part.slot}")
                    write_mesh(self.stage, part_path, part)
                    proto.parts.append((part_path.name, part.slot))
                self.prototypes[key] = proto
        return self.prototypes[key]

    def instance(self, name: str, matrix: np.ndarray, proto: _Prototype, materials, hidden=()) -> None:
        path = self.names.child(OBJECTS, name)
        xform = UsdGeom.Xform.Define(self.stage, path)
        _set_transform(xform, matrix)
        write_visibility(xform.GetPrim(), hidden)
        xform.GetPrim().GetReferences().AddInternalReference(proto.path)
        for part_name, slot in proto.parts:
            # The binding is authored on the instance: a reference cannot carry a path outside its prototype.
            material = materials[slot] if slot < len(materials) else None
            over = self.stage.OverridePrim(path.AppendChild(part_name))
            UsdShade.MaterialBindingAPI.Apply(over).Bind(UsdShade.Material.Get(self.stage, self.material(material)))

    def light(self, light: Light) -> None:
        write_light(self.stage, self.names.child(LIGHTS, light.name), light)


def _reads_generated(surface: Surface | Mixture | None) -> bool:
    if isinstance(surface, Mixture):
        return _reads_generated(surface.first) or _reads_generated(surface.second)
    programs = [t.height if isinstance(t, BumpInput) else t for t in surface.textures.values()] \
        if surface is not None else []
    return any(isinstance(t, ProgramInput) and t.reads_generated for t in programs)


def _instance_name(instance) -> str:
    obj = instance.object
    if not instance.is_instance:
        return obj.name
    # Unused entries of the persistent id hold INT_MAX; the rest name the instance the same way every frame.
    ids = "_".join(str(i) for i in instance.persistent_id if 0 <= i < 2**31 - 1)
    return f"{instance.parent.name}_{obj.name}_{ids}"


def _slot_materials(obj) -> list:
    slots = [slot.material for slot in obj.material_slots]
    if slots:
        return slots
    return list(obj.data.materials) if hasattr(obj.data, "materials") else []


def export_depsgraph(depsgraph) -> Export:
    """Write the scene that `depsgraph` evaluates (at its current frame) to a new in-memory USD stage.

    Raises ExportError when the scene has no camera; everything else that cannot be carried over is in the
    returned warnings, by name.
    """
    warn = Warnings()
    scene = depsgraph.scene_eval if hasattr(depsgraph, "scene_eval") else depsgraph.scene
    if scene.camera is None:
        raise ExportError(f"scene '{scene.name}' has no active camera")
    if scene.render.use_motion_blur:
        warn("motion blur is not supported; the frame is rendered at its own time")
    writer = _StageWriter(warn)
    for instance in depsgraph.object_instances:
        obj = instance.object
        if not instance.is_instance and not instance.show_self:
            continue
        matrix = np.array(instance.matrix_world, dtype=np.float64)
        name = _instance_name(instance)
        if obj.type in MESH_LIKE:
            _warn_hair(obj, warn)
            materials = _slot_materials(obj)
            proto = writer.prototype(obj, materials)
            if proto is not None:
                writer.instance(name, matrix, proto, materials, hidden_from(obj, materials))
        elif obj.type == "LIGHT":
            light = convert_light_object(obj, matrix, name, warn)
            if light is not None:
                writer.light(light)
        elif obj.type not in NOT_RENDERED:
            warn(f"object '{obj.name}': {obj.type} objects are not supported; skipped")
    camera_object = scene.camera.evaluated_get(depsgraph)
    write_camera(writer.stage, convert_camera(camera_object, scene.render, warn))
    dome = convert_world(scene.world, warn)
    if dome is not None:
        usd = UsdLux.DomeLight.Define(writer.stage, ENVIRONMENT)
        usd.CreateColorAttr(Gf.Vec3f(*dome.color))
        usd.CreateIntensityAttr(1.0)
        write_visibility(usd.GetPrim(), dome.hidden)
        if dome.texture is not None:
            usd.CreateTextureFileAttr(Sdf.AssetPath(dome.texture))
            usd.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
            turn = np.eye(4)
            turn[:3, :3] = dome.world_from_map
            usd.AddTransformOp().Set(_matrix(turn))
    return Export(writer.stage, list(warn))
