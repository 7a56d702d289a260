"""How SceneData says which image feeds which material input: the layout of `material_textures`.

A material input fed by a texture has one binding row (the columns below): the image (its index in the packed
images of `images.py`; PRIMVAR for a UsdPrimvarReader's, which reads the mesh's `corner_values` instead; PROGRAM
for a shading program's, which starts at row PROGRAM_START of the scene's `shading_programs`), which of
UsdUVTexture's outputs feeds the input (rgb, r, g, b or a), its scale and bias
(applied after the lookup, as the UsdPreviewSurface specification says), its wrap modes, and the affine map from
the mesh's st to the texture's (a UsdTransform2d between the primvar reader and the texture; the identity without
one). `material_textures` is (M, CHANNELS, BINDING) float64, with image NO_IMAGE (−1) where an input has no
texture.
"""
from __future__ import annotations

import numpy as np

# The material inputs a texture can feed, in `material_textures`' second axis.
BASE_COLOR, EMISSION, ROUGHNESS, METALLIC, OPACITY, NORMAL = range(6)
CHANNELS = 6
INPUT_NAMES = ("diffuseColor", "emissiveColor", "roughness", "metallic", "opacity", "normal")
# UsdUVTexture's outputs.
OUTPUTS = {"rgb": 0, "r": 1, "g": 2, "b": 3, "a": 4}
# Columns of a binding row.
IMAGE, OUTPUT, SCALE, BIAS, WRAP_S, WRAP_T, ST, PROGRAM_START = 0, 1, 2, 6, 10, 11, 12, 18
BINDING = 19
NO_IMAGE, PRIMVAR, PROGRAM = -1, -2, -3

# UsdUVTexture's wrapS / wrapT, in the order the specification lists them.
WRAP_BLACK, WRAP_CLAMP, WRAP_REPEAT, WRAP_MIRROR = range(4)
# The specification's "useMetadata" reads wrap modes stored in the file and falls back to black; Troupe reads no
# such metadata and takes repeat instead, the wrap that glTF samplers and Blender's image textures default to.
WRAP_MODES = {"black": WRAP_BLACK, "clamp": WRAP_CLAMP, "repeat": WRAP_REPEAT, "mirror": WRAP_MIRROR,
              "useMetadata": WRAP_REPEAT}


def binding_row(image: int, output: str, scale, bias, wrap_s: int, wrap_t: int, st_map=None) -> np.ndarray:
    """One binding; `st_map` (2, 3): the texture's st = st_map @ (s, t, 1)."""
    row = np.zeros(BINDING)
    row[IMAGE], row[OUTPUT] = image, OUTPUTS[output]
    row[SCALE:SCALE + 4], row[BIAS:BIAS + 4] = scale, bias
    row[WRAP_S], row[WRAP_T] = wrap_s, wrap_t
    row[ST:ST + 6] = (np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]) if st_map is None else st_map).ravel()
    return row


def unbound(material_count: int) -> np.ndarray:
    """`material_textures` of materials that have no texture yet."""
    bindings = np.zeros((material_count, CHANNELS, BINDING))
    bindings[:, :, IMAGE] = NO_IMAGE
    return bindings
