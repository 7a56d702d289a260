"""Shading programs (scene/shading_program.py, render/program.py): USD networks of Troupe's node namespace compiled
at load and run by the kernel's interpreter, checked node by node against Blender's definitions written out here
in numpy, over a grid of texture coordinates (s, t) that includes the awkward values (0, exact integers, a
division by zero). A render shows the program in the tracer: a Checker on a quad under a white dome."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit
from pxr import Gf, Sdf, UsdLux, UsdShade

from test_environment_render import render
from test_primvar_readers import LAMBERTIAN, facing_camera
from test_textures_render import add_plane, bind
from test_usd_loader import load, new_stage, preview_material
from troupe.backend.render import program, shading
from troupe.backend.scene import shading_program as sp
from troupe.backend.scene import texture_bindings as layout

GRID = np.array([(s, t) for s in np.linspace(0.0, 1.0, 9) for t in np.linspace(0.0, 1.0, 9)])  # 0.5 is on it
TYPES = {"float": Sdf.ValueTypeNames.Float, "color": Sdf.ValueTypeNames.Color3f,
         "vector": Sdf.ValueTypeNames.Vector3f}


@njit
def _evaluate(textures, start, st):
    out = np.empty((len(st), 3))
    for k in range(len(st)):
        out[k, 0], out[k, 1], out[k, 2] = program.run(textures, start, 0, 0.0, 0.0, st[k, 0], st[k, 1], 0.0)
    return out


class Network:
    """A material whose diffuseColor (or another input) a network computes, built node by node."""

    def __init__(self, tmp_path):
        self.stage = new_stage(tmp_path)
        add_plane(self.stage, "/W/Quad")
        self.material = preview_material(self.stage, "/W/Looks/M", **LAMBERTIAN)
        bind(self.stage, "/W/Quad", self.material)
        self.count = 0
        reader = UsdShade.Shader.Define(self.stage, "/W/Looks/M/st")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        self.st = (reader, "result")
        self.s = self.node("SeparateXYZ", {"Vector": ("vector", self.st)}, {"X": "float"}, "X")
        self.t = self.node("SeparateXYZ", {"Vector": ("vector", self.st)}, {"Y": "float"}, "Y")

    def node(self, name, inputs, outputs, use=None, **settings):
        """A troupe:<name> node; `inputs` maps a name to (kind, value or (shader, output)); returns (shader,
        output `use`, else the first)."""
        self.count += 1
        shader = UsdShade.Shader.Define(self.stage, f"/W/Looks/M/N{self.count}")
        shader.CreateIdAttr("troupe:" + name)
        for input_name, (kind, value) in inputs.items():
            usd_input = shader.CreateInput(input_name, TYPES[kind])
            if isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], UsdShade.Shader):
                usd_input.ConnectToSource(value[0].ConnectableAPI(), value[1])
            else:
                usd_input.Set(value)
        for key, value in settings.items():
            value_type = Sdf.ValueTypeNames.Bool if isinstance(value, bool) else Sdf.ValueTypeNames.Token
            if isinstance(value, list):
                value_type = Sdf.ValueTypeNames.FloatArray if np.ndim(value) == 1 else Sdf.ValueTypeNames.Float4Array
                value = value if np.ndim(value) == 1 else [Gf.Vec4f(*c) for c in value]
            shader.CreateInput(key, value_type).Set(value)
        for output, kind in outputs.items():
            shader.CreateOutput(output, TYPES[kind])
        return shader, use or next(iter(outputs))

    def affine(self, source, scale, offset):
        """scale · source + offset, by a Math node."""
        return self.node("Math", {"Value": ("float", source), "Value_001": ("float", scale),
                                  "Value_002": ("float", offset)}, {"Value": "float"}, operation="MULTIPLY_ADD")

    def evaluate(self, source, input_name="diffuseColor"):
        """The network's `source` as `input_name` reads it, at every st of GRID: (N, 3)."""
        surface = UsdShade.Shader(self.stage.GetPrimAtPath("/W/Looks/M/Surface"))
        kind = Sdf.ValueTypeNames.Color3f if input_name == "diffuseColor" else Sdf.ValueTypeNames.Float
        surface.CreateInput(input_name, kind).ConnectToSource(source[0].ConnectableAPI(), source[1])
        scene = load(self.stage)
        self.warnings = scene.warnings
        if scene.material_textures is None:
            return None
        row = scene.material_names.index("/W/Looks/M")
        binding = scene.material_textures[row, layout.INPUT_NAMES.index(input_name)]
        if binding[layout.IMAGE] != layout.PROGRAM:
            return None
        textures = shading.kernel_textures(scene, scene.triangles, len(scene.material_names))
        return _evaluate(textures, np.int64(binding[layout.PROGRAM_START]), GRID)


