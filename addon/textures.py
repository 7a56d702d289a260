"""Blender's Image Texture nodes → UsdUVTexture networks (the export's part for textures).

What a material input can read, as Cycles evaluates it:
- an Image Texture's Color (rgb; a scalar input such as Roughness reads its red channel, which is the value Cycles
  takes for a grey image) or Alpha (a), directly or through Separate Color / Separate RGB (r, g or b);
- its Vector from the mesh's active render UV map (unlinked, a Texture Coordinate node's UV, or a UV Map node naming
  no map), or a named UV Map, optionally through a Mapping node of type Point (scale, then rotation about Z, then
  location: a UsdTransform2d);
- Repeat, Extend, Clip and Mirror extension (UsdUVTexture's repeat, clamp, black and mirror), its image's colour
  space (sRGB, or a linear / Non-Color one read raw);
- a Normal Map node in tangent space at strength 1 (rgb · 2 − 1, UsdPreviewSurface's normal);
- a colour input (Base Color) from a Color Attribute node or an Attribute node's Color of a geometry attribute:
  a UsdPrimvarReader_float3 of the mesh's colour primvar (`displayColor` for the render colour attribute, which a
  Color Attribute node naming none reads; every colour attribute is exported under its own name too, per corner).
Anything else between the texture and the input is warned about by name, and the input keeps its own value. A
packed image is written, byte for byte, to a file with the image's name in a folder named by its content in the
temporary folder, since USD names textures by file.
"""
from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass

import bpy
from pxr import Gf, Sdf, Tf, UsdShade

DEFAULT_UV = "st"  # the primvar that holds the active render UV map (UsdPreviewSurface's convention)
EXTENSIONS = {"REPEAT": "repeat", "EXTEND": "clamp", "CLIP": "black", "MIRROR": "mirror"}
SEPARATED = {"Red": "r", "R": "r", "Green": "g", "G": "g", "Blue": "b", "B": "b"}
NORMAL_MAP_SCALE, NORMAL_MAP_BIAS = (2.0, 2.0, 2.0, 1.0), (-1.0, -1.0, -1.0, 0.0)


@dataclass
class TextureInput:
    """One UsdUVTexture that feeds a UsdPreviewSurface input."""

    file: str
    colour_space: str  # "sRGB" or "raw"
    output: str = "rgb"  # rgb, r, g, b or a
    scale: tuple = (1.0, 1.0, 1.0, 1.0)
    bias: tuple = (0.0, 0.0, 0.0, 0.0)
    wrap: str = "repeat"
    uv: str = DEFAULT_UV  # the st primvar it reads
    mapping: tuple | None = None  # a UsdTransform2d's (scale (2), rotation in degrees, translation (2))


@dataclass
class AttributeInput:
    """A mesh's colour primvar that feeds a UsdPreviewSurface colour input (a UsdPrimvarReader_float3)."""

    primvar: str


RENDER_COLOR = "displayColor"  # the primvar of the render colour attribute (USD's name for a mesh's own colour)


def color_primvar(attribute_name: str) -> str:
    return RENDER_COLOR if not attribute_name else Tf.MakeValidIdentifier(attribute_name)


def attribute_input(socket, where: str, warn) -> AttributeInput | None:
    """The colour attribute feeding a colour `socket` through a Color Attribute or Attribute node, or None when
    neither does; an output or attribute that cannot be carried over is warned about (and gives None)."""
    source = from_socket(socket)
    if source is None or source.node.bl_idname not in ("ShaderNodeVertexColor", "ShaderNodeAttribute"):
        return None
    node = source.node
    what = f"{where}: '{node.name}' ({node.bl_idname})"
    if source.name != "Color":
        warn(f"{what}: its {source.name} output is not supported; the input keeps its own value")
        return None
    if node.bl_idname == "ShaderNodeVertexColor":
        return AttributeInput(color_primvar(node.layer_name))
    if node.attribute_type != "GEOMETRY" or not node.attribute_name:
        warn(f"{what}: a {node.attribute_type.lower()} attribute '{node.attribute_name}' is not supported; the input "
             "keeps its own value")
        return None
    return AttributeInput(color_primvar(node.attribute_name))


def from_socket(socket):
    """The output socket feeding a linked input, through reroutes; None when the input is not linked."""
    while socket.is_linked:
        link = socket.links[0]
        if link.from_node.type != "REROUTE":
            return link.from_socket
        socket = link.from_node.inputs[0]
    return None


def uv_primvar(uv_name: str) -> str:
    return DEFAULT_UV if not uv_name else Tf.MakeValidIdentifier(uv_name)


