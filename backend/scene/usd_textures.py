"""UsdUVTexture networks: which image feeds which UsdPreviewSurface input, and how.

A UsdPreviewSurface input connected (directly, or through the material's interface) to an output of a
`UsdUVTexture` becomes a binding (`render/layout.py` lays one out): the image read with OpenImageIO in its
`sourceColorSpace` and held once by content in the stage's `ImageTable`, the output (rgb, r, g, b, a), `scale` and
`bias`, `wrapS`/`wrapT`, and the texture coordinates: the `UsdPrimvarReader_float2` on its `st` (its `varname`;
`st` when nothing is connected), through a `UsdTransform2d` (scale, then rotation in degrees, then translation) if
there is one. Images inside a .usdz package are read from the package.

An input of the base colour, roughness, metallic or opacity connected to a `UsdPrimvarReader_float` or
`UsdPrimvarReader_float3` (a displayColor network, or Blender's Color Attribute node) reads the mesh's primvar of
that `varname` at the hit, interpolated from its triangle's corners (image PRIMVAR in the binding; the loader reads
the values per corner into `corner_values`), or the reader's `fallback` on a mesh without it.

An image that cannot be read (missing, or not decodable) is an error naming the file and the material, unless the
stage's textures are read with `missing="magenta"` (the loader's `missing_textures`): then it is read as one
magenta texel, linear (1, 0, 1) with alpha 1, with a warning naming the file and the material, as Cycles renders an
image it cannot load. A UDIM set (`<UDIM>` in the path) or an st from another kind of node gets a warning and the
input keeps its own value.
"""
from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdShade

from . import texture_bindings as layout
from .shading_program import BUMP, IMAGE, PRIMVAR, PROGRAM_IDS, PROGRAM_WIDTH, TEXCOORD, ProgramBuilder, ProgramError

DEFAULT_VARNAME = "st"
MISSING_MODES = ("error", "magenta")
# Cycles' IMAGE_TEXTURE_MISSING_RGBA. Cycles gives it to whatever reads the Image Texture, a Normal Map node too
# (which then tilts the normal towards tangent-space (1, -1, 1)); Troupe does the same rather than a flat normal,
# so that F12 of a scene with a missing normal map still looks like Cycles' render of it.
MISSING_RGBA = (1.0, 0.0, 1.0, 1.0)


PRIMVAR_READERS = {"UsdPrimvarReader_float": 0.0, "UsdPrimvarReader_float3": (0.0, 0.0, 0.0)}  # id: fallback
PRIMVAR_INPUTS = ("diffuseColor", "roughness", "metallic", "opacity")


def texture_source(shader_input: UsdShade.Input):
    """The UsdUVTexture, UsdPrimvarReader or shading program node (shading_program.py) and output name an input
    reads, or None when it reads none."""
    for attr in shader_input.GetValueProducingAttributes():
        if UsdShade.Utils.GetType(attr.GetName()) != UsdShade.AttributeType.Output:
            continue
        shader = UsdShade.Shader(attr.GetPrim())
        if shader and (shader.GetShaderId() in ("UsdUVTexture", BUMP, *PRIMVAR_READERS) or
                       shader.GetShaderId() in PROGRAM_IDS):
            return shader, UsdShade.Utils.GetBaseNameAndType(attr.GetName())[0]
    return None


def _value(shader: UsdShade.Shader, name: str, fallback, time):
    shader_input = shader.GetInput(name)
    if not shader_input:
        return fallback
    for attr in shader_input.GetValueProducingAttributes():
        if UsdShade.Utils.GetType(attr.GetName()) != UsdShade.AttributeType.Output:
            value = attr.Get(time)
            if value is not None:
                return value
    return fallback


