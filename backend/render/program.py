"""The interpreter of shading programs (`scene/shading_program.py` lays them out): one compiled function for every
material's program, run at a hit for each input a program computes.

The nodes follow Blender's definitions (its manual, and Cycles' behaviour where the manual is silent): the Math
node's "safe" operations give 0 where the function is undefined (a division by 0, the logarithm or root of a
negative number, a negative number to a non-integer power); a Mix's blend modes are Blender's per channel; the
Checker's cells are the parity of the floors of the scaled coordinates, each nudged by 1e-6 (Cycles' guard against
coordinates that fall on a cell's edge); a Color Ramp is clamped to its first and last stops.

Registers live in rows 1… of the kernel's scratch row (`KernelTextures.row`), three floats each, and the programs
in its rows from PROGRAMS on.
"""
from __future__ import annotations

import math

import numpy as np

from ..scene.shading_program import (A, AVERAGE, B, BLEND_TYPES, BRIGHT_CONTRAST, C, CHECKER, CLAMP, COMBINE,
                                     CONST, D, E, END, F, FLAG, GAMMA, IMAGE, INVERT, LUMINANCE, LUMINANCE_WEIGHTS,
                                     MAP_RANGE, MAP_RANGE_INTERPOLATIONS, MATH, MATH_OPERATIONS, MIX_COLOR,
                                     MIX_VALUE, MODE, NOISE, OP, OUT, PRIMVAR, RAMP, RAMP_INTERPOLATIONS, REGISTERS,
                                     SEPARATE, TEXCOORD)
from . import noise, texture
from .corners import corner_value1
from .jit import leaf

PROGRAMS = 1 + REGISTERS  # shading.PROGRAMS: the row of KernelTextures.row where the programs start

(_ADD, _SUBTRACT, _MULTIPLY, _DIVIDE, _MULTIPLY_ADD, _POWER, _LOGARITHM, _SQRT, _INVERSE_SQRT, _ABSOLUTE, _EXPONENT,
 _MINIMUM, _MAXIMUM, _LESS_THAN, _GREATER_THAN, _SIGN, _COMPARE, _SMOOTH_MIN, _SMOOTH_MAX, _ROUND, _FLOOR, _CEIL,
 _TRUNC, _FRACT, _MODULO, _FLOORED_MODULO, _WRAP, _SNAP, _PINGPONG, _SINE, _COSINE, _TANGENT, _ARCSINE, _ARCCOSINE,
 _ARCTANGENT, _ARCTAN2, _SINH, _COSH, _TANH, _RADIANS, _DEGREES) = range(len(MATH_OPERATIONS))
(_MIX, _DARKEN, _MULTIPLY_BLEND, _BURN, _LIGHTEN, _SCREEN, _DODGE, _ADD_BLEND, _OVERLAY, _SOFT_LIGHT, _LINEAR_LIGHT,
 _DIFFERENCE, _EXCLUSION, _SUBTRACT_BLEND, _DIVIDE_BLEND) = range(len(BLEND_TYPES))
_RAMP_LINEAR, _RAMP_CONSTANT, _RAMP_EASE = range(len(RAMP_INTERPOLATIONS))
_MAP_LINEAR, _MAP_STEPPED, _MAP_SMOOTHSTEP, _MAP_SMOOTHERSTEP = range(len(MAP_RANGE_INTERPOLATIONS))
_LR, _LG, _LB = LUMINANCE_WEIGHTS


@leaf
def _divide(a, b):
    return a / b if b != 0.0 else 0.0


@leaf
def _smooth_min(a, b, c):
    if c != 0.0:
        h = max(c - abs(a - b), 0.0) / c
        return min(a, b) - h * h * h * c * (1.0 / 6.0)
    return min(a, b)


