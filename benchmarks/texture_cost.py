"""What image textures and glass cost a path: the Cornell box as it is, then with each material's inputs read from
textures, with a normal map, with a cut-out mask, and with its tall box made of smooth, of rough or of thin glass
(troupe:thinWalled: each face a pane); the tracer alone, CPU microseconds a path (fastest of five traces of one
128×128×16 unit at max depth 6).

    .venv/bin/python benchmarks/texture_cost.py

The textured variants read 256 × 256 images holding each material's own values (a constant colour, a flat normal,
an opacity of 1 everywhere), so the image is the plain box's and only the lookups are added: diffuse colour alone,
then diffuse colour, roughness and metallic, then those and a normal map; "cut-out" makes every surface a cut-out
whose mask keeps it whole, so every camera, bounce and shadow ray tests its opacity.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import load_stage
from troupe.scenes.catalog import scene_path

SIZE, SPP, REPEATS, TEXELS = 128, 16, 5, 256
TALL_BOX = "cbox_largebox"


def _image(path: Path, value) -> Path:
    pixels = np.empty((TEXELS, TEXELS, 4), np.float32)
    pixels[...] = value
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(TEXELS, TEXELS, 4, "float"))
    out.write_image(pixels)
    out.close()
    return path


def _connect(stage, shader: UsdShade.Shader, input_name: str, file: Path, output: str, scale=None, bias=None):
    material = shader.GetPrim().GetParent().GetPath()
    tex = UsdShade.Shader.Define(stage, material.AppendChild(f"Tex_{input_name}"))
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(file))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    for name, value in (("scale", scale), ("bias", bias)):
        if value is not None:
            tex.CreateInput(name, Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*value))
    tex.CreateOutput(output, Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float)
    shader.GetInput(input_name) or shader.CreateInput(input_name, Sdf.ValueTypeNames.Float)
    shader.GetInput(input_name).ConnectToSource(tex.ConnectableAPI(), output)


def variant(name: str, folder: Path) -> Usd.Stage:
    stage = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(scene_path("cornell"))))  # a copy for each variant
    for prim in stage.Traverse():
        if prim.GetTypeName() == "Mesh":
            UsdGeom.PrimvarsAPI(prim).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                    UsdGeom.Tokens.faceVarying).Set(
                [(0.37, 0.61)] * len(UsdGeom.Mesh(prim).GetFaceVertexIndicesAttr().Get()))
    shaders = [UsdShade.Shader(p) for p in stage.Traverse() if p.GetName() == "PreviewSurface"]
    for k, shader in enumerate(shaders):
        colour = shader.GetInput("diffuseColor").Get() or (0.18, 0.18, 0.18)
        if name in ("diffuse", "three", "normal"):
            _connect(stage, shader, "diffuseColor", _image(folder / f"c{k}.exr", (*colour, 1.0)), "rgb")
        if name in ("three", "normal"):
            roughness = shader.GetInput("roughness").Get() if shader.GetInput("roughness") else 0.5
            _connect(stage, shader, "roughness", _image(folder / f"r{k}.exr", roughness), "r")
            _connect(stage, shader, "metallic", _image(folder / f"m{k}.exr", 0.0), "r")
        if name == "normal":
            _connect(stage, shader, "normal", _image(folder / f"n{k}.exr", (0.5, 0.5, 1.0, 1.0)), "rgb",
                     scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0))
        if name == "cut-out":
            _connect(stage, shader, "opacity", _image(folder / f"a{k}.exr", 1.0), "a")
            shader.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    if name in ("smooth glass", "rough glass", "thin glass"):
        glass = UsdShade.Material.Define(stage, "/Glass")
        surface = UsdShade.Shader.Define(stage, "/Glass/PreviewSurface")
        surface.CreateIdAttr("UsdPreviewSurface")
        surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
        surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.3 if name == "rough glass" else 0.0)
        if name == "thin glass":
            surface.CreateInput("troupe:thinWalled", Sdf.ValueTypeNames.Bool).Set(True)
        glass.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
        box = next(p for p in stage.Traverse() if p.GetName() == TALL_BOX)
        UsdShade.MaterialBindingAPI.Apply(box).Bind(glass)
    return stage


def microseconds_a_path(stage: Usd.Stage, name: str) -> tuple[float, float]:
    scene = load_stage(stage, name)
    tracer = PathTracer(scene, RenderSettings(SIZE, SIZE, spp=SPP, max_depth=6, seed=1))
    tracer.trace(WorkUnit(0, 0, 0, 0, 8, 8, 0, 1))  # compiled and warm
    best, mean = float("inf"), 0.0
    for _ in range(REPEATS):
        start = time.process_time()
        tile = tracer.trace(WorkUnit(0, 0, 0, 0, SIZE, SIZE, 0, SPP))
        best = min(best, time.process_time() - start)
        mean = float(((tile.even + tile.odd) / SPP).mean())
    return best / (SIZE * SIZE * SPP) * 1e6, mean


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        base = None
        for name in ("plain", "diffuse", "three", "normal", "cut-out", "smooth glass", "rough glass", "thin glass"):
            cost, mean = microseconds_a_path(variant(name, Path(folder)), name)
            base = base or cost
            print(f"{name:>12}: {cost:.3f} µs a path ({cost / base - 1:+.0%}), image mean {mean:.4f}", flush=True)


if __name__ == "__main__":
    main()
