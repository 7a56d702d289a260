"""The renderers Troupe is measured against ("anchors"): Mitsuba 3 and Blender Cycles on the Cornell box.

Both render ../shared/scenes-src/cornell/cbox-rgb.xml with the same meaning of every setting as Mitsuba's, so that
speed and error compare like with like:

- `render_mitsuba` loads the XML itself with the `llvm_ad_rgb` variant.
- `render_cycles` builds the same scene in bpy from the XML's OBJ meshes and values (see `_build_cycles_scene` for
  each correspondence) and renders it with Cycles on the CPU.

Each returns `(image, seconds, paths)`: a float32 (H, W, 3) linear Rec.709 image, row 0 at the top; the wall time
of the render alone, after one untimed 1-spp warm-up render of the same loaded scene (scene loading, kernel
compilation and reading the image back are outside the timing); and the number of camera paths traced,
width × height × spp. A `timings` dict, if given, receives `cpu_seconds`: the CPU time of all of this process's
threads during the timed render.

Mitsuba and bpy each bring their own LLVM; do not import both in one process. Run this file as a command to render
one anchor in a fresh process (`python benchmarks/anchors.py mitsuba --spp 64 --json out.json --exr out.exr`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared"
CORNELL_XML = SHARED / "scenes-src" / "cornell" / "cbox-rgb.xml"
MITSUBA_REFERENCE = SHARED / "refs" / "cornell-mitsuba-16384spp.exr"
DEBIAN_LIBLLVM = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"


# --- EXR helpers -----------------------------------------------------------------------------------------------------

def read_exr(path: str | Path) -> np.ndarray:
    """The RGB channels of an EXR file as float32 (H, W, 3), row 0 at the top."""
    import OpenEXR

    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if "RGB" in channels:
            rgb = channels["RGB"].pixels
        elif "RGBA" in channels:
            rgb = channels["RGBA"].pixels[..., :3]
        else:
            names = sorted(channels)
            raise ValueError(f"{path}: no R, G, B channels (has {names})")
    return np.ascontiguousarray(rgb, dtype=np.float32)


def write_exr(path: str | Path, image: np.ndarray) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": np.ascontiguousarray(image, dtype=np.float32)}) as exr:
        exr.write(str(path))


# --- timing ---------------------------------------------------------------------------------------------------------

class Stopwatch:
    """Wall seconds and CPU seconds (all threads of this process) of a `with` block.

    CPU time is what a render costs even when other work shares the cores, where wall time is not."""

    def __enter__(self) -> Stopwatch:
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.seconds = time.perf_counter() - self._wall
        self.cpu_seconds = time.process_time() - self._cpu


# --- Mitsuba 3 -------------------------------------------------------------------------------------------------------

def _import_mitsuba():
    # drjit's LLVM backend finds libLLVM only through this variable; Debian's libllvm19 is the documented set-up.
    if "DRJIT_LIBLLVM_PATH" not in os.environ and Path(DEBIAN_LIBLLVM).exists():
        os.environ["DRJIT_LIBLLVM_PATH"] = DEBIAN_LIBLLVM
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi, dr


def render_mitsuba(spp: int, max_depth: int, resolution: int = 256, seed: int = 0, threads: int | None = None,
                   xml: str | Path = CORNELL_XML, timings: dict | None = None) -> tuple[np.ndarray, float, int]:
    """Render the Cornell box with Mitsuba 3 (`llvm_ad_rgb`, its `path` integrator, independent sampler, box filter).

    Timed: `mi.render` and the evaluation of its kernel, up to the image being ready in memory. Not timed: loading
    the XML, a 1-spp warm-up render (it compiles the megakernel, or loads it from drjit's kernel cache — the kernel
    does not depend on spp or seed, so the timed render reuses it) and the copy into numpy. `threads` sets drjit's
    thread pool (default: all cores).
    """
    mi, dr = _import_mitsuba()
    if threads is not None:
        dr.set_thread_count(threads)
    scene = mi.load_file(str(xml), spp=spp, res=resolution, max_depth=max_depth)
    dr.eval(mi.render(scene, spp=1, seed=seed + 1))
    dr.sync_thread()
    with Stopwatch() as watch:
        image = mi.render(scene, spp=spp, seed=seed)
        dr.eval(image)
        dr.sync_thread()
    if timings is not None:
        timings["cpu_seconds"] = watch.cpu_seconds
    return np.array(image, dtype=np.float32), watch.seconds, resolution * resolution * spp


# --- The Cornell box read from Mitsuba's XML, for Cycles -------------------------------------------------------------

@dataclass
class CornellShape:
    name: str
    vertices: np.ndarray  # (V, 3) float64, world space (the XML's to_world applied)
    faces: list[list[int]]  # polygons as 0-based vertex indices, OBJ winding
    reflectance: tuple[float, float, float]
    radiance: tuple[float, float, float] | None  # area emitter radiance, None when not emissive


@dataclass
class CornellCamera:
    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_degrees: float
    fov_axis: str
    near: float
    far: float


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.replace(",", " ").split())


def _read_obj(path: Path) -> tuple[np.ndarray, list[list[int]]]:
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            vertices.append([float(v) for v in fields[1:4]])
        elif fields[0] == "f":
            faces.append([int(corner.split("/")[0]) - 1 for corner in fields[1:]])
    if not vertices or not faces:
        raise ValueError(f"{path}: no vertices or faces")
    return np.array(vertices, dtype=np.float64), faces


def _scene_elements(xml: Path) -> list[ET.Element]:
    """The XML's top-level elements with <include> fragments expanded in place."""
    elements = []
    for element in ET.parse(xml).getroot():
        if element.tag == "include":
            elements += _scene_elements(xml.parent / element.get("filename"))
        else:
            elements.append(element)
    return elements


