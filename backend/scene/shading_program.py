"""Shading programs: a material input computed at each hit by a network of nodes, compiled at load into a flat list
of instructions for the kernel's one interpreter (`render/program.py`), as Cycles compiles its node graphs for its
shader virtual machine.

A program is rows of PROGRAM_WIDTH float64 in the scene's `shading_programs`: an opcode, the register it writes,
the registers it reads (A…F) and its MODE and FLAG; a register holds three floats (a colour, a vector, or a float
in all three). The last row of a program is END, whose A names the register of the result. Constants are CONST rows;
a Color Ramp's stops and an image's scale and bias follow their instruction as rows of their own.

The nodes are Blender's, in its meaning, as shader prims of Troupe's own namespace: id `troupe:<node>` for the
Blender node `ShaderNode<node>` (troupe:Math, troupe:Mix, troupe:MixRGB, troupe:ValToRGB (Color Ramp),
troupe:TexChecker, troupe:TexNoise (3D, fBM), troupe:Invert, troupe:RGBToBW, troupe:Clamp, troupe:MapRange,
troupe:SeparateColor / SeparateRGB / SeparateXYZ, troupe:CombineColor / CombineRGB / CombineXYZ, troupe:Gamma,
troupe:BrightContrast),
their inputs named by the Blender sockets' identifiers (made valid USD names: `From Min` is `From_Min`), their
outputs likewise, and the node's settings as token or bool inputs of the property's name (`operation`,
`blend_type`, `data_type`, `use_clamp`, `clamp_factor`, `clamp_result`, `clamp_type`, `interpolation_type`,
`clamp`; a Color Ramp's `interpolation`, `positions` and `colors`). Besides these a program reads
UsdPrimvarReader_float2 (the mesh's st), UsdPrimvarReader_float / _float3 (its primvar) and UsdUVTexture (an image
at a vector the program computes). Links convert as Blender converts them: a colour into a float is its luminance,
a vector its mean, a float into a colour or vector is that float in all three. An input left unconnected has its
own value, else the node's default in Blender; a texture node's Vector is then (0, 0, 0), where Blender would
read the Generated coordinates (the add-on connects it to the mesh's `troupe:generated` primvar).
"""
from __future__ import annotations

import numpy as np
from pxr import UsdShade

PROGRAM_WIDTH = 10
OP, OUT, A, B, C, D, E, F, MODE, FLAG = range(PROGRAM_WIDTH)
(END, CONST, TEXCOORD, PRIMVAR, MATH, MIX_COLOR, MIX_VALUE, RAMP, CHECKER, INVERT, LUMINANCE, AVERAGE, SEPARATE,
 COMBINE, MAP_RANGE, CLAMP, GAMMA, BRIGHT_CONTRAST, IMAGE, NOISE) = range(20)
REGISTERS = 64  # a network of some twenty nodes, its constants shared
# Blender's names of the modes, in the order of the interpreter's MODE values.
MATH_OPERATIONS = (
    "ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "POWER", "LOGARITHM", "SQRT", "INVERSE_SQRT", "ABSOLUTE",
    "EXPONENT", "MINIMUM", "MAXIMUM", "LESS_THAN", "GREATER_THAN", "SIGN", "COMPARE", "SMOOTH_MIN", "SMOOTH_MAX",
    "ROUND", "FLOOR", "CEIL", "TRUNC", "FRACT", "MODULO", "FLOORED_MODULO", "WRAP", "SNAP", "PINGPONG", "SINE",
    "COSINE", "TANGENT", "ARCSINE", "ARCCOSINE", "ARCTANGENT", "ARCTAN2", "SINH", "COSH", "TANH", "RADIANS",
    "DEGREES")
BLEND_TYPES = ("MIX", "DARKEN", "MULTIPLY", "BURN", "LIGHTEN", "SCREEN", "DODGE", "ADD", "OVERLAY", "SOFT_LIGHT",
               "LINEAR_LIGHT", "DIFFERENCE", "EXCLUSION", "SUBTRACT", "DIVIDE")
RAMP_INTERPOLATIONS = ("LINEAR", "CONSTANT", "EASE")
MAP_RANGE_INTERPOLATIONS = ("LINEAR", "STEPPED", "SMOOTHSTEP", "SMOOTHERSTEP")
# Blender's colour-to-float conversion (and RGB to BW): the scene-linear Rec. 709 luminance.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
PREFIX = "troupe:"
NODES = {"Math", "Mix", "MixRGB", "ValToRGB", "TexChecker", "TexNoise", "Invert", "RGBToBW", "Clamp", "MapRange",
         "SeparateColor", "SeparateRGB", "SeparateXYZ", "CombineColor", "CombineRGB", "CombineXYZ", "Gamma",
         "BrightContrast"}