class StageTextures:
    """The texture bindings of a stage's materials, and the images they read."""

    def __init__(self, warn, time, missing: str = "error"):
        if missing not in MISSING_MODES:
            raise ValueError(f"missing textures {missing!r} is none of {', '.join(MISSING_MODES)}")
        self.warn, self.time, self.missing = warn, time, missing
        self._images = None
        self.bindings: dict[int, dict[int, np.ndarray]] = {}  # material row -> channel -> binding row
        self.varnames: dict[int, str] = {}  # material row -> the st primvar its textures read
        self.primvars: dict[int, tuple] = {}  # material row -> (primvar name, fallback rgb) its readers read
        self.programs: list[np.ndarray] = []  # the shading programs, in the order of their rows

    def __bool__(self) -> bool:
        return bool(self.bindings)

    @property
    def images(self):
        """The `ImageTable` of the bound images (OpenImageIO is loaded only for a stage with textures)."""
        if self._images is None:
            from .images import ImageTable

            self._images = ImageTable()
        return self._images

    def bind(self, row: int, material_name: str, input_name: str, shader: UsdShade.Shader, output: str):
        """Record that `input_name` of material `row` reads `output` of `shader`; returns the texture's mean value
        (as the input sees it, a tuple of 3) or None when the binding is warned about and skipped, or reads a
        primvar."""
        if shader.GetShaderId() in PRIMVAR_READERS:
            self._bind_primvar(row, material_name, input_name, shader, output)
            return None
        if shader.GetShaderId() in PROGRAM_IDS:
            self._bind_program(row, material_name, input_name, shader, output)
            return None
        if shader.GetShaderId() == BUMP:
            self._bind_bump(row, material_name, input_name, shader)
            return None
        if output not in layout.OUTPUTS:
            self.warn(f"{material_name}: {input_name} reads output {output!r} of {shader.GetPath()}, which "
                      "UsdUVTexture does not have; its own value is used")
            return None
        st = self._st(material_name, shader)
        if st is None:
            return None
        varname, st_map = st
        image = self._image(material_name, shader)
        if image is None:
            return None
        self._read_st(row, material_name, varname)
        wraps = [layout.WRAP_MODES.get(str(_value(shader, name, "useMetadata", self.time))) for name in
                 ("wrapS", "wrapT")]
        if None in wraps:
            self.warn(f"{material_name}: {shader.GetPath()} has an unknown wrap mode; repeat is used")
            wraps = [layout.WRAP_REPEAT if w is None else w for w in wraps]
        scale = np.array(_value(shader, "scale", (1.0, 1.0, 1.0, 1.0), self.time), np.float64)
        bias = np.array(_value(shader, "bias", (0.0, 0.0, 0.0, 0.0), self.time), np.float64)
        channel = layout.INPUT_NAMES.index(input_name)
        binding = layout.binding_row(image, output, scale, bias, wraps[0], wraps[1], st_map)
        self.bindings.setdefault(row, {})[channel] = binding
        mean = self.images.pyramid(image)[-1].reshape(4) * scale + bias
        index = layout.OUTPUTS[output]
        return tuple(float(c) for c in mean[:3]) if index == 0 else (float(mean[index - 1]),) * 3

    def _bind_primvar(self, row: int, material_name: str, input_name: str, reader: UsdShade.Shader, output: str):
        if input_name not in PRIMVAR_INPUTS or output != "result":
            self.warn(f"{material_name}: {input_name} reads {output!r} of {reader.GetPath()} "
                      f"({reader.GetShaderId()}), which is not supported there; its own value is used")
            return
        if not self._read_primvar(row, material_name, reader):
            self.warn(f"{material_name}: {reader.GetPath()} has no varname; {input_name} keeps its own value")
            return
        binding = layout.binding_row(layout.PRIMVAR, "rgb", (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 0.0),
                                     layout.WRAP_REPEAT, layout.WRAP_REPEAT)
        self.bindings.setdefault(row, {})[layout.INPUT_NAMES.index(input_name)] = binding

    def _read_primvar(self, row: int, material_name: str, reader: UsdShade.Shader) -> bool:
        """Record that material `row` reads the reader's primvar (one per material); False when it names none."""
        varname = str(_value(reader, "varname", "", self.time))
        if not varname:
            return False
        fallback = _value(reader, "fallback", PRIMVAR_READERS[reader.GetShaderId()], self.time)
        fallback = tuple(float(c) for c in np.broadcast_to(np.asarray(fallback, np.float64), 3))
        previous = self.primvars.setdefault(row, (varname, fallback))
        if previous != (varname, fallback):
            self.warn(f"{material_name}: its inputs read the primvars {previous[0]!r} and {varname!r} (or with other "
                      f"fallbacks); all of them read {previous[0]!r}")
        return True

    def _bind_program(self, row: int, material_name: str, input_name: str, node: UsdShade.Shader, output: str):
        if input_name not in PRIMVAR_INPUTS:
            self.warn(f"{material_name}: {input_name} is computed by {node.GetPath()} ({node.GetShaderId()}); a "
                      "shading program is not supported there, so its own value is used")
            return
        kind = "color" if input_name == "diffuseColor" else "float"
        builder = ProgramBuilder(self.time, lambda shader, out, b: self._program_leaf(row, material_name, shader,
                                                                                       out, b))
        try:
            program = builder.compile(node, output, kind)
        except ProgramError as err:
            self.warn(f"{material_name}: {input_name}: {err}; its own value is used")
            return
        binding = layout.binding_row(layout.PROGRAM, "rgb", (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 0.0),
                                     layout.WRAP_REPEAT, layout.WRAP_REPEAT)
        self._add_program(row, layout.INPUT_NAMES.index(input_name), binding, program)

    def _bind_bump(self, row: int, material_name: str, input_name: str, bump: UsdShade.Shader):
        if input_name != "normal":
            self.warn(f"{material_name}: {input_name} reads the Bump {bump.GetPath()}, which only a normal can; its "
                      "own value is used")
            return
        settings = {}
        for name, default in (("Strength", 1.0), ("Distance", 1.0)):
            shader_input = bump.GetInput(name)
            if shader_input and shader_input.HasConnectedSource():
                self.warn(f"{material_name}: the {name} of {bump.GetPath()} is connected, which is not supported; "
                          f"its own value is used")
            settings[name] = float(_value(bump, name, default, self.time))
        normal = bump.GetInput("Normal")
        if normal and normal.HasConnectedSource():
            self.warn(f"{material_name}: the Normal of {bump.GetPath()} is connected (a normal map or another "
                      "bump under it), which is not supported; it bends the surface's own normal")
        builder = ProgramBuilder(self.time, lambda shader, out, b: self._program_leaf(row, material_name, shader,
                                                                                       out, b))
        try:
            program = builder.compile_input(bump, "Height", "float", 1.0)
        except ProgramError as err:
            self.warn(f"{material_name}: the Height of {bump.GetPath()}: {err}; rendered without the bump")
            return
        distance = settings["Distance"] * (-1.0 if bool(_value(bump, "invert", False, self.time)) else 1.0)
        binding = layout.binding_row(layout.PROGRAM, "rgb", (max(settings["Strength"], 0.0), distance, 0.0, 0.0),
                                     (0.0, 0.0, 0.0, 0.0), layout.WRAP_REPEAT, layout.WRAP_REPEAT)
        self._add_program(row, layout.NORMAL, binding, program)

    def _add_program(self, row: int, channel: int, binding: np.ndarray, program: np.ndarray) -> None:
        binding[layout.PROGRAM_START] = sum(len(p) for p in self.programs)
        self.programs.append(program)
        self.bindings.setdefault(row, {})[channel] = binding

    def _program_leaf(self, row: int, material_name: str, shader: UsdShade.Shader, output: str,
                      builder: ProgramBuilder):
        """The rows (and the kind of value) of a program's node that is not Troupe's: the mesh's st, its primvar,
        or an image at the st (or vector) the program gives it."""
        shader_id = shader.GetShaderId()
        if shader_id == "UsdPrimvarReader_float2":
            varname = str(_value(shader, "varname", DEFAULT_VARNAME, self.time))
            self._read_st(row, material_name, varname)
            return [_row(TEXCOORD)], "vector"
        if shader_id in PRIMVAR_READERS and output == "result":
            if not self._read_primvar(row, material_name, shader):
                raise ProgramError(f"{shader.GetPath()} has no varname")
            return [_row(PRIMVAR)], "float" if shader_id == "UsdPrimvarReader_float" else "color"
        if shader_id == "UsdUVTexture" and output in layout.OUTPUTS:
            st = shader.GetInput("st")
            if st and st.HasConnectedSource():
                uv = builder.input(shader, "st", "vector", (0.0, 0.0, 0.0))
            else:
                self._read_st(row, material_name, DEFAULT_VARNAME)
                uv = builder.emit(TEXCOORD, builder.register())
            image = self._image(material_name, shader)
            if image is None:
                raise ProgramError(f"{shader.GetPath()} has no image")
            wraps = [layout.WRAP_MODES.get(str(_value(shader, name, "useMetadata", self.time)), layout.WRAP_REPEAT)
                     for name in ("wrapS", "wrapT")]
            lookup = _row(IMAGE)
            lookup[[2, 3, 4, 5, 8]] = uv, image, wraps[0], wraps[1], layout.OUTPUTS[output]
            scale_bias = np.zeros(PROGRAM_WIDTH)
            scale_bias[:4] = _value(shader, "scale", (1.0, 1.0, 1.0, 1.0), self.time)
            scale_bias[4:8] = _value(shader, "bias", (0.0, 0.0, 0.0, 0.0), self.time)
            return [lookup, scale_bias], "color" if output == "rgb" else "float"
        raise ProgramError(f"{shader.GetPath()} ({shader_id!r}, output {output!r}) is not a node a shading program "
                           "can run")

    def _read_st(self, row: int, material_name: str, varname: str) -> None:
        previous = self.varnames.setdefault(row, varname)
        if previous != varname:
            self.warn(f"{material_name}: textures read the primvars {previous!r} and {varname!r}; all of them read "
                      f"{previous!r}")

    def _image(self, material_name: str, shader: UsdShade.Shader) -> int | None:
        asset = _value(shader, "file", None, self.time)
        authored = asset.path if isinstance(asset, Sdf.AssetPath) else ""
        if not authored:
            self.warn(f"{material_name}: {shader.GetPath()} has no file; its input keeps its own value")
            return None
        if "<UDIM>" in authored:
            self.warn(f"{material_name}: {shader.GetPath()} reads a UDIM set ({authored}), which is not supported; "
                      "its input keeps its own value")
            return None
        from .images import ImageError

        colour_space = str(_value(shader, "sourceColorSpace", "auto", self.time))
        if colour_space not in ("auto", "sRGB", "raw"):
            self.warn(f"{material_name}: sourceColorSpace {colour_space!r} of {shader.GetPath()} is not known; auto "
                      "is used")
            colour_space = "auto"
        used_by = f"{material_name}, {shader.GetPath()}"
        try:
            if not asset.resolvedPath:
                raise ImageError(f"{authored} (used by {used_by}): the file does not exist")
            with _local_file(asset.resolvedPath, used_by) as path:
                return self.images.add(path, colour_space, used_by=used_by)
        except ImageError as err:
            if self.missing != "magenta":
                raise
            self.warn(f"{err}; rendered magenta, as Cycles renders an image it cannot read")
            return self.images.add_colour(MISSING_RGBA)

    def _st(self, material_name: str, shader: UsdShade.Shader):
        """(varname, st_map) of the texture's coordinates, or None (warned) when they come from elsewhere."""
        st_map = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        node = _source_shader(shader.GetInput("st"))
        if node is not None and node.GetShaderId() == "UsdTransform2d":
            scale = np.array(_value(node, "scale", (1.0, 1.0), self.time), np.float64)
            angle = math.radians(float(_value(node, "rotation", 0.0, self.time)))
            offset = np.array(_value(node, "translation", (0.0, 0.0), self.time), np.float64)
            c, s = math.cos(angle), math.sin(angle)
            linear = np.array([[c, -s], [s, c]]) @ np.diag(scale)
            st_map = np.concatenate([linear, offset[:, None]], axis=1)
            node = _source_shader(node.GetInput("in"))
        if node is None:
            return DEFAULT_VARNAME, st_map
        if not node.GetShaderId().startswith("UsdPrimvarReader"):
            self.warn(f"{material_name}: the st of {shader.GetPath()} comes from {node.GetPath()} "
                      f"({node.GetShaderId()!r}), which is not supported; its input keeps its own value")
            return None
        return str(_value(node, "varname", DEFAULT_VARNAME, self.time)), st_map