def read_cornell(xml: str | Path = CORNELL_XML) -> tuple[list[CornellShape], CornellCamera]:
    """The shapes, diffuse reflectances, emitter and camera of Mitsuba's Cornell box XML.

    Only what cbox-rgb.xml uses is understood: `obj` shapes with a `translate` to_world, `diffuse` BSDFs with an
    `rgb` reflectance, `area` emitters with an `rgb` radiance and a `perspective` sensor with a `lookat`; anything
    else raises, so the Cycles scene can never silently differ from Mitsuba's.
    """
    xml = Path(xml)
    elements = _scene_elements(xml)
    reflectances, radiances = {}, {}
    for element in elements:
        if element.tag == "bsdf":
            if element.get("type") != "diffuse":
                raise ValueError(f"{xml}: bsdf {element.get('id')!r} is {element.get('type')!r}, not diffuse")
            reflectances[element.get("id")] = _floats(element.find("rgb[@name='reflectance']").get("value"))
        elif element.tag == "emitter":
            if element.get("type") != "area":
                raise ValueError(f"{xml}: emitter {element.get('id')!r} is {element.get('type')!r}, not area")
            radiances[element.get("id")] = _floats(element.find("rgb[@name='radiance']").get("value"))

    shapes, camera = [], None
    for element in elements:
        if element.tag == "shape":
            filename = element.find("string[@name='filename']").get("value")
            vertices, faces = _read_obj(xml.parent / filename)
            for step in element.iterfind("transform[@name='to_world']/*"):
                if step.tag != "translate":
                    raise ValueError(f"{xml}: shape {filename}: to_world <{step.tag}> is not supported")
                vertices += [float(step.get(axis, 0.0)) for axis in "xyz"]
            refs = [ref.get("id") for ref in element.iterfind("ref")]
            bsdf = [r for r in refs if r in reflectances]
            emitter = [r for r in refs if r in radiances]
            if len(bsdf) != 1:
                raise ValueError(f"{xml}: shape {filename} needs exactly one diffuse bsdf, has {bsdf}")
            shapes.append(CornellShape(Path(filename).stem, vertices, faces, reflectances[bsdf[0]],
                                       radiances[emitter[0]] if emitter else None))
        elif element.tag == "sensor":
            lookat = element.find("transform[@name='to_world']/lookat")
            camera = CornellCamera(
                origin=_floats(lookat.get("origin")), target=_floats(lookat.get("target")),
                up=_floats(lookat.get("up")), fov_degrees=float(element.find("float[@name='fov']").get("value")),
                fov_axis=element.find("string[@name='fov_axis']").get("value"),
                near=float(element.find("float[@name='near_clip']").get("value")),
                far=float(element.find("float[@name='far_clip']").get("value")))
    if camera is None or not shapes:
        raise ValueError(f"{xml}: no sensor or no shapes")
    return shapes, camera