S, T = GRID[:, 0], GRID[:, 1]
# a in [-2, 2], b too (0 at t = 0.5), c 0.3 as USD holds it (a float32), on which WRAP and COMPARE turn
A, B, C = 4 * S - 2, 4 * T - 2, np.full(len(GRID), float(np.float32(0.3)))


def _safe(f):
    def g(a, b, c):
        with np.errstate(all="ignore"):
            return f(a, b, c)
    return g


# Blender's Math node, from its manual (the "safe" operations give 0 where the function is undefined).
MATH = {
    "ADD": lambda a, b, c: a + b, "SUBTRACT": lambda a, b, c: a - b, "MULTIPLY": lambda a, b, c: a * b,
    "DIVIDE": _safe(lambda a, b, c: np.where(b != 0, a / np.where(b != 0, b, 1), 0)),
    "MULTIPLY_ADD": lambda a, b, c: a * b + c,
    "POWER": _safe(lambda a, b, c: np.where((a < 0) & (b != np.floor(b)) | (a == 0) & (b < 0), 0,
                                            np.abs(a) ** b * np.where((a < 0) & (np.floor(b) % 2 == 1), -1, 1))),
    "LOGARITHM": _safe(lambda a, b, c: np.where((a > 0) & (b > 0) & (b != 1), np.log(np.abs(a)) /
                                                np.log(np.where((b > 0) & (b != 1), b, 2)), 0)),
    "SQRT": _safe(lambda a, b, c: np.where(a > 0, np.sqrt(np.abs(a)), 0)),
    "INVERSE_SQRT": _safe(lambda a, b, c: np.where(a > 0, 1 / np.sqrt(np.abs(a) + (a == 0)), 0)),
    "ABSOLUTE": lambda a, b, c: np.abs(a), "EXPONENT": lambda a, b, c: np.exp(a),
    "MINIMUM": lambda a, b, c: np.minimum(a, b), "MAXIMUM": lambda a, b, c: np.maximum(a, b),
    "LESS_THAN": lambda a, b, c: (a < b) * 1.0, "GREATER_THAN": lambda a, b, c: (a > b) * 1.0,
    "SIGN": lambda a, b, c: np.sign(a), "COMPARE": lambda a, b, c: (np.abs(a - b) <= np.maximum(c, 1e-5)) * 1.0,
    "SMOOTH_MIN": lambda a, b, c: np.minimum(a, b) - np.maximum(c - np.abs(a - b), 0) ** 3 / c ** 2 / 6,
    "SMOOTH_MAX": lambda a, b, c: np.maximum(a, b) + np.maximum(c - np.abs(a - b), 0) ** 3 / c ** 2 / 6,
    "ROUND": lambda a, b, c: np.floor(a + 0.5), "FLOOR": lambda a, b, c: np.floor(a),
    "CEIL": lambda a, b, c: np.ceil(a), "TRUNC": lambda a, b, c: np.trunc(a),
    "FRACT": lambda a, b, c: a - np.floor(a),
    "MODULO": _safe(lambda a, b, c: np.where(b != 0, np.fmod(a, np.where(b != 0, b, 1)), 0)),
    "FLOORED_MODULO": _safe(lambda a, b, c: np.where(b != 0, a - np.floor(a / np.where(b != 0, b, 1)) * b, 0)),
    "WRAP": _safe(lambda a, b, c: np.where(b != c, a - (b - c) * np.floor((a - c) / np.where(b != c, b - c, 1)), c)),
    "SNAP": _safe(lambda a, b, c: np.where(b != 0, np.floor(a / np.where(b != 0, b, 1)), 0) * b),
    "PINGPONG": _safe(lambda a, b, c: np.where(b != 0, np.abs(np.mod((a - b) / np.where(b != 0, 2 * b, 1), 1) * 2 * b
                                                               - b), 0)),
    "SINE": lambda a, b, c: np.sin(a), "COSINE": lambda a, b, c: np.cos(a), "TANGENT": lambda a, b, c: np.tan(a),
    "ARCSINE": lambda a, b, c: np.arcsin(np.clip(a, -1, 1)), "ARCCOSINE": lambda a, b, c: np.arccos(np.clip(a, -1, 1)),
    "ARCTANGENT": lambda a, b, c: np.arctan(a), "ARCTAN2": lambda a, b, c: np.arctan2(a, b),
    "SINH": lambda a, b, c: np.sinh(a), "COSH": lambda a, b, c: np.cosh(a), "TANH": lambda a, b, c: np.tanh(a),
    "RADIANS": lambda a, b, c: np.radians(a), "DEGREES": lambda a, b, c: np.degrees(a),
}