@leaf(inline=False)
def math1(mode, a, b, c):
    """Blender's Math node, operation `mode` (MATH_OPERATIONS) of a, b (and c)."""
    if mode == _ADD:
        return a + b
    if mode == _SUBTRACT:
        return a - b
    if mode == _MULTIPLY:
        return a * b
    if mode == _DIVIDE:
        return _divide(a, b)
    if mode == _MULTIPLY_ADD:
        return a * b + c
    if mode == _POWER:
        if a < 0.0 and b != np.floor(b):
            return 0.0
        if a == 0.0 and b < 0.0:
            return 0.0
        return a ** b
    if mode == _LOGARITHM:
        return math.log(a) / math.log(b) if a > 0.0 and b > 0.0 and b != 1.0 else 0.0
    if mode == _SQRT:
        return math.sqrt(a) if a > 0.0 else 0.0
    if mode == _INVERSE_SQRT:
        return 1.0 / math.sqrt(a) if a > 0.0 else 0.0
    if mode == _ABSOLUTE:
        return abs(a)
    if mode == _EXPONENT:
        return math.exp(a)
    if mode == _MINIMUM:
        return min(a, b)
    if mode == _MAXIMUM:
        return max(a, b)
    if mode == _LESS_THAN:
        return 1.0 if a < b else 0.0
    if mode == _GREATER_THAN:
        return 1.0 if a > b else 0.0
    if mode == _SIGN:
        return 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)
    if mode == _COMPARE:
        return 1.0 if abs(a - b) <= max(c, 1e-5) else 0.0
    if mode == _SMOOTH_MIN:
        return _smooth_min(a, b, c)
    if mode == _SMOOTH_MAX:
        return -_smooth_min(-a, -b, c)
    if mode == _ROUND:
        return np.floor(a + 0.5)
    if mode == _FLOOR:
        return np.floor(a)
    if mode == _CEIL:
        return np.ceil(a)
    if mode == _TRUNC:
        return np.floor(a) if a >= 0.0 else np.ceil(a)
    if mode == _FRACT:
        return a - np.floor(a)
    if mode == _MODULO:
        return np.fmod(a, b) if b != 0.0 else 0.0
    if mode == _FLOORED_MODULO:
        return a - np.floor(a / b) * b if b != 0.0 else 0.0
    if mode == _WRAP:  # wrap a into [c, b)
        extent = b - c
        return a - extent * np.floor((a - c) / extent) if extent != 0.0 else c
    if mode == _SNAP:
        return np.floor(_divide(a, b)) * b
    if mode == _PINGPONG:
        if b == 0.0:
            return 0.0
        x = (a - b) / (2.0 * b)
        return abs((x - np.floor(x)) * 2.0 * b - b)
    if mode == _SINE:
        return math.sin(a)
    if mode == _COSINE:
        return math.cos(a)
    if mode == _TANGENT:
        return math.tan(a)
    if mode == _ARCSINE:
        return math.asin(min(max(a, -1.0), 1.0))
    if mode == _ARCCOSINE:
        return math.acos(min(max(a, -1.0), 1.0))
    if mode == _ARCTANGENT:
        return math.atan(a)
    if mode == _ARCTAN2:
        return math.atan2(a, b)
    if mode == _SINH:
        return math.sinh(a)
    if mode == _COSH:
        return math.cosh(a)
    if mode == _TANH:
        return math.tanh(a)
    if mode == _RADIANS:
        return a * (np.pi / 180.0)
    return a * (180.0 / np.pi)


@leaf(inline=False)
def blend1(mode, t, a, b):
    """One channel of Blender's Mix (colour) node: blend mode `mode` (BLEND_TYPES) of a and b by t."""
    keep = 1.0 - t
    if mode == _MIX:
        return keep * a + t * b
    if mode == _DARKEN:
        return keep * a + t * min(a, b)
    if mode == _MULTIPLY_BLEND:
        return a * (keep + t * b)
    if mode == _BURN:
        x = keep + t * b
        if x <= 0.0:
            return 0.0
        return min(max(1.0 - (1.0 - a) / x, 0.0), 1.0)
    if mode == _LIGHTEN:
        return keep * a + t * max(a, b)
    if mode == _SCREEN:
        return 1.0 - (keep + t * (1.0 - b)) * (1.0 - a)
    if mode == _DODGE:
        if a == 0.0:
            return a
        x = 1.0 - t * b
        return 1.0 if x <= 0.0 else min(a / x, 1.0)
    if mode == _ADD_BLEND:
        return a + t * b
    if mode == _OVERLAY:
        if a < 0.5:
            return a * (keep + 2.0 * t * b)
        return 1.0 - (keep + 2.0 * t * (1.0 - b)) * (1.0 - a)
    if mode == _SOFT_LIGHT:
        screen = 1.0 - (1.0 - b) * (1.0 - a)
        return a * keep + t * ((1.0 - a) * b * a + a * screen)
    if mode == _LINEAR_LIGHT:
        return a + t * (2.0 * b - 1.0)
    if mode == _DIFFERENCE:
        return keep * a + t * abs(a - b)
    if mode == _EXCLUSION:
        return max(keep * a + t * (a + b - 2.0 * a * b), 0.0)
    if mode == _SUBTRACT_BLEND:
        return a - t * b
    return keep * a + t * a / b if b != 0.0 else a


@leaf
def _smoothstep(low, high, x):
    if x < low:
        return 0.0
    if x >= high:
        return 1.0
    t = (x - low) / (high - low)
    return t * t * (3.0 - 2.0 * t)