# --- Blender Cycles --------------------------------------------------------------------------------------------------

def _one_sided(nodes, links, surface_socket):
    """Route a surface shader through a mix that is black on back faces.

    Mitsuba's diffuse BSDF and area emitter are one-sided (zero seen from behind); Cycles' closures are two-sided.
    A Mix Shader whose second input is left empty contributes no closure, i.e. an absorbing back face.
    """
    geometry = nodes.new("ShaderNodeNewGeometry")
    mix = nodes.new("ShaderNodeMixShader")
    links.new(geometry.outputs["Backfacing"], mix.inputs["Fac"])
    links.new(surface_socket, mix.inputs[1])
    return mix.outputs["Shader"]


def _cycles_material(bpy, shape: CornellShape):
    material = bpy.data.materials.new(shape.name)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    output.target = "CYCLES"
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*shape.reflectance, 1.0)
    diffuse.inputs["Roughness"].default_value = 0.0  # Lambertian, not Oren-Nayar
    surface = diffuse.outputs["BSDF"]
    if shape.radiance is not None:
        # Cycles' Emission shader emits radiance colour × strength (no π or area factor, unlike lamp objects);
        # the luminaire's directly seen pixels confirm it matches Mitsuba's `radiance`.
        emission = nodes.new("ShaderNodeEmission")
        emission.inputs["Color"].default_value = (*shape.radiance, 1.0)
        emission.inputs["Strength"].default_value = 1.0
        add = nodes.new("ShaderNodeAddShader")
        links.new(emission.outputs["Emission"], add.inputs[0])
        links.new(surface, add.inputs[1])
        surface = add.outputs["Shader"]
        material.cycles.emission_sampling = "FRONT"  # light sampling only of the side that emits
    links.new(_one_sided(nodes, links, surface), output.inputs["Surface"])
    return material


def _look_at_matrix(camera: CornellCamera):
    """Blender camera to world: the camera looks down its local -Z with +Y up."""
    from troupe.scenes.cornell import look_at_matrix

    return look_at_matrix(camera.origin, camera.target, camera.up)


def cycles_settings(bpy, scene, width: int, height: int) -> None:
    """Everything of a Cycles scene that is not its content, matched to Mitsuba's meaning: the image size, a
    linear float EXR, CPU, no adaptive sampling, no denoising, a one-pixel box filter, and none of Cycles'
    approximations. The paper scenes' anchors (scene_anchors.py) share it."""
    # Mitsuba's RGB is linear with the sRGB (Rec.709) primaries; so must Cycles' scene-linear space be.
    if bpy.data.colorspace.working_space != "Linear Rec.709":
        raise RuntimeError(f"Blender's working colour space is {bpy.data.colorspace.working_space!r}, "
                           "not 'Linear Rec.709'")
    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x, render.resolution_y = width, height
    render.resolution_percentage = 100
    render.film_transparent = False
    render.use_persistent_data = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    settings = render.image_settings
    settings.file_format = "OPEN_EXR"
    settings.color_depth = "32"
    settings.color_mode = "RGB"
    settings.exr_codec = "ZIP"

    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.pixel_filter_type = "BOX"
    cycles.filter_width = 1.0  # a box one pixel wide: Mitsuba's `box` rfilter
    # No approximations: clamping, light-sample thresholds, glossy blur, the caustics filter, fast GI and path
    # guiding would each make Cycles' expectation differ from Mitsuba's.
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0
    cycles.light_sampling_threshold = 0.0
    cycles.blur_glossy = 0.0
    cycles.caustics_reflective = cycles.caustics_refractive = True
    cycles.use_fast_gi = False
    cycles.use_guiding = False
    cycles.min_light_bounces = 0
    cycles.film_exposure = 1.0
    cycles.time_limit = 0.0
    cycles.use_animated_seed = False
    scene.view_layers[0].cycles.denoising_store_passes = False