def test_every_math_operation_is_blenders(tmp_path):
    assert set(MATH) == set(sp.MATH_OPERATIONS)
    for operation, reference in MATH.items():
        network = Network(tmp_path / operation)
        a, b = network.affine(network.s, 4.0, -2.0), network.affine(network.t, 4.0, -2.0)
        math_node = network.node("Math", {"Value": ("float", a), "Value_001": ("float", b),
                                          "Value_002": ("float", 0.3)}, {"Value": "float"}, operation=operation)
        got = network.evaluate(math_node)
        expected = reference(A, B, C)
        assert np.allclose(got[:, 0], expected, rtol=1e-6, atol=1e-9), operation
        assert np.array_equal(got[:, 0], got[:, 2])  # a float in all three channels
    clamped = Network(tmp_path / "clamped")
    node = clamped.node("Math", {"Value": ("float", clamped.s), "Value_001": ("float", 3.0)}, {"Value": "float"},
                        operation="MULTIPLY", use_clamp=True)
    assert np.allclose(clamped.evaluate(node)[:, 0], np.clip(3 * S, 0, 1))


def _colours(network):
    a = network.node("CombineColor", {"Red": ("float", network.s), "Green": ("float", network.t),
                                      "Blue": ("float", 0.3)}, {"Color": "color"})
    b = network.node("CombineColor", {"Red": ("float", network.t), "Green": ("float", 0.6),
                                      "Blue": ("float", network.s)}, {"Color": "color"})
    return a, b


def _blend(mode, t, a, b):
    """Blender's Mix node blend modes (its manual's formulas), per channel."""
    keep = 1 - t
    with np.errstate(all="ignore"):
        table = {
            "MIX": keep * a + t * b, "DARKEN": keep * a + t * np.minimum(a, b), "MULTIPLY": a * (keep + t * b),
            "BURN": np.where(keep + t * b <= 0, 0, np.clip(1 - (1 - a) / np.where(keep + t * b > 0, keep + t * b, 1),
                                                           0, 1)),
            "LIGHTEN": keep * a + t * np.maximum(a, b), "SCREEN": 1 - (keep + t * (1 - b)) * (1 - a),
            "DODGE": np.where(a == 0, a, np.where(1 - t * b <= 0, 1, np.minimum(a / np.where(1 - t * b > 0,
                                                                                          1 - t * b, 1), 1))),
            "ADD": a + t * b,
            "OVERLAY": np.where(a < 0.5, a * (keep + 2 * t * b), 1 - (keep + 2 * t * (1 - b)) * (1 - a)),
            "SOFT_LIGHT": a * keep + t * ((1 - a) * b * a + a * (1 - (1 - b) * (1 - a))),
            "LINEAR_LIGHT": a + t * (2 * b - 1), "DIFFERENCE": keep * a + t * np.abs(a - b),
            "EXCLUSION": np.maximum(keep * a + t * (a + b - 2 * a * b), 0), "SUBTRACT": a - t * b,
            "DIVIDE": np.where(b != 0, keep * a + t * a / np.where(b != 0, b, 1), a),
        }
    return table[mode]