def texture_input(socket, where: str, warn, scalar: bool = False) -> TextureInput | None:
    """The texture feeding `socket` (an input of the shader named in `where`), or None when no Image Texture does;
    what cannot be carried over is warned about (and gives None)."""
    source = from_socket(socket)
    if source is None:
        return None
    node, channel = source.node, None
    if node.bl_idname in ("ShaderNodeSeparateColor", "ShaderNodeSeparateRGB"):
        if getattr(node, "mode", "RGB") != "RGB" or source.name not in SEPARATED:
            return None
        channel = SEPARATED[source.name]
        source = from_socket(node.inputs[0])
        if source is None:
            return None
        node = source.node
    if node.bl_idname != "ShaderNodeTexImage":
        return None
    if source.name == "Alpha":
        output = "a" if channel is None else None
    else:
        output = channel or ("r" if scalar else "rgb")
    what = f"{where}: Image Texture '{node.name}'"
    if output is None:
        warn(f"{what}: its Alpha through a Separate Color node is not supported; the input keeps its own value")
        return None
    file = _image_file(node.image, what, warn)
    if file is None:
        return None
    if node.projection != "FLAT":
        warn(f"{what}: the {node.projection.lower()} projection is not supported; mapped flat by its UV map")
    if node.interpolation not in ("Linear", "Smart", "Cubic"):
        warn(f"{what}: {node.interpolation} interpolation is rendered as linear (with mip levels)")
    uv, mapping = _coordinates(node, what, warn)
    return TextureInput(file=file, colour_space=_colour_space(node.image, what, warn), output=output,
                        wrap=EXTENSIONS.get(node.extension, "repeat"), uv=uv, mapping=mapping)


def normal_map_input(socket, where: str, warn) -> TextureInput | None:
    """A Normal Map node (tangent space) on `socket` as a normal texture; None (warned) for anything else."""
    source = from_socket(socket)
    if source is None:
        return None
    node = source.node
    if node.bl_idname != "ShaderNodeNormalMap" or node.space != "TANGENT":
        warn(f"{where}: '{socket.name}' is driven by '{node.name}' ({node.bl_idname}); only a Normal Map node in "
             "tangent space is supported; rendered without it")
        return None
    strength = node.inputs["Strength"]
    if strength.is_linked or abs(strength.default_value - 1.0) > 1e-6:
        warn(f"{where}: Normal Map '{node.name}' strength {strength.default_value:g} is rendered at strength 1")
    texture = texture_input(node.inputs["Color"], where, warn)
    if texture is None:
        warn(f"{where}: Normal Map '{node.name}' is not fed by an Image Texture; rendered without it")
        return None
    texture.scale, texture.bias = NORMAL_MAP_SCALE, NORMAL_MAP_BIAS
    return texture


def _image_file(image, what: str, warn) -> str | None:
    if image is None:
        warn(f"{what} has no image; the input keeps its own value")
        return None
    if image.source != "FILE":
        kind = "a UDIM set" if image.source == "TILED" else f"a {image.source.lower()} image"
        warn(f"{what}: image '{image.name}' is {kind}, which is not supported; the input keeps its own value")
        return None
    if image.packed_file is not None:
        data = bytes(image.packed_file.data)
        stem, suffix = os.path.splitext(os.path.basename(bpy.path.abspath(image.filepath)) or image.name)
        # A folder per content, the file keeping the image's own name so that a message about it names the image.
        name = (bpy.path.clean_name(stem) or "image") + (suffix or ".png")
        path = os.path.join(tempfile.gettempdir(), "troupe-packed", hashlib.sha256(data).hexdigest(), name)
        if not os.path.exists(path):
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path + ".part", "wb") as out:
                out.write(data)
            os.replace(path + ".part", path)
        return path
    return bpy.path.abspath(image.filepath, library=image.library)


def _colour_space(image, what: str, warn) -> str:
    name = image.colorspace_settings.name
    if name == "sRGB":
        return "sRGB"
    if name not in ("Non-Color", "Raw", "Linear", "Linear Rec.709", "Linear CIE-XYZ E", "Linear Rec.2020"):
        warn(f"{what}: colour space '{name}' is read as linear")
    return "raw"