def _build_cycles_scene(bpy, resolution: int, xml: Path):
    shapes, camera = read_cornell(xml)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    for shape in shapes:
        mesh = bpy.data.meshes.new(shape.name)
        mesh.from_pydata(shape.vertices.tolist(), [], shape.faces)  # flat-shaded, OBJ winding kept
        mesh.validate()
        mesh.materials.append(_cycles_material(bpy, shape))
        scene.collection.objects.link(bpy.data.objects.new(shape.name, mesh))

    if camera.fov_axis != "smaller":
        raise ValueError(f"{xml}: fov_axis {camera.fov_axis!r} is not supported")
    camera_data = bpy.data.cameras.new("camera")
    camera_data.lens_unit = "FOV"
    # Blender's angle spans the larger image axis ("AUTO" fit); for a square image that is also the smaller one.
    camera_data.sensor_fit = "AUTO"
    camera_data.angle = math.radians(camera.fov_degrees)
    camera_data.clip_start, camera_data.clip_end = camera.near, camera.far
    camera_object = bpy.data.objects.new("camera", camera_data)
    from mathutils import Matrix

    camera_object.matrix_world = Matrix(_look_at_matrix(camera).tolist())
    scene.collection.objects.link(camera_object)
    scene.camera = camera_object

    world = bpy.data.worlds.new("black")  # Mitsuba has no environment: escaping paths carry nothing
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    scene.world = world
    cycles_settings(bpy, scene, resolution, resolution)
    return scene


def cycles_max_bounces(max_depth: int) -> int:
    """Cycles' max bounces for Mitsuba's `max_depth` (the number of path segments from the camera).

    Cycles' 0 bounces is direct lighting, Mitsuba's max_depth 2, and each bounce adds one segment. Measured at
    256², 64 spp (Mitsuba) and 16 spp (Cycles): with this mapping the channel means agree within 0.1 % for
    max_depth 2 to 7, while max_depth − 1 bounces would be one depth too deep (+0.9 % in red at depth 6, +7 % at
    depth 3); tests/test_anchors.py checks depth 3.
    """
    if max_depth < 2:
        raise ValueError(f"Cycles' shortest paths are direct lighting (max_depth 2); got max_depth {max_depth}")
    return max_depth - 2


def render_cycles(spp: int, max_depth: int, resolution: int = 256, seed: int = 0, threads: int | None = None,
                  xml: str | Path = CORNELL_XML, timings: dict | None = None) -> tuple[np.ndarray, float, int]:
    """Render the Cornell box with Blender Cycles on the CPU (bpy), matched setting by setting to Mitsuba's.

    Timed: `bpy.ops.render.render` (scene sync, BVH build and path tracing; the BVH of 38 triangles is negligible).
    Not timed: building the scene, a 1-spp warm-up render and writing/reading the float EXR. `threads`: Cycles'
    thread count (default: all cores). Sampling uses Cycles' default pattern (tabulated Sobol), not Mitsuba's
    independent sampler: the expectation is the same, the noise is lower. Cycles' light tree stays on (its default):
    it only changes how the emitter's triangles are chosen for light samples, which is unbiased. max_depth 1 (only
    emitters seen directly) has no Cycles equivalent and raises.
    """
    import bpy

    scene = _build_cycles_scene(bpy, resolution, Path(xml))
    image, seconds = render_cycles_scene(bpy, scene, spp, max_depth, seed, threads, timings)
    return image, seconds, resolution * resolution * spp


