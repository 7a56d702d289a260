"""The tracer on a host that never ran it: after `troupe warm`, no scene compiles anything, whatever it has, and a
render with an empty kernel cache succeeds on its first try.

Each test runs in processes of its own with `TROUPE_KERNEL_CACHE` set to a new folder, as on a fresh machine: the
session's own warm cache would hide exactly what these tests look for.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import msgpack
import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from test_environment_render import dome, uv_sphere, write_image as write_float_image
from test_images import write_image
from test_primvar_readers import coloured_quad, reading_material
from test_textures_render import add_plane, bind, blocks, textured
from test_usd_loader import new_stage, preview_material
from troupe.backend.scene.usd_loader import MIX_SHADER

TROUPE = str(Path(sys.executable).with_name("troupe"))


def every_feature_stage(tmp_path: Path) -> Path:
    """One stage with every kind of thing the kernel reads: image textures on each input (base colour, roughness,
    metallic, normal, emission, a cut-out's opacity), smooth and rough glass, a thin sheet, an emissive mesh, every
    UsdLux light, a lat-long environment map, ray visibility of objects and lights, a mixture of surfaces (a Mix
    Shader), a colour read from the mesh's primvar (a UsdPrimvarReader_float3), a shading program (a Checker times an
    image) and a thin-lens camera."""
    stage = new_stage(tmp_path, "features.usda")
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
    camera.CreateFStopAttr(2.0)
    camera.CreateFocusDistanceAttr(5.0)
    rng = np.random.default_rng(1)
    write_image(tmp_path / "colour.png", blocks(rng.integers(0, 256, (4, 4, 3)).astype(np.uint8), 4), "uint8")
    write_image(tmp_path / "grey.png", blocks(rng.integers(0, 256, (4, 4, 1)).astype(np.uint8), 4), "uint8")
    write_image(tmp_path / "alpha.png", blocks(np.array([[[0], [255]], [[255], [0]]], np.uint8), 8), "uint8")
    sky = np.full((16, 32, 3), 0.3, np.float32)
    sky[2:4, 5:7] = 200.0
    write_float_image(tmp_path / "sky.exr", sky)

    def plane(path, z, material):
        add_plane(stage, path, z)
        bind(stage, path, material)

    grey = {"file": tmp_path / "grey.png", "output": "r"}
    plane("/W/Floor", -1.0, textured(stage, "/W/Looks/Textured", {
        "diffuseColor": {"file": tmp_path / "colour.png", "colour_space": "sRGB"}, "roughness": grey,
        "metallic": grey, "normal": {"file": tmp_path / "colour.png", "scale": (2, 2, 2, 1), "bias": (-1, -1, -1, 0)}}))
    plane("/W/Glow", -0.5, textured(stage, "/W/Looks/Glowing", {"emissiveColor": {"file": tmp_path / "colour.png"}}))
    cut_out = textured(stage, "/W/Looks/CutOut", {"opacity": {"file": tmp_path / "alpha.png", "output": "r"}})
    UsdShade.Shader(stage.GetPrimAtPath("/W/Looks/CutOut/Surface")).CreateInput(
        "opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    plane("/W/Card", 0.0, cut_out)
    sheet = preview_material(stage, "/W/Looks/Sheet", opacity=0.0, ior=1.5)
    UsdShade.Shader(stage.GetPrimAtPath("/W/Looks/Sheet/Surface")).CreateInput(
        "troupe:thinWalled", Sdf.ValueTypeNames.Bool).Set(True)
    plane("/W/Pane", 0.5, sheet)
    for name, roughness in (("Smooth", 0.0), ("Rough", 0.3)):
        ball = uv_sphere(stage, f"/W/{name}Ball", radius=0.3, rings=8, segments=16)
        ball.AddTranslateOp().Set(Gf.Vec3d(-0.5 if roughness else 0.5, 0, 1.0))
        bind(stage, ball.GetPath().pathString, preview_material(stage, f"/W/Looks/{name}Glass", opacity=0.0,
                                                                 roughness=roughness, ior=1.5))
    # A Mix Shader's tree (troupe:MixShader over a textured and a plain surface) on a ball.
    mixed = uv_sphere(stage, "/W/MixedBall", radius=0.25, rings=8, segments=16)
    mixed.AddTranslateOp().Set(Gf.Vec3d(0, -0.6, 1.0))
    paint = UsdShade.Material.Define(stage, "/W/Looks/Paint")
    mix = UsdShade.Shader.Define(stage, "/W/Looks/Paint/Mix")
    mix.CreateIdAttr(MIX_SHADER)
    mix.CreateInput("fac", Sdf.ValueTypeNames.Float).Set(0.4)
    for side, material in (("shader1", "/W/Looks/Textured"), ("shader2", "/W/Looks/RoughGlass")):
        source = UsdShade.Material(stage.GetPrimAtPath(material)).ComputeSurfaceSource()[0]
        mix.CreateInput(side, Sdf.ValueTypeNames.Token).ConnectToSource(source.ConnectableAPI(), "surface")
    paint.CreateSurfaceOutput().ConnectToSource(mix.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    bind(stage, "/W/MixedBall", paint)
    coloured_quad(stage, "/W/Painted")
    bind(stage, "/W/Painted", reading_material(stage, "/W/Looks/Painted"))
    plane("/W/Chequered", 0.25, program_material(stage, "/W/Looks/Program", tmp_path / "colour.png"))
    lamp = uv_sphere(stage, "/W/Lamp", radius=0.2, rings=6, segments=12)
    lamp.AddTranslateOp().Set(Gf.Vec3d(0, 0.8, 1.5))
    bind(stage, "/W/Lamp", preview_material(stage, "/W/Looks/Lamp", emissiveColor=(4.0, 4.0, 4.0)))
    dome(stage, texture=tmp_path / "sky.exr")
    UsdLux.DistantLight.Define(stage, "/W/Sun").CreateIntensityAttr(2.0)
    for kind, path in ((UsdLux.RectLight, "/W/Rect"), (UsdLux.DiskLight, "/W/Disk"),
                       (UsdLux.SphereLight, "/W/Bulb")):
        light = kind.Define(stage, path)
        light.CreateIntensityAttr(5.0)
        light.AddTranslateOp().Set(Gf.Vec3d(0.3, -0.3, 2.5))
    UsdLux.SphereLight.Define(stage, "/W/Point").CreateTreatAsPointAttr(True)
    # Ray visibility: a ball the camera does not see, one that casts no shadow, a light the camera does not see.
    for path, kind in (("/W/SmoothBall", "camera"), ("/W/RoughBall", "shadow"), ("/W/Rect", "camera")):
        stage.GetPrimAtPath(path).CreateAttribute(f"troupe:visibility:{kind}", Sdf.ValueTypeNames.Bool).Set(False)
    stage.GetRootLayer().Save()
    return tmp_path / "features.usda"


def program_material(stage, path: str, image: Path) -> UsdShade.Material:
    """A UsdPreviewSurface whose diffuseColor is a shading program: a troupe:MixRGB (multiply) of a Checker of the
    mesh's st and a UsdUVTexture."""
    material = preview_material(stage, path)
    reader = UsdShade.Shader.Define(stage, path + "/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    checker = UsdShade.Shader.Define(stage, path + "/Checker")
    checker.CreateIdAttr("troupe:TexChecker")
    checker.CreateInput("Vector", Sdf.ValueTypeNames.Vector3f).ConnectToSource(st)
    texture = UsdShade.Shader.Define(stage, path + "/Image")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(image))
    texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
    mix = UsdShade.Shader.Define(stage, path + "/Mix")
    mix.CreateIdAttr("troupe:MixRGB")
    mix.CreateInput("blend_type", Sdf.ValueTypeNames.Token).Set("MULTIPLY")
    mix.CreateInput("Fac", Sdf.ValueTypeNames.Float).Set(1.0)
    mix.CreateInput("Color1", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        checker.CreateOutput("Color", Sdf.ValueTypeNames.Color3f))
    mix.CreateInput("Color2", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    UsdShade.Shader(stage.GetPrimAtPath(path + "/Surface")).CreateInput(
        "diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(mix.CreateOutput("Color", Sdf.ValueTypeNames.Color3f))
    return material


def fresh_cache_env(tmp_path: Path) -> dict:
    return {**os.environ, "TROUPE_KERNEL_CACHE": str(tmp_path / "kernels")}


def cache_files(tmp_path: Path) -> set[str]:
    return {p.relative_to(tmp_path).as_posix() for p in (tmp_path / "kernels").rglob("*.nb[ic]")}


# Renders a stage's scene as every host type holds it (arrays built by the loader, read-only views as a worker maps
# them from shared memory, arrays decoded from wire bytes as a Ray host gets them), with each sampler, strategy and
# feature pass, and prints every compile numba began for a function of the tracer.
RENDER_EVERYTHING = textwrap.dedent("""
    import json, sys
    from numba.core import event
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.render.work import RenderSettings, WorkUnit
    from troupe.backend.scene.scene_data import SceneData
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.protocol import Message, MessageType, decode, encode

    PathTracer.warm()
    compiled = []

    class Compiles(event.Listener):
        def on_start(self, ev):
            function = ev.data["dispatcher"].py_func
            if function.__module__.startswith("troupe."):
                compiled.append(f"{function.__module__}.{function.__qualname__}")

        def on_end(self, ev):
            pass

    event.register("numba:compile", Compiles())
    scene = load_usd(sys.argv[1])
    arrays, meta = scene.to_arrays()
    mapped = {}
    for name, array in arrays.items():
        view = array.view()
        view.flags.writeable = False
        mapped[name] = view
    wire = decode(encode(Message(MessageType.SCENE, "master", {"digest": "", "arrays": arrays}))).payload["arrays"]
    for held in (scene, SceneData.from_arrays(mapped, meta), SceneData.from_arrays(wire, meta)):
        for sampler, strategy, features in (("sobol", "mis", False), ("independent", "light", True),
                                            ("sobol", "bsdf", True)):
            settings = RenderSettings(8, 6, spp=2, max_depth=6, sampler=sampler, features=features)
            PathTracer(held, settings, strategy=strategy).trace(WorkUnit(0, 0, 0, 0, 8, 6, 0, 2))
    print(json.dumps(compiled))
""")


@pytest.mark.slow
def test_after_warm_no_scene_feature_compiles_anything(tmp_path):
    stage = every_feature_stage(tmp_path)
    env = fresh_cache_env(tmp_path)
    subprocess.run([TROUPE, "warm"], env=env, check=True, capture_output=True, text=True, timeout=600)
    warmed = cache_files(tmp_path)
    assert any("trace_unit" in name for name in warmed)
    done = subprocess.run([sys.executable, "-c", RENDER_EVERYTHING, str(stage)], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []
    assert cache_files(tmp_path) == warmed  # no second signature written (a *.2.nbc)


@pytest.mark.slow
def test_a_textured_scene_renders_on_the_first_try_with_an_empty_cache(tmp_path):
    stage = every_feature_stage(tmp_path)
    done = subprocess.run([TROUPE, "render", str(stage), "-o", str(tmp_path / "out.exr"), "--resolution", "48x32",
                           "--spp", "4", "--actors", "2", "--passes"], env=fresh_cache_env(tmp_path),
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "out.exr").stat().st_size > 0
    assert [name for name in cache_files(tmp_path) if name.endswith(".2.nbc")] == []


BUNDLE_PROBE = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    from troupe.backend.render import kernel, kernel_files
    from troupe.backend.render.tracer import PathTracer

    action, path = sys.argv[1], Path(sys.argv[2])
    if action == "where":
        import troupe
        print(json.dumps({"troupe": troupe.__file__}))
    elif action == "bundle":
        path.write_bytes(kernel_files.bundle())
    else:
        source = PathTracer.warm(kernels=path.read_bytes() if path.is_file() else None)
        stats = kernel.trace_unit.stats
        print(json.dumps({"source": source, "hits": sum(stats.cache_hits.values()),
                          "misses": sum(stats.cache_misses.values()), "key": kernel_files.host_key()}))
""")


def probe(env: dict, *args: str) -> dict | None:
    done = subprocess.run([sys.executable, "-c", BUNDLE_PROBE, *args], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1]) if done.stdout.strip() else None


def copy_of_troupe(folder: Path) -> dict:
    """The environment of a process that imports another copy of this checkout's troupe, at `folder` (as
    `troupe blender install` puts one into Blender's add-ons)."""
    root = Path(__file__).resolve().parents[1]
    package = folder / "troupe"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    for part in ("protocol", "backend", "scenes"):
        shutil.copytree(root / part, package / part, ignore=shutil.ignore_patterns("__pycache__"))
    return {"PYTHONPATH": str(folder)}


@pytest.mark.slow
def test_kernels_compiled_by_one_install_load_in_another_and_travel_to_a_host_with_none(tmp_path):
    compiled_here = fresh_cache_env(tmp_path / "a")
    subprocess.run([TROUPE, "warm"], env=compiled_here, check=True, capture_output=True, timeout=600)
    another_install = {**compiled_here, **copy_of_troupe(tmp_path / "copy")}
    assert probe(another_install, "where", "")["troupe"] == str(tmp_path / "copy" / "troupe" / "__init__.py")
    loaded = probe(another_install, "install", "")
    assert loaded["source"] == "cache" and loaded["hits"] == 1 and loaded["misses"] == 0

    probe(compiled_here, "bundle", str(tmp_path / "kernels.bundle"))
    joined = probe(fresh_cache_env(tmp_path / "b"), "install", str(tmp_path / "kernels.bundle"))
    assert joined["source"] == "bundle" and joined["hits"] == 1 and joined["misses"] == 0
    assert joined["key"] == loaded["key"]


def test_a_bundle_for_another_host_is_left_alone_and_a_damaged_one_is_refused_naming_the_file(tmp_path):
    from troupe.backend.render import kernel_files

    files = [["kernel.trace_unit-1.py311.nbi", hashlib.sha256(b"index").hexdigest(), b"index"]]
    other = msgpack.packb({"format": 1, "key": "another-cpu", "files": files})
    assert kernel_files.install(other) is False
    damaged = msgpack.packb({"format": 1, "key": kernel_files.host_key(),
                             "files": [[files[0][0], files[0][1], b"changed"]]})
    with pytest.raises(kernel_files.BundleError, match="kernel.trace_unit-1.py311.nbi does not match its digest"):
        kernel_files.install(damaged)
    escaping = msgpack.packb({"format": 1, "key": kernel_files.host_key(),
                              "files": [["../../outside.nbi", files[0][1], b"index"]]})
    with pytest.raises(kernel_files.BundleError, match="outside the kernel cache"):
        kernel_files.install(escaping)
    with pytest.raises(kernel_files.BundleError, match="format 9"):
        kernel_files.install(msgpack.packb({"format": 9}))


@pytest.mark.slow
def test_the_add_on_renders_a_textured_blender_scene_on_the_first_try_with_an_empty_cache(tmp_path):
    # The test that failed on a fresh machine (its actors were lost while they compiled a second signature), run
    # through Blender's render loop (bpy) as it is, with a kernel cache nothing has compiled into.
    test = "tests/test_blender_textures.py::test_a_textured_floor_through_a_mapping_node_matches_cycles"
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
                          cwd=Path(__file__).resolve().parents[1], env=fresh_cache_env(tmp_path),
                          capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout[-3000:]
    assert any((tmp_path / "kernels").rglob(".warm-*"))