@leaf
def _smootherstep(low, high, x):
    t = min(max((x - low) / (high - low), 0.0), 1.0)
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@leaf(inline=False)
def map_range1(mode, clamp, value, from_min, from_max, to_min, to_max, steps):
    """Blender's Map Range node on a float."""
    factor = (value - from_min) / (from_max - from_min) if from_max != from_min else 0.0
    if mode == _MAP_STEPPED:
        factor = np.floor(factor * (steps + 1.0)) / steps if steps > 0.0 else 0.0
    elif mode == _MAP_SMOOTHSTEP:
        factor = 1.0 - _smoothstep(from_max, from_min, value) if from_min > from_max else \
            _smoothstep(from_min, from_max, value)
    elif mode == _MAP_SMOOTHERSTEP:
        factor = 1.0 - _smootherstep(from_max, from_min, value) if from_min > from_max else \
            _smootherstep(from_min, from_max, value)
    result = to_min + factor * (to_max - to_min)
    if clamp and mode <= _MAP_STEPPED:
        low, high = min(to_min, to_max), max(to_min, to_max)
        result = min(max(result, low), high)
    return result


@leaf(inline=False)
def ramp1(code, i, fac):
    """The Color Ramp of row i at fac: (r, g, b, alpha), its stops in the rows after it."""
    count = np.int64(code[i, B])
    mode = np.int64(code[i, MODE])
    first, last = i + 1, i + count
    if fac <= code[first, 0] or count == 1:
        k, t = first, 0.0
    elif fac >= code[last, 0]:
        k, t = last, 0.0
    else:
        k = first
        while code[k + 1, 0] < fac:
            k += 1
        width = code[k + 1, 0] - code[k, 0]
        t = (fac - code[k, 0]) / width if width > 0.0 else 1.0
        if mode == _RAMP_CONSTANT:
            t = 0.0
        elif mode == _RAMP_EASE:
            t = t * t * (3.0 - 2.0 * t)
    if t == 0.0:
        return code[k, 1], code[k, 2], code[k, 3], code[k, 4]
    return (code[k, 1] + t * (code[k + 1, 1] - code[k, 1]), code[k, 2] + t * (code[k + 1, 2] - code[k, 2]),
            code[k, 3] + t * (code[k + 1, 3] - code[k, 3]), code[k, 4] + t * (code[k + 1, 4] - code[k, 4]))


@leaf
def _cell(x, scale):
    return np.int64(abs(np.floor((x * scale + 1e-6) * 0.999999))) % 2


@leaf
def run(textures, start, prim, bu, bv, s, t, footprint):
    """`run1` with its arguments of one type each: the hits that call it come with an int32 or int64 triangle and
    float32 or float64 coordinates, and each mix would compile the interpreter again."""
    return run1(textures, np.int64(start), np.int64(prim), np.float64(bu), np.float64(bv), np.float64(s),
                np.float64(t), np.float64(footprint))


