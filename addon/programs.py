"""Blender's colour and value nodes → shading program networks (the export's part for node graphs that compute a
material input: a Checker, a Color Ramp, Math, Mix, …; `backend/scene/shading_program.py` says how they run).

A BSDF input fed by one of the nodes in SETTINGS is exported as that node and everything upstream of it, each node a
shader prim `troupe:<name>` (its bl_idname without `ShaderNode`) whose inputs are its enabled sockets by identifier,
linked or valued, and whose settings (the properties in SETTINGS, a Color Ramp's stops) are inputs of their own.
Upstream of them: RGB and Value nodes are folded into constants; a Texture Coordinate's UV (or a UV Map node)
becomes a UsdPrimvarReader_float2 of the UV map, its Generated (also what an unlinked Vector of a texture node reads)
a UsdPrimvarReader_float3 of the mesh's `troupe:generated` primvar, which the export writes for the meshes that
need it; an Image Texture a UsdUVTexture (`textures.texture_input`), a Color Attribute or Attribute node a
UsdPrimvarReader_float3 (`textures.attribute_input`). Any other node is warned about by name, and the input it
feeds keeps its own value.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from pxr import Gf, Sdf, Tf, UsdShade

from .textures import TextureInput, attribute_input, from_socket, texture_input, uv_primvar, write_uv_texture

SETTINGS = {
    "ShaderNodeMath": ("operation", "use_clamp"),
    "ShaderNodeMix": ("data_type", "blend_type", "clamp_factor", "clamp_result", "factor_mode"),
    "ShaderNodeMixRGB": ("blend_type", "use_clamp"),
    "ShaderNodeValToRGB": (),
    "ShaderNodeTexChecker": (),
    "ShaderNodeTexNoise": ("noise_dimensions", "noise_type", "normalize"),
    "ShaderNodeInvert": (),
    "ShaderNodeRGBToBW": (),
    "ShaderNodeClamp": ("clamp_type",),
    "ShaderNodeMapRange": ("data_type", "interpolation_type", "clamp"),
    "ShaderNodeSeparateColor": ("mode",),
    "ShaderNodeSeparateRGB": (),
    "ShaderNodeSeparateXYZ": (),
    "ShaderNodeCombineColor": ("mode",),
    "ShaderNodeCombineRGB": (),
    "ShaderNodeCombineXYZ": (),
    "ShaderNodeGamma": (),
    "ShaderNodeBrightContrast": (),
}
GENERATED = "troupe:generated"  # the primvar of Blender's Generated texture coordinates
_TYPES = {"VALUE": Sdf.ValueTypeNames.Float, "RGBA": Sdf.ValueTypeNames.Color3f, "VECTOR": Sdf.ValueTypeNames.Vector3f}
# Blender's implicit conversion of a colour into a float socket: the scene-linear (Rec. 709) luminance.
_LUMINANCE = (0.2126, 0.7152, 0.0722)


@dataclass
class ProgramNode:
    """One shader prim of a program network: `inputs` maps an input name to ("value", type, value) or
    ("link", node name, output name, type)."""

    name: str
    shader_id: str
    inputs: dict[str, tuple] = field(default_factory=dict)
    outputs: dict[str, Sdf.ValueTypeName] = field(default_factory=dict)
    texture: TextureInput | None = None


@dataclass
class ProgramInput:
    """The network that computes one UsdPreviewSurface input, its nodes in dependency order."""

    nodes: list[ProgramNode]
    root: tuple[str, str]  # (node name, output name)

    @property
    def reads_generated(self) -> bool:
        return any(n.shader_id == "UsdPrimvarReader_float3" and n.inputs["varname"][2] == GENERATED
                   for n in self.nodes)


def program_input(socket, where: str, warn) -> ProgramInput | None:
    """The network feeding `socket` when a node of SETTINGS feeds it, else None."""
    source = from_socket(socket)
    if source is None or source.node.bl_idname not in SETTINGS:
        return None
    graph = _Graph(where, warn)
    return ProgramInput(graph.nodes, (graph.node(source.node), _name(source.identifier)))


@dataclass
class BumpInput:
    """A Bump node on a BSDF's Normal: its Height's network (`height.root`) and its settings."""

    height: ProgramInput
    strength: float
    distance: float
    invert: bool


def bump_input(socket, where: str, warn) -> BumpInput | None:
    """The Bump node feeding a Normal `socket`, else None; a Bump of a constant height bends nothing (None)."""
    source = from_socket(socket)
    if source is None or source.node.bl_idname != "ShaderNodeBump":
        return None
    node = source.node
    for name in ("Strength", "Distance", "Normal"):
        if node.inputs[name].is_linked:
            warn(f"{where}: the {name} of Bump '{node.name}' is linked, which is not supported; "
                 + ("it bends the surface's own normal" if name == "Normal" else "its own value is used"))
    graph = _Graph(where, warn)
    fed = graph.feed(node.inputs["Height"], node)
    if fed[0] == "value":
        return None
    return BumpInput(ProgramInput(graph.nodes, (fed[1], fed[2])), float(node.inputs["Strength"].default_value),
                     float(node.inputs["Distance"].default_value), bool(node.invert))


def _name(identifier: str) -> str:
    return Tf.MakeValidIdentifier(identifier)


def _plain(value):
    try:
        return tuple(float(c) for c in tuple(value)[:3])
    except TypeError:
        return float(value)


class _Graph:
    def __init__(self, where: str, warn):
        self.where, self.warn = where, warn
        self.nodes: list[ProgramNode] = []
        self.names: dict[object, str] = {}

    def _add(self, key, name: str, shader_id: str) -> ProgramNode:
        node = ProgramNode(_name(name), shader_id)
        self.names[key] = node.name
        return node

    def node(self, blender_node) -> str:
        """The program node of a node of SETTINGS (added once), its inputs first."""
        key = blender_node.as_pointer()
        if key in self.names:
            return self.names[key]
        node = self._add(key, blender_node.name, "troupe:" + blender_node.bl_idname[len("ShaderNode"):])
        for socket in blender_node.inputs:
            if socket.enabled and socket.type in _TYPES:
                node.inputs[_name(socket.identifier)] = self.feed(socket, blender_node)
        for prop in SETTINGS[blender_node.bl_idname]:
            if hasattr(blender_node, prop):
                value = getattr(blender_node, prop)
                value_type = Sdf.ValueTypeNames.Bool if isinstance(value, bool) else Sdf.ValueTypeNames.Token
                node.inputs[prop] = ("value", value_type, value)
        if blender_node.bl_idname == "ShaderNodeValToRGB":
            self._ramp(blender_node, node)
        node.outputs = {_name(s.identifier): _TYPES[s.type] for s in blender_node.outputs
                        if s.enabled and s.type in _TYPES}
        self.nodes.append(node)
        return node.name

    def _ramp(self, blender_node, node: ProgramNode) -> None:
        ramp = blender_node.color_ramp
        if ramp.color_mode != "RGB" or ramp.interpolation not in ("LINEAR", "CONSTANT", "EASE"):
            self.warn(f"{self.where}: Color Ramp '{blender_node.name}' in {ramp.color_mode} mode with "
                      f"{ramp.interpolation} interpolation is rendered as RGB with linear interpolation")
        interpolation = ramp.interpolation if ramp.interpolation in ("LINEAR", "CONSTANT", "EASE") else "LINEAR"
        node.inputs["interpolation"] = ("value", Sdf.ValueTypeNames.Token, interpolation)
        node.inputs["positions"] = ("value", Sdf.ValueTypeNames.FloatArray, [e.position for e in ramp.elements])
        node.inputs["colors"] = ("value", Sdf.ValueTypeNames.Float4Array,
                                 [Gf.Vec4f(*e.color) for e in ramp.elements])

    def feed(self, socket, blender_node) -> tuple:
        """What feeds an input socket of a program node: ("value", type, value) or ("link", node, output, type)."""
        value_type = _TYPES[socket.type]
        source = from_socket(socket)
        if source is None:
            if socket.type == "VECTOR" and blender_node.bl_idname.startswith("ShaderNodeTex"):
                return self._reader("Read_Generated", "UsdPrimvarReader_float3", GENERATED, value_type)
            return "value", value_type, _plain(socket.default_value)
        node = source.node
        if node.bl_idname in SETTINGS:
            return "link", self.node(node), _name(source.identifier), value_type
        if node.bl_idname in ("ShaderNodeRGB", "ShaderNodeValue"):
            value = _plain(node.outputs[0].default_value)
            if socket.type == "VALUE" and isinstance(value, tuple):
                value = sum(w * c for w, c in zip(_LUMINANCE, value))
            return "value", value_type, value
        if node.bl_idname == "ShaderNodeTexCoord" and source.name in ("UV", "Generated"):
            if source.name == "UV":
                return self._reader("Read_UV", "UsdPrimvarReader_float2", uv_primvar(""), value_type)
            return self._reader("Read_Generated", "UsdPrimvarReader_float3", GENERATED, value_type)
        if node.bl_idname == "ShaderNodeUVMap":
            return self._reader(f"Read_UV_{node.uv_map}", "UsdPrimvarReader_float2", uv_primvar(node.uv_map),
                                value_type)
        if node.bl_idname == "ShaderNodeTexImage":
            texture = texture_input(socket, self.where, self.warn)
            if texture is not None:
                return self._texture(node, texture, value_type)
        elif node.bl_idname in ("ShaderNodeVertexColor", "ShaderNodeAttribute"):
            attribute = attribute_input(socket, self.where, self.warn)
            if attribute is not None:
                return self._reader(f"Read_{attribute.primvar}", "UsdPrimvarReader_float3", attribute.primvar,
                                    value_type)
        else:
            self.warn(f"{self.where}: '{node.name}' ({node.bl_idname}, output {source.name}) feeding "
                      f"'{socket.name}' of '{blender_node.name}' is not evaluated; the input's own value is used")
        return "value", value_type, _plain(socket.default_value)

    def _reader(self, name: str, shader_id: str, varname: str, value_type) -> tuple:
        key = (shader_id, varname)
        if key not in self.names:
            node = self._add(key, name, shader_id)
            node.inputs["varname"] = ("value", Sdf.ValueTypeNames.Token if shader_id.endswith("2")
                                      else Sdf.ValueTypeNames.String, varname)
            output_type = Sdf.ValueTypeNames.Float2 if shader_id.endswith("2") else Sdf.ValueTypeNames.Float3
            node.outputs = {"result": output_type}
            self.nodes.append(node)
        return "link", self.names[key], "result", value_type

    def _texture(self, blender_node, texture: TextureInput, value_type) -> tuple:
        key = (blender_node.as_pointer(), texture.output)
        if key not in self.names:
            node = self._add(key, f"{blender_node.name}_{texture.output}", "UsdUVTexture")
            node.texture = texture
            self.nodes.append(node)
        return "link", self.names[key], texture.output, value_type


def write_bump(stage, material_path: Sdf.Path, shader: UsdShade.Shader, bump: BumpInput) -> None:
    """A troupe:Bump under the material, its Height the network's root, its Normal the UsdPreviewSurface's."""
    usd = UsdShade.Shader.Define(stage, material_path.AppendChild("normal_Bump"))
    usd.CreateIdAttr("troupe:Bump")
    usd.CreateInput("Strength", Sdf.ValueTypeNames.Float).Set(bump.strength)
    usd.CreateInput("Distance", Sdf.ValueTypeNames.Float).Set(bump.distance)
    usd.CreateInput("invert", Sdf.ValueTypeNames.Bool).Set(bump.invert)
    height = usd.CreateInput("Height", Sdf.ValueTypeNames.Float)
    root, output = _write_nodes(stage, material_path, "normal", bump.height)
    height.ConnectToSource(root.ConnectableAPI(), output)
    surface_input = shader.GetInput("normal") or shader.CreateInput("normal", Sdf.ValueTypeNames.Normal3f)
    surface_input.ConnectToSource(usd.CreateOutput("Normal", Sdf.ValueTypeNames.Normal3f))


def write_program(stage, material_path: Sdf.Path, shader: UsdShade.Shader, input_name: str,
                  program: ProgramInput) -> None:
    """The network's shader prims under the material (named `<input>_<node>`), its root connected to the
    UsdPreviewSurface's `input_name`."""
    root, output = _write_nodes(stage, material_path, input_name, program)
    value_type = Sdf.ValueTypeNames.Color3f if input_name == "diffuseColor" else Sdf.ValueTypeNames.Float
    surface_input = shader.GetInput(input_name) or shader.CreateInput(input_name, value_type)
    surface_input.ConnectToSource(root.ConnectableAPI(), output)


def _write_nodes(stage, material_path: Sdf.Path, prefix: str, program: ProgramInput):
    """The network's shader prims under the material, named `<prefix>_<node>`: (the root's prim, its output)."""
    prims: dict[str, UsdShade.Shader] = {}
    for node in program.nodes:
        path = material_path.AppendChild(f"{prefix}_{node.name}")
        if node.texture is not None:
            prims[node.name] = write_uv_texture(stage, material_path, path, node.texture,
                                                path.GetParentPath().AppendChild(f"{path.name}_Mapping"))
            continue
        usd = UsdShade.Shader.Define(stage, path)
        usd.CreateIdAttr(node.shader_id)
        for name, fed in node.inputs.items():
            if fed[0] == "value":
                usd.CreateInput(name, fed[1]).Set(fed[2])
            else:
                source, output, value_type = fed[1], fed[2], fed[3]
                usd.CreateInput(name, value_type).ConnectToSource(prims[source].ConnectableAPI(), output)
        for name, value_type in node.outputs.items():
            usd.CreateOutput(name, value_type)
        prims[node.name] = usd
    root, output = program.root
    return prims[root], output