def _coordinates(node, what: str, warn) -> tuple[str, tuple | None]:
    """(st primvar, UsdTransform2d values or None) of an Image Texture's Vector."""
    source = from_socket(node.inputs["Vector"])
    mapping = None
    if source is not None and source.node.bl_idname == "ShaderNodeMapping":
        mapping = _mapping(source.node, what, warn)
        source = from_socket(source.node.inputs["Vector"])
    if source is None:
        return DEFAULT_UV, mapping
    if source.node.bl_idname == "ShaderNodeUVMap":
        return uv_primvar(source.node.uv_map), mapping
    if source.node.bl_idname == "ShaderNodeTexCoord" and source.name == "UV":
        return DEFAULT_UV, mapping
    warn(f"{what}: its Vector comes from '{source.node.name}' ({source.node.bl_idname}, {source.name}), which is not "
         "supported; it reads the active UV map")
    return DEFAULT_UV, mapping


def _mapping(node, what: str, warn) -> tuple | None:
    if node.vector_type != "POINT" or any(node.inputs[n].is_linked for n in ("Location", "Rotation", "Scale")):
        warn(f"{what}: Mapping '{node.name}' of type {node.vector_type.lower()} or with linked inputs is not "
             "supported; the texture is mapped without it")
        return None
    location, rotation, scale = (tuple(node.inputs[n].default_value) for n in ("Location", "Rotation", "Scale"))
    if abs(rotation[0]) > 1e-9 or abs(rotation[1]) > 1e-9:
        warn(f"{what}: Mapping '{node.name}' rotates about X or Y, which a UV map cannot; only its Z rotation is used")
    return (scale[0], scale[1]), math.degrees(rotation[2]), (location[0], location[1])


def write_textures(stage, material_path: Sdf.Path, shader: UsdShade.Shader,
                   textures: dict[str, TextureInput | AttributeInput]):
    """UsdUVTexture networks (and UsdPrimvarReader_float3s of colour attributes) under the material, each connected
    to its input of the UsdPreviewSurface."""
    for input_name, texture in sorted(textures.items()):
        if isinstance(texture, AttributeInput):
            reader = UsdShade.Shader.Define(stage, material_path.AppendChild(f"Attribute_{input_name}"))
            reader.CreateIdAttr("UsdPrimvarReader_float3")
            reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(texture.primvar)
            reader.CreateOutput("result", Sdf.ValueTypeNames.Float3)
            surface_input = shader.GetInput(input_name) or shader.CreateInput(input_name, Sdf.ValueTypeNames.Color3f)
            surface_input.ConnectToSource(reader.ConnectableAPI(), "result")
            continue
        usd = write_uv_texture(stage, material_path, material_path.AppendChild(f"Texture_{input_name}"), texture,
                               material_path.AppendChild(f"Mapping_{input_name}"))
        input_type = {"diffuseColor": Sdf.ValueTypeNames.Color3f, "emissiveColor": Sdf.ValueTypeNames.Color3f,
                      "normal": Sdf.ValueTypeNames.Normal3f}.get(input_name, Sdf.ValueTypeNames.Float)
        surface_input = shader.GetInput(input_name) or shader.CreateInput(input_name, input_type)
        surface_input.ConnectToSource(usd.ConnectableAPI(), texture.output)


def write_uv_texture(stage, material_path: Sdf.Path, path: Sdf.Path, texture: TextureInput,
                     mapping_path: Sdf.Path) -> UsdShade.Shader:
    """A UsdUVTexture at `path` reading its st from the material's reader of its UV map (one per map), through a
    UsdTransform2d at `mapping_path` where it is mapped."""
    st_source = UsdShade.Shader.Define(stage, material_path.AppendChild(f"Reader_{texture.uv}"))
    st_source.CreateIdAttr("UsdPrimvarReader_float2")
    st_source.CreateInput("varname", Sdf.ValueTypeNames.Token).Set(texture.uv)
    st_source.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    if texture.mapping is not None:
        node = UsdShade.Shader.Define(stage, mapping_path)
        node.CreateIdAttr("UsdTransform2d")
        node.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source.ConnectableAPI(), "result")
        scale, rotation, translation = texture.mapping
        node.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*scale))
        node.CreateInput("rotation", Sdf.ValueTypeNames.Float).Set(rotation)
        node.CreateInput("translation", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*translation))
        node.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        st_source = node
    usd = UsdShade.Shader.Define(stage, path)
    usd.CreateIdAttr("UsdUVTexture")
    usd.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture.file))
    usd.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(texture.colour_space)
    usd.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source.ConnectableAPI(), "result")
    for wrap in ("wrapS", "wrapT"):
        usd.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set(texture.wrap)
    usd.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*texture.scale))
    usd.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*texture.bias))
    output_type = Sdf.ValueTypeNames.Float3 if texture.output == "rgb" else Sdf.ValueTypeNames.Float
    usd.CreateOutput(texture.output, output_type)
    return usd