PROGRAM_IDS = {PREFIX + n for n in NODES}
# Blender's Bump node: UsdPreviewSurface's `normal` connected to its output `Normal` is bent by the gradient of the
# program of its `Height` input (render/bump.py), by its `Strength` and `Distance` (and `invert`).
BUMP = PREFIX + "Bump"
_COMPONENTS = {"Red": 0, "R": 0, "X": 0, "Green": 1, "G": 1, "Y": 1, "Blue": 2, "B": 2, "Z": 2}


class ProgramError(ValueError):
    """A network the interpreter cannot run; the message says which node and why."""


class ProgramBuilder:
    """Compiles the network behind one material input; `leaf(shader, output)` is the caller's reading of the
    nodes that are not Troupe's (st and primvar readers, textures): it returns the rows that compute them (with
    OUT left to fill) and their kind, or raises ProgramError."""

    def __init__(self, time, leaf):
        self.time, self.leaf = time, leaf
        self.rows: list[np.ndarray] = []
        self.registers = 0
        self.done: dict[tuple, tuple[int, str]] = {}
        self.constants: dict[tuple, int] = {}

    def compile(self, shader: UsdShade.Shader, output: str, kind: str) -> np.ndarray:
        """The program of rows that leaves `output` of `shader`, converted to `kind`, as its result."""
        register, produced = self.node(shader, output)
        self.emit(END, A=self.convert(register, produced, kind))
        return np.array(self.rows)

    def compile_input(self, shader: UsdShade.Shader, name: str, kind: str, default) -> np.ndarray:
        """The program whose result is input `name` of `shader` (a Bump's Height)."""
        self.emit(END, A=self.input(shader, name, kind, default))
        return np.array(self.rows)

    # --- registers and rows ---
    def emit(self, op, out=0, mode=0, flag=0, **registers) -> int:
        row = np.zeros(PROGRAM_WIDTH)
        row[OP], row[OUT], row[MODE], row[FLAG] = op, out, mode, flag
        for name, value in registers.items():
            row[{"A": A, "B": B, "C": C, "D": D, "E": E, "F": F}[name]] = value
        self.rows.append(row)
        return out

    def register(self) -> int:
        if self.registers == REGISTERS:
            raise ProgramError(f"more than {REGISTERS} values in one network")
        self.registers += 1
        return self.registers - 1

    def constant(self, value) -> int:
        """A register holding `value`, one per distinct value."""
        x, y, z = (float(c) for c in np.broadcast_to(np.asarray(value, np.float64).ravel()[:3], 3)) \
            if np.size(value) in (1, 3, 4) else (0.0, 0.0, 0.0)
        if (x, y, z) not in self.constants:
            self.constants[(x, y, z)] = self.emit(CONST, self.register(), A=x, B=y, C=z)
        return self.constants[(x, y, z)]

    def convert(self, register: int, produced: str, kind: str) -> int:
        if kind != "float" or produced == "float":
            return register
        return self.emit(LUMINANCE if produced == "color" else AVERAGE, self.register(), A=register)

    # --- inputs ---
    def input(self, shader: UsdShade.Shader, name: str, kind: str, default) -> int:
        """The register of input `name` of a node: its connection, converted to `kind`, or its value."""
        shader_input = shader.GetInput(name)
        if shader_input:
            for attr in shader_input.GetValueProducingAttributes():
                if UsdShade.Utils.GetType(attr.GetName()) == UsdShade.AttributeType.Output:
                    source = UsdShade.Shader(attr.GetPrim())
                    register, produced = self.node(source, UsdShade.Utils.GetBaseNameAndType(attr.GetName())[0])
                    return self.convert(register, produced, kind)
                value = attr.Get(self.time)
                if value is not None:
                    return self.constant(_number(value, kind))
        return self.constant(_number(default, kind))

    def setting(self, shader: UsdShade.Shader, name: str, default):
        shader_input = shader.GetInput(name)
        value = shader_input.Get(self.time) if shader_input else None
        return default if value is None else value

    def choice(self, shader, name: str, names: tuple, default: str) -> int:
        value = str(self.setting(shader, name, default))
        if value not in names:
            raise ProgramError(f"{shader.GetPath()}: {name} {value!r} is not supported")
        return names.index(value)

    # --- nodes ---
    def node(self, shader: UsdShade.Shader, output: str) -> tuple[int, str]:
        key = (shader.GetPath(), output)
        if key not in self.done:
            shader_id = str(shader.GetShaderId() or "")
            if shader_id in PROGRAM_IDS:
                self.done[key] = getattr(self, "_" + shader_id[len(PREFIX):])(shader, output)
            else:
                rows, kind = self.leaf(shader, output, self)
                out = self.register()
                rows[0][OUT] = out
                self.rows.extend(rows)
                self.done[key] = (out, kind)
        return self.done[key]

    def _Math(self, shader, output):
        a, b, c = (self.input(shader, n, "float", d) for n, d in (("Value", 0.5), ("Value_001", 0.5),
                                                                   ("Value_002", 0.0)))
        mode = self.choice(shader, "operation", MATH_OPERATIONS, "ADD")
        clamp = bool(self.setting(shader, "use_clamp", False))
        return self.emit(MATH, self.register(), mode, clamp, A=a, B=b, C=c), "float"

    def _Mix(self, shader, output):
        data_type = str(self.setting(shader, "data_type", "FLOAT"))
        if data_type not in ("FLOAT", "VECTOR", "RGBA"):
            raise ProgramError(f"{shader.GetPath()}: a Mix of {data_type} is not supported")
        if data_type == "VECTOR" and str(self.setting(shader, "factor_mode", "UNIFORM")) != "UNIFORM":
            raise ProgramError(f"{shader.GetPath()}: a Mix with a non-uniform factor is not supported")
        clamp_factor = bool(self.setting(shader, "clamp_factor", True))
        fac = self.input(shader, "Factor_Float", "float", 0.5)
        if data_type == "RGBA":
            a = self.input(shader, "A_Color", "color", (0.5, 0.5, 0.5))
            b = self.input(shader, "B_Color", "color", (0.5, 0.5, 0.5))
            mode = self.choice(shader, "blend_type", BLEND_TYPES, "MIX")
            flags = clamp_factor | (bool(self.setting(shader, "clamp_result", False)) << 1)
            return self.emit(MIX_COLOR, self.register(), mode, flags, A=fac, B=a, C=b), "color"
        suffix, kind = ("Float", "float") if data_type == "FLOAT" else ("Vector", "vector")
        a = self.input(shader, f"A_{suffix}", kind, 0.0)
        b = self.input(shader, f"B_{suffix}", kind, 0.0)
        return self.emit(MIX_VALUE, self.register(), 0, clamp_factor, A=fac, B=a, C=b), kind

    def _MixRGB(self, shader, output):
        fac = self.input(shader, "Fac", "float", 0.5)
        a = self.input(shader, "Color1", "color", (0.5, 0.5, 0.5))
        b = self.input(shader, "Color2", "color", (0.5, 0.5, 0.5))
        mode = self.choice(shader, "blend_type", BLEND_TYPES, "MIX")
        flags = 1 | (bool(self.setting(shader, "use_clamp", False)) << 1)
        return self.emit(MIX_COLOR, self.register(), mode, flags, A=fac, B=a, C=b), "color"

    def _ValToRGB(self, shader, output):
        fac = self.input(shader, "Fac", "float", 0.5)
        mode = self.choice(shader, "interpolation", RAMP_INTERPOLATIONS, "LINEAR")
        positions = np.asarray(self.setting(shader, "positions", [0.0, 1.0]), np.float64)
        colors = np.asarray(self.setting(shader, "colors", [(0, 0, 0, 1), (1, 1, 1, 1)]), np.float64).reshape(-1, 4)
        if len(positions) == 0 or len(positions) != len(colors):
            raise ProgramError(f"{shader.GetPath()}: {len(positions)} positions for {len(colors)} colors")
        order = np.argsort(positions, kind="stable")
        out = self.emit(RAMP, self.register(), mode, output == "Alpha", A=fac, B=len(order))
        for k in order:
            stop = np.zeros(PROGRAM_WIDTH)
            stop[0], stop[1:5] = positions[k], colors[k]
            self.rows.append(stop)
        return out, "float" if output == "Alpha" else "color"

    def _TexChecker(self, shader, output):
        vector = self.input(shader, "Vector", "vector", (0.0, 0.0, 0.0))
        c1 = self.input(shader, "Color1", "color", (0.8, 0.8, 0.8))
        c2 = self.input(shader, "Color2", "color", (0.2, 0.2, 0.2))
        scale = self.input(shader, "Scale", "float", 5.0)
        out = self.emit(CHECKER, self.register(), 0, output == "Fac", A=vector, B=c1, C=c2, D=scale)
        return out, "float" if output == "Fac" else "color"

    def _TexNoise(self, shader, output):
        for name, supported in (("noise_dimensions", "3D"), ("noise_type", "FBM")):
            if str(self.setting(shader, name, supported)) != supported:
                raise ProgramError(f"{shader.GetPath()}: a Noise Texture of {name} "
                                   f"{self.setting(shader, name, '')!r} is not supported (only {supported})")
        registers = [self.input(shader, n, k, d) for n, k, d in (
            ("Vector", "vector", (0.0, 0.0, 0.0)), ("Scale", "float", 5.0), ("Detail", "float", 2.0),
            ("Roughness", "float", 0.5), ("Lacunarity", "float", 2.0), ("Distortion", "float", 0.0))]
        normalize = bool(self.setting(shader, "normalize", True))
        out = self.emit(NOISE, self.register(), output == "Color", normalize, **dict(zip("ABCDEF", registers)))
        return out, "color" if output == "Color" else "float"

    def _Invert(self, shader, output):
        fac = self.input(shader, "Fac", "float", 1.0)
        color = self.input(shader, "Color", "color", (0.0, 0.0, 0.0))
        return self.emit(INVERT, self.register(), A=fac, B=color), "color"

    def _RGBToBW(self, shader, output):
        return self.emit(LUMINANCE, self.register(), A=self.input(shader, "Color", "color", (0.5, 0.5, 0.5))), \
            "float"

    def _Clamp(self, shader, output):
        value, low, high = (self.input(shader, n, "float", d) for n, d in (("Value", 1.0), ("Min", 0.0),
                                                                            ("Max", 1.0)))
        mode = self.choice(shader, "clamp_type", ("MINMAX", "RANGE"), "MINMAX")
        return self.emit(CLAMP, self.register(), mode, A=value, B=low, C=high), "float"

    def _MapRange(self, shader, output):
        if str(self.setting(shader, "data_type", "FLOAT")) != "FLOAT":
            raise ProgramError(f"{shader.GetPath()}: a Map Range of vectors is not supported")
        registers = [self.input(shader, n, "float", d) for n, d in (
            ("Value", 1.0), ("From_Min", 0.0), ("From_Max", 1.0), ("To_Min", 0.0), ("To_Max", 1.0), ("Steps", 4.0))]
        mode = self.choice(shader, "interpolation_type", MAP_RANGE_INTERPOLATIONS, "LINEAR")
        clamp = bool(self.setting(shader, "clamp", True))
        return self.emit(MAP_RANGE, self.register(), mode, clamp, **dict(zip("ABCDEF", registers))), "float"

    def _separate(self, shader, output, name):
        if str(self.setting(shader, "mode", "RGB")) != "RGB":
            raise ProgramError(f"{shader.GetPath()}: a Separate Color in {self.setting(shader, 'mode', '')} mode "
                               "is not supported")
        if output not in _COMPONENTS:
            raise ProgramError(f"{shader.GetPath()}: it has no output {output!r}")
        kind = "vector" if name == "Vector" else "color"
        source = self.input(shader, name, kind, (0.8, 0.8, 0.8) if kind == "color" else (0.0, 0.0, 0.0))
        return self.emit(SEPARATE, self.register(), _COMPONENTS[output], A=source), "float"

    def _SeparateColor(self, shader, output):
        return self._separate(shader, output, "Color")

    def _SeparateRGB(self, shader, output):
        return self._separate(shader, output, "Image")

    def _SeparateXYZ(self, shader, output):
        return self._separate(shader, output, "Vector")

    def _combine(self, shader, names, kind):
        if str(self.setting(shader, "mode", "RGB")) != "RGB":
            raise ProgramError(f"{shader.GetPath()}: a Combine Color in {self.setting(shader, 'mode', '')} mode "
                               "is not supported")
        a, b, c = (self.input(shader, n, "float", 0.0) for n in names)
        return self.emit(COMBINE, self.register(), A=a, B=b, C=c), kind

    def _CombineColor(self, shader, output):
        return self._combine(shader, ("Red", "Green", "Blue"), "color")

    def _CombineRGB(self, shader, output):
        return self._combine(shader, ("R", "G", "B"), "color")

    def _CombineXYZ(self, shader, output):
        return self._combine(shader, ("X", "Y", "Z"), "vector")

    def _Gamma(self, shader, output):
        color = self.input(shader, "Color", "color", (1.0, 1.0, 1.0))
        return self.emit(GAMMA, self.register(), A=color, B=self.input(shader, "Gamma", "float", 1.0)), "color"

    def _BrightContrast(self, shader, output):
        color = self.input(shader, "Color", "color", (1.0, 1.0, 1.0))
        bright = self.input(shader, "Bright", "float", 0.0)
        contrast = self.input(shader, "Contrast", "float", 0.0)
        return self.emit(BRIGHT_CONTRAST, self.register(), A=color, B=bright, C=contrast), "color"


def _number(value, kind: str):
    """A USD value as a program constant of `kind`: a float in all three, or a colour or vector."""
    array = np.asarray(value, np.float64).ravel()
    if kind == "float":
        if len(array) >= 3:
            return float(np.dot(LUMINANCE_WEIGHTS, array[:3]))
        return float(array[0]) if len(array) else 0.0
    return tuple(np.broadcast_to(array[:3], 3)) if len(array) in (1, 3, 4) else (0.0, 0.0, 0.0)