@pytest.mark.parametrize("clamp_result", [False, True])
def test_every_blend_mode_of_the_mix_node_is_blenders(tmp_path, clamp_result):
    colour_a = np.stack([S, T, np.full_like(S, 0.3)], axis=1)
    colour_b = np.stack([T, np.full_like(S, 0.6), S], axis=1)
    for mode in sp.BLEND_TYPES:
        network = Network(tmp_path / f"{mode}{clamp_result}")
        a, b = _colours(network)
        fac = network.affine(network.s, 1.5, -0.2)  # -0.2 … 1.3: clamped to [0, 1] by clamp_factor
        mix = network.node("Mix", {"Factor_Float": ("float", fac), "A_Color": ("color", a), "B_Color": ("color", b)},
                           {"Result_Color": "color"}, data_type="RGBA", blend_type=mode, clamp_factor=True,
                           clamp_result=clamp_result)
        expected = _blend(mode, np.clip(1.5 * S - 0.2, 0, 1)[:, None], colour_a, colour_b)
        expected = np.clip(expected, 0, 1) if clamp_result else expected
        assert np.allclose(network.evaluate(mix), expected, atol=1e-9), mode


def test_a_float_mix_and_the_legacy_mix_rgb(tmp_path):
    network = Network(tmp_path)
    mix = network.node("Mix", {"Factor_Float": ("float", network.t), "A_Float": ("float", network.s),
                               "B_Float": ("float", 0.9)}, {"Result_Float": "float"}, data_type="FLOAT")
    assert np.allclose(network.evaluate(mix)[:, 0], S + T * (0.9 - S))
    legacy = Network(tmp_path / "legacy")
    a, b = _colours(legacy)
    mix = legacy.node("MixRGB", {"Fac": ("float", 0.4), "Color1": ("color", a), "Color2": ("color", b)},
                      {"Color": "color"}, blend_type="SCREEN")
    expected = _blend("SCREEN", 0.4, np.stack([S, T, 0.3 + 0 * S], 1), np.stack([T, 0.6 + 0 * S, S], 1))
    assert np.allclose(legacy.evaluate(mix), expected)


@pytest.mark.parametrize("interpolation", sp.RAMP_INTERPOLATIONS)
def test_a_color_ramp_interpolates_its_stops_as_blender_does(tmp_path, interpolation):
    positions = [0.75, 0.25, 0.5]  # authored out of order, as Blender's list may be after a stop is moved
    colours = [(0.9, 0.8, 0.1, 0.2), (0.1, 0.2, 0.9, 1.0), (0.7, 0.1, 0.1, 0.6)]
    network = Network(tmp_path)
    ramp = network.node("ValToRGB", {"Fac": ("float", network.s)}, {"Color": "color", "Alpha": "float"},
                        interpolation=interpolation, positions=positions, colors=colours)
    order = np.argsort(positions)
    x, y = np.array(positions)[order], np.array(colours)[order]
    fraction = np.clip((S[:, None] - x[None, :-1]) / np.diff(x)[None], 0, 1)  # within each gap
    k = np.clip(np.searchsorted(x, S, side="left") - 1, 0, len(x) - 2)
    f = fraction[np.arange(len(S)), k]
    f = {"LINEAR": f, "CONSTANT": np.where(S >= x[-1], 1.0, 0.0), "EASE": f * f * (3 - 2 * f)}[interpolation]
    expected = y[k] + f[:, None] * (y[k + 1] - y[k])
    assert np.allclose(network.evaluate(ramp), expected[:, :3], atol=1e-9)
    alpha = Network(tmp_path / "alpha")
    ramp = alpha.node("ValToRGB", {"Fac": ("float", alpha.s)}, {"Color": "color", "Alpha": "float"}, "Alpha",
                      interpolation=interpolation, positions=positions, colors=colours)
    assert np.allclose(alpha.evaluate(ramp, "roughness")[:, 0], expected[:, 3], atol=1e-9)


