"""What a shading program costs a path: the Cornell box with every material's diffuseColor computed by a program of
N Math nodes (a chain of additions of 0 into the Fac of a MixRGB that keeps the material's own colour, so the image
is the plain box's and only the interpreter's work is added), for several N; the tracer alone, CPU microseconds a
path (fastest of five traces of one 128×128×16 unit at max depth 6), and the cost of one instruction at one hit:
the slope over N divided by the hits a path makes.

    .venv/bin/python benchmarks/program_cost.py
"""
from __future__ import annotations

import time

import numpy as np
from pxr import Sdf, Usd, UsdShade

from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import load_stage
from troupe.scenes.catalog import scene_path

SIZE, SPP, REPEATS = 128, 16, 5
CHAINS = (0, 1, 8, 24, 48)


def variant(nodes: int | None) -> Usd.Stage:
    """The Cornell box; with `nodes`, each diffuseColor a program of that many Math nodes and a MixRGB."""
    stage = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(scene_path("cornell"))))
    if nodes is None:
        return stage
    for k, shader in enumerate([UsdShade.Shader(p) for p in stage.Traverse() if p.GetName() == "PreviewSurface"]):
        colour = shader.GetInput("diffuseColor").Get() or (0.18, 0.18, 0.18)
        material = shader.GetPrim().GetParent().GetPath()
        fac = None
        for n in range(nodes):
            add = UsdShade.Shader.Define(stage, material.AppendChild(f"Add{n}"))
            add.CreateIdAttr("troupe:Math")
            add.CreateInput("operation", Sdf.ValueTypeNames.Token).Set("ADD")
            first = add.CreateInput("Value", Sdf.ValueTypeNames.Float)
            first.ConnectToSource(fac) if fac is not None else first.Set(0.0)
            add.CreateInput("Value_001", Sdf.ValueTypeNames.Float).Set(0.0)
            fac = add.CreateOutput("Value", Sdf.ValueTypeNames.Float)
        mix = UsdShade.Shader.Define(stage, material.AppendChild("Mix"))
        mix.CreateIdAttr("troupe:MixRGB")
        fac_input = mix.CreateInput("Fac", Sdf.ValueTypeNames.Float)
        fac_input.ConnectToSource(fac) if fac is not None else fac_input.Set(0.0)
        mix.CreateInput("Color1", Sdf.ValueTypeNames.Color3f).Set(colour)
        mix.CreateInput("Color2", Sdf.ValueTypeNames.Color3f).Set((0.0, 0.0, 0.0))
        shader.GetInput("diffuseColor").ConnectToSource(mix.CreateOutput("Color", Sdf.ValueTypeNames.Color3f))
    return stage


def measure(stage: Usd.Stage, name: str) -> tuple[float, float, np.ndarray]:
    scene = load_stage(stage, name)
    tracer = PathTracer(scene, RenderSettings(SIZE, SIZE, spp=SPP, max_depth=6, seed=1))
    tracer.trace(WorkUnit(0, 0, 0, 0, 8, 8, 0, 1))  # compiled and warm
    best = float("inf")
    for _ in range(REPEATS):
        before = tracer.ray_counts["intersect"]
        start = time.process_time()
        tile = tracer.trace(WorkUnit(0, 0, 0, 0, SIZE, SIZE, 0, SPP))
        best = min(best, time.process_time() - start)
        hits = (tracer.ray_counts["intersect"] - before) / (SIZE * SIZE * SPP)
    return best / (SIZE * SIZE * SPP) * 1e6, hits, tile.even + tile.odd


def main() -> None:
    plain, hits, reference = measure(variant(None), "plain")
    print(f"plain: {plain:.3f} µs a path, {hits:.2f} intersections a path")
    rows = []
    for nodes in CHAINS:
        cost, _, image = measure(variant(nodes), f"{nodes} nodes")
        instructions = nodes + 4  # the chain, two constants (0 and the colour), the MixRGB, END
        same = "the same image" if np.array_equal(image, reference) else "a different image"
        rows.append((instructions, cost))
        print(f"{nodes} Math nodes ({instructions} instructions): {cost:.3f} µs a path "
              f"({cost / plain - 1:+.1%} on the plain box), {same}", flush=True)
    slope = np.polyfit(*np.array(rows).T, 1)[0]
    print(f"one instruction at one hit: {slope / hits * 1e3:.1f} ns ({slope * 1e3:.1f} ns a path over "
          f"{hits:.2f} intersections a path)")


if __name__ == "__main__":
    main()