def _source_shader(shader_input) -> UsdShade.Shader | None:
    if not shader_input:
        return None
    for attr in shader_input.GetValueProducingAttributes():
        if UsdShade.Utils.GetType(attr.GetName()) == UsdShade.AttributeType.Output:
            return UsdShade.Shader(attr.GetPrim())
    return None


class _local_file:
    """A resolved asset as a file OpenImageIO can open: the file itself, or a package member copied out."""

    def __init__(self, resolved: str, used_by: str):
        self.resolved, self.used_by = resolved, used_by
        self._folder = None

    def __enter__(self) -> Path:
        if not self.resolved.endswith("]") or "[" not in self.resolved:
            return Path(self.resolved)
        package, _, member = self.resolved[:-1].partition("[")
        archive = Usd.ZipFile.Open(package)
        data = archive.GetFile(member) if archive else None
        if data is None:
            from .images import ImageError

            raise ImageError(f"{self.resolved} (used by {self.used_by}): not found in the package")
        self._folder = tempfile.TemporaryDirectory(prefix="troupe-usdz-")
        path = Path(self._folder.name) / Path(member).name
        path.write_bytes(bytes(data))
        return path

    def __exit__(self, *exc) -> None:
        if self._folder is not None:
            self._folder.cleanup()


def _row(op: int) -> np.ndarray:
    row = np.zeros(PROGRAM_WIDTH)
    row[0] = op
    return row