@pytest.mark.parametrize("mode", sp.MAP_RANGE_INTERPOLATIONS)
def test_map_range_is_blenders(tmp_path, mode):
    network = Network(tmp_path)
    value = network.affine(network.s, 1.6, -0.3)  # -0.3 … 1.3, past both ends of [0, 1]
    node = network.node("MapRange", {"Value": ("float", value), "From_Min": ("float", 0.0),
                                     "From_Max": ("float", 1.0), "To_Min": ("float", 0.8), "To_Max": ("float", 0.2),
                                     "Steps": ("float", 3.0)}, {"Result": "float"}, interpolation_type=mode,
                        clamp=True)
    v = 1.6 * S - 0.3
    clipped = np.clip(v, 0, 1)
    factor = {"LINEAR": v, "STEPPED": np.floor(v * 4) / 3,
              "SMOOTHSTEP": np.where(v < 0, 0, np.where(v >= 1, 1, v * v * (3 - 2 * v))),
              "SMOOTHERSTEP": clipped ** 3 * (clipped * (6 * clipped - 15) + 10)}
    result = 0.8 + factor[mode] * (0.2 - 0.8)
    if mode in ("LINEAR", "STEPPED"):
        result = np.clip(result, 0.2, 0.8)
    assert np.allclose(network.evaluate(node)[:, 0], result, atol=1e-9)


def test_the_small_colour_nodes_are_blenders(tmp_path):
    colour = np.stack([S, T, np.full_like(S, 0.3)], axis=1)
    cases = {
        "Invert": ({"Fac": ("float", 0.75)}, lambda c: c + 0.75 * (1 - 2 * c)),
        "Gamma": ({"Gamma": ("float", 2.2)}, lambda c: np.where(c > 0, np.abs(c) ** 2.2, c)),
        "BrightContrast": ({"Bright": ("float", 0.1), "Contrast": ("float", 0.5)},
                           lambda c: np.maximum(1.5 * c + 0.1 - 0.25, 0)),
    }
    for name, (inputs, reference) in cases.items():
        network = Network(tmp_path / name)
        a, _ = _colours(network)
        node = network.node(name, {"Color": ("color", a), **inputs}, {"Color": "color"})
        assert np.allclose(network.evaluate(node), reference(colour)), name
    network = Network(tmp_path / "bw")
    a, _ = _colours(network)
    grey = network.node("RGBToBW", {"Color": ("color", a)}, {"Val": "float"})
    assert np.allclose(network.evaluate(grey)[:, 1], colour @ sp.LUMINANCE_WEIGHTS)
    # A colour into a float input is its luminance; a vector its mean.
    network = Network(tmp_path / "into-float")
    a, _ = _colours(network)
    assert np.allclose(network.evaluate(a, "roughness")[:, 0], colour @ sp.LUMINANCE_WEIGHTS)
    network = Network(tmp_path / "vector-into-float")
    vector = network.node("CombineXYZ", {"X": ("float", network.s), "Y": ("float", network.t),
                                         "Z": ("float", 0.5)}, {"Vector": "vector"})
    assert np.allclose(network.evaluate(vector, "roughness")[:, 0], (S + T + 0.5) / 3)
    for clamp_type, low, high in (("MINMAX", 0.6, 0.3), ("RANGE", 0.6, 0.3)):
        network = Network(tmp_path / clamp_type)
        node = network.node("Clamp", {"Value": ("float", network.s), "Min": ("float", low), "Max": ("float", high)},
                            {"Result": "float"}, clamp_type=clamp_type)
        expected = np.minimum(np.maximum(S, low), high) if clamp_type == "MINMAX" else np.clip(S, high, low)
        assert np.allclose(network.evaluate(node)[:, 0], expected), clamp_type


def test_the_checker_is_blenders(tmp_path):
    network = Network(tmp_path)
    a, b = _colours(network)
    lifted = network.node("CombineXYZ", {"X": ("float", network.s), "Y": ("float", network.t),
                                         "Z": ("float", 0.5)}, {"Vector": "vector"})
    checker = network.node("TexChecker", {"Vector": ("vector", lifted), "Color1": ("color", a),
                                          "Color2": ("color", b), "Scale": ("float", 3.0)},
                           {"Color": "color", "Fac": "float"}, "Fac")
    cell = lambda x: np.abs(np.floor((x * 3.0 + 1e-6) * 0.999999)).astype(int) % 2  # noqa: E731
    expected = ((cell(S) == cell(T)) == (cell(np.full_like(S, 0.5)) == 1)) * 1.0
    assert np.array_equal(network.evaluate(checker, "roughness")[:, 0], expected)
    assert 0 < expected.mean() < 1