def render_cycles_scene(bpy, scene, spp: int, max_depth: int, seed: int = 0, threads: int | None = None,
                        timings: dict | None = None, warm_up: bool = True) -> tuple[np.ndarray, float]:
    """Render a built Cycles scene: `(image, seconds)` of `bpy.ops.render.render` alone, after a 1-spp warm-up
    render unless `warm_up` is False (a scene rendered before). The path length, seed and threads are set here;
    everything else by `cycles_settings`. `timings` receives `cpu_seconds`."""
    import tempfile

    bounces = cycles_max_bounces(max_depth)
    cycles = scene.cycles
    # Every per-kind cap equals the total, so only the total limits a path, as Mitsuba's max_depth does.
    cycles.max_bounces = cycles.diffuse_bounces = cycles.glossy_bounces = bounces
    cycles.transmission_bounces = cycles.volume_bounces = cycles.transparent_max_bounces = bounces
    cycles.seed = seed
    scene.render.threads_mode = "AUTO" if threads is None else "FIXED"
    if threads is not None:
        scene.render.threads = threads

    if warm_up:
        cycles.samples = 1
        bpy.ops.render.render(write_still=False)
    cycles.samples = spp
    with Stopwatch() as watch:
        bpy.ops.render.render(write_still=False)
    if timings is not None:
        timings["cpu_seconds"] = watch.cpu_seconds

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "cycles.exr"
        bpy.data.images["Render Result"].save_render(str(path), scene=scene)
        image = read_exr(path)
    return image, watch.seconds


# --- Command: render one anchor in this process ----------------------------------------------------------------------

RENDERERS = {"mitsuba": render_mitsuba, "cycles": render_cycles}


def channel_means(image: np.ndarray) -> list[float]:
    return [float(v) for v in image.reshape(-1, 3).astype(np.float64).mean(axis=0)]


def relative_mse(image: np.ndarray, reference: np.ndarray, epsilon: float = 1e-2) -> float:
    """Mean over pixels and channels of (image − reference)² / (reference² + epsilon).

    The epsilon keeps black pixels (the open front of the box) from dominating; error-against-time comparisons
    must use one epsilon for every renderer."""
    if image.shape != reference.shape:
        raise ValueError(f"image {image.shape} and reference {reference.shape} differ in shape")
    image, reference = image.astype(np.float64), reference.astype(np.float64)
    return float(np.mean((image - reference) ** 2 / (reference ** 2 + epsilon)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("renderer", choices=sorted(RENDERERS))
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--max-depth", type=int, default=6)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", type=Path, help="write seconds, paths and channel means here")
    parser.add_argument("--exr", type=Path, help="write the image here")
    parser.add_argument("--reference", type=Path, help="also report the relative MSE against this EXR")
    args = parser.parse_args(argv)
    timings = {}
    image, seconds, paths = RENDERERS[args.renderer](args.spp, args.max_depth, args.resolution, args.seed,
                                                     args.threads, timings=timings)
    result = {"renderer": args.renderer, "spp": args.spp, "max_depth": args.max_depth,
              "resolution": args.resolution, "seed": args.seed, "threads": args.threads, "seconds": seconds,
              "cpu_seconds": timings["cpu_seconds"],
              "paths": paths, "paths_per_second": paths / seconds, "mean": channel_means(image),
              "finite": bool(np.isfinite(image).all())}
    if args.reference:
        result["relative_mse"] = relative_mse(image, read_exr(args.reference))
    if args.exr:
        write_exr(args.exr, image)
    if args.json:
        args.json.write_text(json.dumps(result))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