@leaf(inline=False)
def run1(textures, start, prim, bu, bv, s, t, footprint):
    """The result (r, g, b) of the scene's program that starts at its row `start` (row PROGRAMS + start of
    textures.row) for a hit at (prim, bu, bv) whose st is (s, t)."""
    code = textures.row
    reg = textures.row
    i = PROGRAMS + start
    while True:
        op = np.int64(code[i, OP])
        if op == END:
            r = 1 + np.int64(code[i, A])
            x, y, z = reg[r, 0], reg[r, 1], reg[r, 2]
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):  # an image never holds NaN
                return 0.0, 0.0, 0.0
            return x, y, z
        o = 1 + np.int64(code[i, OUT])
        a = 1 + np.int64(code[i, A])
        b = 1 + np.int64(code[i, B])
        c = 1 + np.int64(code[i, C])
        mode = np.int64(code[i, MODE])
        flag = np.int64(code[i, FLAG])
        step = 1
        x = y = z = 0.0
        if op == CONST:
            x, y, z = code[i, A], code[i, B], code[i, C]
        elif op == TEXCOORD:
            x, y = s, t
        elif op == PRIMVAR:
            x, y, z = corner_value1(textures.corners, prim, bu, bv)
        elif op == MATH:
            x = math1(mode, reg[a, 0], reg[b, 0], reg[c, 0])
            if flag:
                x = min(max(x, 0.0), 1.0)
            y = z = x
        elif op == MIX_COLOR:
            f = reg[a, 0]
            if flag & 1:
                f = min(max(f, 0.0), 1.0)
            x, y, z = blend1(mode, f, reg[b, 0], reg[c, 0]), blend1(mode, f, reg[b, 1], reg[c, 1]), \
                blend1(mode, f, reg[b, 2], reg[c, 2])
            if flag & 2:
                x, y, z = min(max(x, 0.0), 1.0), min(max(y, 0.0), 1.0), min(max(z, 0.0), 1.0)
        elif op == MIX_VALUE:
            f = reg[a, 0]
            if flag:
                f = min(max(f, 0.0), 1.0)
            x = reg[b, 0] + f * (reg[c, 0] - reg[b, 0])
            y = reg[b, 1] + f * (reg[c, 1] - reg[b, 1])
            z = reg[b, 2] + f * (reg[c, 2] - reg[b, 2])
        elif op == RAMP:
            x, y, z, alpha = ramp1(code, i, reg[a, 0])
            if flag:
                x = y = z = alpha
            step = 1 + np.int64(code[i, B])
        elif op == CHECKER:
            scale = reg[1 + np.int64(code[i, D]), 0]
            on = (_cell(reg[a, 0], scale) == _cell(reg[a, 1], scale)) == (_cell(reg[a, 2], scale) == 1)
            if flag:
                x = y = z = 1.0 if on else 0.0
            elif on:
                x, y, z = reg[b, 0], reg[b, 1], reg[b, 2]
            else:
                x, y, z = reg[c, 0], reg[c, 1], reg[c, 2]
        elif op == INVERT:
            f = reg[a, 0]
            x = reg[b, 0] + f * (1.0 - 2.0 * reg[b, 0])
            y = reg[b, 1] + f * (1.0 - 2.0 * reg[b, 1])
            z = reg[b, 2] + f * (1.0 - 2.0 * reg[b, 2])
        elif op == LUMINANCE:
            x = y = z = _LR * reg[a, 0] + _LG * reg[a, 1] + _LB * reg[a, 2]
        elif op == AVERAGE:
            x = y = z = (reg[a, 0] + reg[a, 1] + reg[a, 2]) / 3.0
        elif op == SEPARATE:
            x = y = z = reg[a, mode]
        elif op == COMBINE:
            x, y, z = reg[a, 0], reg[b, 0], reg[c, 0]
        elif op == MAP_RANGE:
            x = y = z = map_range1(mode, flag, reg[a, 0], reg[b, 0], reg[c, 0], reg[1 + np.int64(code[i, D]), 0],
                                   reg[1 + np.int64(code[i, E]), 0], reg[1 + np.int64(code[i, F]), 0])
        elif op == CLAMP:
            low, high = reg[b, 0], reg[c, 0]
            if mode == 1 and low > high:
                low, high = high, low
            x = y = z = min(max(reg[a, 0], low), high)
        elif op == GAMMA:
            g = reg[b, 0]
            x = reg[a, 0] ** g if reg[a, 0] > 0.0 else reg[a, 0]
            y = reg[a, 1] ** g if reg[a, 1] > 0.0 else reg[a, 1]
            z = reg[a, 2] ** g if reg[a, 2] > 0.0 else reg[a, 2]
        elif op == BRIGHT_CONTRAST:
            slope = 1.0 + reg[c, 0]
            offset = reg[b, 0] - 0.5 * reg[c, 0]
            x = max(slope * reg[a, 0] + offset, 0.0)
            y = max(slope * reg[a, 1] + offset, 0.0)
            z = max(slope * reg[a, 2] + offset, 0.0)
        elif op == NOISE:
            scale = reg[b, 0]
            x, y, z = noise.noise_texture1(reg[a, 0] * scale, reg[a, 1] * scale, reg[a, 2] * scale, reg[c, 0],
                                           reg[1 + np.int64(code[i, D]), 0], reg[1 + np.int64(code[i, E]), 0],
                                           reg[1 + np.int64(code[i, F]), 0], flag, mode)
        elif op == IMAGE:
            tr, tg, tb, ta = texture.lookup1(textures.texels, textures.table, np.int64(code[i, B]), reg[a, 0],
                                             reg[a, 1], footprint, np.int64(code[i, C]), np.int64(code[i, D]))
            k = i + 1
            if mode == 0:
                x = tr * code[k, 0] + code[k, 4]
                y = tg * code[k, 1] + code[k, 5]
                z = tb * code[k, 2] + code[k, 6]
            else:
                channel = tr if mode == 1 else (tg if mode == 2 else (tb if mode == 3 else ta))
                x = y = z = channel * code[k, mode - 1] + code[k, 3 + mode]
            step = 2
        reg[o, 0], reg[o, 1], reg[o, 2] = x, y, z
        i += step