def test_what_a_program_cannot_run_is_warned_about_and_the_input_keeps_its_value(tmp_path):
    network = Network(tmp_path)
    node = network.node("Math", {"Value": ("float", network.s)}, {"Value": "float"}, operation="NOT_AN_OPERATION")
    assert network.evaluate(node, "roughness") is None
    assert any("operation 'NOT_AN_OPERATION' is not supported" in w for w in network.warnings), network.warnings
    network = Network(tmp_path / "hsv")
    node = network.node("SeparateColor", {"Color": ("color", (0.2, 0.4, 0.6))}, {"Red": "float"}, mode="HSV")
    assert network.evaluate(node, "roughness") is None
    assert any("HSV mode is not supported" in w for w in network.warnings), network.warnings
    network = Network(tmp_path / "long")
    chain = network.s
    for _ in range(sp.REGISTERS):
        chain = network.affine(chain, 1.0, 0.0)
    assert network.evaluate(chain, "roughness") is None
    assert any(f"more than {sp.REGISTERS} values" in w for w in network.warnings), network.warnings


def test_a_checker_program_renders_on_a_quad(tmp_path):
    stage = new_stage(tmp_path)
    facing_camera(stage)
    add_plane(stage, "/W/Quad")
    network = Network.__new__(Network)
    network.stage, network.count = stage, 0
    material = preview_material(stage, "/W/Looks/M", **LAMBERTIAN)
    reader = UsdShade.Shader.Define(stage, "/W/Looks/M/st")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    checker = network.node("TexChecker", {"Vector": ("vector", (reader, "result")),
                                          "Color1": ("color", (0.9, 0.1, 0.1)), "Color2": ("color", (0.1, 0.1, 0.9)),
                                          "Scale": ("float", 4.0)}, {"Color": "color"})
    UsdShade.Shader(stage.GetPrimAtPath("/W/Looks/M/Surface")).CreateInput(
        "diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(checker[0].ConnectableAPI(), "Color")
    bind(stage, "/W/Quad", material)
    image = render(load(stage), 16, 16, spp=64, max_depth=2)
    # 4 cells of 4 pixels each way; st's z is 0, so Color1 where the cells' parities differ, and image row 0 is t = 1
    # (the row parity flipped): where the image's rows and columns have the same parity.
    cells = (np.arange(16) // 4) % 2
    red = cells[:, None] == cells[None, :]
    assert np.allclose(image[red].mean(axis=0), (0.9, 0.1, 0.1), atol=0.01)
    assert np.allclose(image[~red].mean(axis=0), (0.1, 0.1, 0.9), atol=0.01)
    assert np.abs(image[red] - (0.9, 0.1, 0.1)).max() < 0.06 and math.isclose(red.mean(), 0.5)


@pytest.mark.parametrize("distance", [2.0, -2.0, 0.0])
def test_a_bump_tilts_the_normal_by_its_heights_gradient(tmp_path, distance):
    """A Bump of the height s on the quad (s = (x + 1) / 2: a gradient of 1/2 along x) at distance d tilts the normal
    to (−d/2, 0, 1), normalised; lit from straight above by a distant light, the quad shows cos of that tilt."""
    def quad(name, bumped):
        network = Network(tmp_path / name)
        UsdLux.DistantLight.Define(network.stage, "/W/Sun").CreateIntensityAttr(3.0)
        facing_camera(network.stage)
        network.stage.RemovePrim("/W/Env")
        if bumped:
            bump = network.node("Bump", {"Height": ("float", network.s), "Strength": ("float", 1.0),
                                         "Distance": ("float", distance)}, {"Normal": "vector"})
            surface = UsdShade.Shader(network.stage.GetPrimAtPath("/W/Looks/M/Surface"))
            surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(bump[0].ConnectableAPI(),
                                                                                      "Normal")
        return render(load(network.stage), 8, 8, spp=16, max_depth=2)

    ratio = quad("bumped", True).mean() / quad("flat", False).mean()
    assert ratio == pytest.approx(1.0 / math.sqrt(1.0 + (distance / 2.0) ** 2), rel=0.01)
