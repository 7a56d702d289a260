"""The `troupe` command.

    troupe render SCENE -o OUT.exr [--spp N] [--actors N] [--owners N] [--resolution WxH] [--max-depth N] [--seed N]
                  [--sampler sobol|independent] [--camera PRIM] [--missing-textures error|magenta]
                  [--no-steal] [--png OUT.png] [--stats] [--passes] [--backend local|ray|ray://HOST:PORT]
                  [--noise-threshold X] [--min-spp N] [--denoise]
                  [--diffuse-bounces N] [--glossy-bounces N] [--transmission-bounces N] [--transparent-bounces N]
                  [--clamp-direct X] [--clamp-indirect X] [--transparent]
                  [--region X0,Y0,X1,Y1 [--crop]] [--time-limit SECONDS]
    troupe blender ...        install or manage the Blender add-on (troupe.addon.install)
    troupe scenes build       regenerate the converted and analytic scenes in scenes/
    troupe warm               compile the tracer's kernels into this host's cache (set-up does this once)

SCENE is a USD file or the name of a scene in scenes/ ("cornell"). Bad input (a missing file, an invalid scene,
bad arguments) prints one line and exits with 2; a failed render exits with 1; an interrupted one with 130.
"""
from __future__ import annotations

import argparse
import importlib.metadata
import logging
import math
import os
import sys
from pathlib import Path

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130


class UsageError(Exception):
    """Input the command cannot work with; the message is shown as is."""


def version() -> str:
    try:
        return importlib.metadata.version("troupe")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution must be WIDTHxHEIGHT, e.g. 640x480, not {text!r}") from None
    if width < 1 or height < 1:
        raise argparse.ArgumentTypeError(f"resolution must be positive, not {text!r}")
    return width, height


def _region(text: str) -> tuple[int, int, int, int]:
    try:
        x0, y0, x1, y1 = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a region is X0,Y0,X1,Y1 in pixels, e.g. 16,8,48,40, not {text!r}") from None
    if not (0 <= x0 < x1 and 0 <= y0 < y1):
        raise argparse.ArgumentTypeError(f"a region needs 0 <= X0 < X1 and 0 <= Y0 < Y1, not {text!r}")
    return x0, y0, x1, y1


def _seconds(text: str) -> float:
    value = float(text)
    if not (value >= 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a number of seconds, 0 or more, not {text!r}")
    return value


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


def _backend(text: str) -> str:
    if text in ("local", "ray") or text.startswith("ray://"):
        return text
    raise argparse.ArgumentTypeError(f"backend must be local, ray or ray://HOST:PORT, not {text!r}")


def _threshold(text: str) -> float:
    value = float(text)
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number ≥ 0, not {text}")
    return value


def _bounce_limit(text: str) -> int:
    value = int(text)
    if value < -1:
        raise argparse.ArgumentTypeError(f"must be an integer ≥ -1 (-1: no limit), not {text}")
    return value


def parser() -> argparse.ArgumentParser:
    from .frame.master import SAMPLES_PER_UNIT, TILE_SIZE
    from .render.work import SAMPLERS

    top = argparse.ArgumentParser(prog="troupe", description="A path tracer whose work is done by a troupe of "
                                                              "actors (Heirich & Arvo 1997).")
    top.add_argument("--version", action="version", version=f"troupe {version()}")
    commands = top.add_subparsers(dest="command", required=True)

    render = commands.add_parser("render", help="render a USD scene to OpenEXR")
    render.add_argument("scene", help="a .usd/.usda/.usdc/.usdz file, or a scene name in scenes/ (e.g. cornell)")
    render.add_argument("-o", "--output", required=True, type=Path, help="the OpenEXR file to write")
    render.add_argument("--spp", type=_positive, default=64, help="samples per pixel (default 64)")
    render.add_argument("--actors", type=_positive, default=None,
                        help=f"rendering actors, one process each (default: all cores, {os.cpu_count()}; with "
                             f"--backend ray, one per CPU of the cluster)")
    render.add_argument("--owners", type=_positive, default=1,
                        help="rasterizer owner actors that take in the rendering actors' tiles instead of the "
                             "master, for troupes of hundreds of actors (default 1: the master itself)")
    render.add_argument("--resolution", type=_resolution, default=None, help="WxH (default: the scene's own)")
    render.add_argument("--camera", metavar="PRIM", default=None,
                        help="the path of the camera prim to render through, e.g. /World/Cam (default: the render "
                             "settings' camera, else the first camera, else a view framing the whole scene)")
    render.add_argument("--missing-textures", choices=("error", "magenta"), default=None,
                        help="an image texture that is missing or unreadable: error, or magenta with a warning as "
                             "Cycles renders it (default: the stage's troupe:missingTextures, else error)")
    render.add_argument("--max-depth", type=int, default=6,
                        help="path length as in Mitsuba: 1 emitters only, 2 direct light, -1 unbounded (default 6)")
    for kind, what in (("diffuse", "diffuse"), ("glossy", "glossy (specular reflection)"),
                       ("transmission", "transmission (refraction)"),
                       ("transparent", "transparent (thin sheets crossed, cut-outs' masked parts passed)")):
        render.add_argument(f"--{kind}-bounces", type=_bounce_limit, default=-1, metavar="N",
                            help=f"most {what} bounces, as Cycles' Light Paths (-1: no limit but --max-depth; "
                                 f"default -1)")
    render.add_argument("--clamp-direct", type=_threshold, default=0.0, metavar="X",
                        help="Cycles' Clamp Direct: the most a direct-light contribution's channels may average "
                             "(0: off)")
    render.add_argument("--clamp-indirect", type=_threshold, default=0.0, metavar="X",
                        help="Cycles' Clamp Indirect: the most an indirect contribution's channels may average "
                             "(0: off)")
    render.add_argument("--transparent", action="store_true",
                        help="a transparent film, as Cycles' Film > Transparent: the world seen by camera rays is "
                             "alpha 0 (it still lights the scene); the EXR is RGBA (premultiplied), the PNG RGBA")
    render.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    render.add_argument("--sampler", choices=SAMPLERS, default="sobol",
                        help="sobol: scrambled Sobol points, stratified across each pixel's samples (default); "
                             "independent: independent random numbers (error exactly ∝ 1/samples)")
    render.add_argument("--frame", type=int, default=0, help="frame number, part of every random number")
    render.add_argument("--no-steal", dest="steal", action="store_false", help="turn load balancing off")
    render.add_argument("--png", type=Path, default=None, help="also write an 8-bit sRGB PNG preview here")
    render.add_argument("--stats", action="store_true", help="print per-actor statistics and the runtime overhead")
    render.add_argument("--backend", type=_backend, default="local",
                        help="local: processes on this machine (default); ray: the Ray cluster this machine belongs "
                             "to; ray://HOST:PORT: a Ray cluster through its client server (port 10001)")
    render.add_argument("--passes", action="store_true",
                        help="also write the denoising features as EXR layers albedo.R/G/B and normal.X/Y/Z "
                             "(world-space shading normal)")
    render.add_argument("--denoise", action="store_true",
                        help="denoise with Open Image Denoise (the pyoidn package) on the albedo and normal: the "
                             "EXR's main layer and the PNG are the denoised image, the layer 'Noisy Image.R/G/B' "
                             "the image as rendered")
    render.add_argument("--tile", type=_positive, default=TILE_SIZE, help=f"work unit tile size (default {TILE_SIZE})")
    render.add_argument("--samples-per-unit", type=_positive, default=SAMPLES_PER_UNIT,
                        help=f"samples per work unit (default {SAMPLES_PER_UNIT})")
    render.add_argument("--noise-threshold", type=_threshold, default=None,
                        help="adaptive sampling: stop when the image's estimated relative RMS error is this "
                             "(e.g. 0.03: relative MSE about 1e-3); --spp caps any pixel's samples")
    render.add_argument("--min-spp", type=_positive, default=SAMPLES_PER_UNIT,
                        help=f"adaptive sampling: samples every tile gets first (default {SAMPLES_PER_UNIT})")
    render.add_argument("--region", type=_region, default=None, metavar="X0,Y0,X1,Y1",
                        help="trace only these pixels (columns X0..X1-1, rows Y0..Y1-1 from the top), bitwise the "
                             "whole frame's there; the rest of the image is black (alpha 0 with --transparent)")
    render.add_argument("--crop", action="store_true", help="with --region: write only the region's pixels")
    render.add_argument("--time-limit", type=_seconds, default=0.0, metavar="SECONDS",
                        help="stop sampling after this many seconds of tracing (0, the default: none); the "
                             "image then depends on the machine's speed")
    render.set_defaults(run=_render)

    commands.add_parser("blender", help="install or manage the Blender add-on (troupe blender --help)")

    scenes = commands.add_parser("scenes", help="the project's scenes")
    scenes.add_argument("action", choices=["build"], help="build: regenerate the converted and analytic scenes")
    scenes.set_defaults(run=_scenes)

    warm = commands.add_parser("warm", help="compile the tracer's kernels into this host's cache")
    warm.set_defaults(run=_warm)
    return top


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="troupe: %(levelname)s: %(message)s")
    logging.getLogger("troupe.backend.engines.engine").setLevel(logging.INFO)  # where the kernels came from
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if argv[:1] == ["blender"]:  # every later argument, options included, is the installer's
            return _blender(argv[1:])
        args = parser().parse_args(argv)
        return args.run(args) or 0
    except UsageError as err:
        print(f"troupe: error: {' '.join(str(err).split())}", file=sys.stderr)  # one line, whatever USD says
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("troupe: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _render(args) -> int:
    from .engines.faults import Faults, FaultSpecError
    from .frame.adaptive import render_sampled
    from .frame.denoise import DenoiseError, denoise, require_denoiser
    from .frame.image_io import write_exr, write_png
    from .frame.master import RenderFailed
    from .scene.usd_loader import SceneError, load_usd
    from .render.work import RenderSettings

    try:
        Faults.from_environment()  # checked before any work, as the command's own options are
    except FaultSpecError as err:
        raise UsageError(str(err)) from None
    path = _scene_path(args.scene)
    try:
        scene = load_usd(path, camera=args.camera, missing_textures=args.missing_textures)
    except SceneError as err:
        raise UsageError(str(err)) from None
    width, height = args.resolution or tuple(scene.camera.resolution)
    region = args.region
    if region is not None and (region[2] > width or region[3] > height):
        raise UsageError(f"--region {','.join(map(str, region))} is outside the {width}×{height} frame")
    if args.crop and region is None:
        raise UsageError("--crop needs a --region")
    x0, y0, x1, y1 = region or (0, 0, width, height)
    settings = RenderSettings(width, height, spp=args.spp, max_depth=args.max_depth, seed=args.seed,
                              sampler=args.sampler, features=args.passes or args.denoise,
                              diffuse_bounces=args.diffuse_bounces, glossy_bounces=args.glossy_bounces,
                              transmission_bounces=args.transmission_bounces,
                              transparent_bounces=args.transparent_bounces, clamp_direct=args.clamp_direct,
                              clamp_indirect=args.clamp_indirect, film_transparent=args.transparent)
    if args.owners > 1 and (args.noise_threshold is not None or args.time_limit):
        raise UsageError("--owners needs uniform sampling: adaptive sampling (--noise-threshold, --time-limit) reads "
                         "every tile's sums between rounds, so the master owns the tiles")
    if args.denoise:  # before the render, so that a missing package costs none
        try:
            require_denoiser()
        except DenoiseError as err:
            raise UsageError(str(err)) from None
    for output in filter(None, (args.output, args.png)):  # checked first, so that no render is lost
        try:
            output.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise UsageError(f"cannot write {output}: {err.strerror or err}") from None
        if not os.access(output.parent, os.W_OK):
            raise UsageError(f"cannot write {output}: {output.parent} is not a writable directory")

    from tqdm import tqdm

    engine, cluster_errors = _engine(args)
    with engine, \
            tqdm(total=(x1 - x0) * (y1 - y0) * args.spp, unit="path", unit_scale=True, desc=path.name,
                 disable=None) as bar:
        try:
            show = lambda tile, _: bar.update(tile.unit.paths)  # noqa: E731
            # With owners the tiles never reach the master: the bar follows the units they report in.
            reported = lambda master: bar.update(round(master.progress * bar.total) - bar.n)  # noqa: E731
            result = render_sampled(engine, scene, settings, noise_threshold=args.noise_threshold,
                                    min_spp=args.min_spp, time_limit=args.time_limit, region=region,
                                    frame=args.frame, steal=args.steal, on_tile=show, tile=args.tile,
                                    samples_per_unit=args.samples_per_unit,
                                    on_progress=reported if args.owners > 1 else None)
        except RenderFailed as err:
            bar.close()
            print(f"troupe: render failed: {err}", file=sys.stderr)
            return EXIT_FAILED
        except cluster_errors as err:  # the cluster cannot host the render: versions differ, no CPUs, no connection
            bar.close()
            raise UsageError(str(err)) from None
    image, albedo, normal, alpha = _in_region(result, region, args.crop)
    layers = {}
    if args.passes:
        layers.update(albedo=("RGB", albedo), normal=("XYZ", normal))
    if args.denoise:  # as Cycles writes it: the denoised image is the main one, the raw one its "Noisy Image"
        try:
            image, layers["Noisy Image"] = denoise(image, albedo, normal), ("RGB", image)
        except DenoiseError as err:
            print(f"troupe: render failed: {err}", file=sys.stderr)
            return EXIT_FAILED
    write_exr(args.output, image, {
        "troupeVersion": version(), "scene": str(path), "samples": args.spp, "maxDepth": args.max_depth,
        "seed": args.seed, "sampler": args.sampler, "frame": args.frame, "actors": result.actors, "owners": args.owners,
        "renderSeconds": result.seconds,
        "loadBalancing": "steal" if args.steal else "none", **_adaptive_metadata(args, result),
        **({"denoiser": "Open Image Denoise"} if args.denoise else {}),
        **({"region": ",".join(map(str, region)), "cropped": int(args.crop)} if region else {}),
        **({"timeLimit": args.time_limit} if args.time_limit else {})},
        layers or None, alpha=alpha)
    if args.png:
        write_png(args.png, image, alpha)
    print(f"troupe: wrote {args.output} ({image.shape[1]}×{image.shape[0]}, {args.spp} spp, {result.actors} actors, "
          f"{result.seconds:.2f} s)", file=sys.stderr)
    if args.stats:
        print(stats_table(result))
        if result.adaptive is not None:
            print(adaptive_table(result))
    return 0


def _in_region(result, region, crop: bool):
    """The result's image, albedo, normal and alpha: the region's pixels (all of them without a region), cut out
    with `crop`, else in the whole frame with black (and alpha 0) around them, as Blender composes a region."""
    import numpy as np

    layers = (result.image, result.albedo, result.normal, result.alpha)
    if region is None:
        return layers
    x0, y0, x1, y1 = region
    if crop:
        return tuple(None if a is None else np.ascontiguousarray(a[y0:y1, x0:x1]) for a in layers)
    kept = []
    for layer in layers:
        if layer is not None:
            inside, layer = layer[y0:y1, x0:x1], np.zeros_like(layer)
            layer[y0:y1, x0:x1] = inside
        kept.append(layer)
    return tuple(kept)


def _adaptive_metadata(args, result) -> dict:
    if result.adaptive is None:
        return {}
    threshold = {} if args.noise_threshold is None else {"noiseThreshold": args.noise_threshold,
                                                          "minSamples": args.min_spp}
    return {**threshold, "meanSamples": float(result.adaptive.samples.mean())}


def adaptive_table(result) -> str:
    a = result.adaptive
    return (f"adaptive sampling: {len(a.rounds)} rounds of {', '.join(map(str, a.rounds))} units; samples per pixel "
            f"{a.samples.min()}–{a.samples.max()}, mean {a.samples.mean():.1f}; largest tile error "
            f"{max(a.tile_errors.values(), default=float('nan')):.4f}")


def _engine(args) -> tuple[object, tuple[type[Exception], ...]]:
    """The engine that --backend names, and the errors that mean its cluster cannot host a render."""
    if args.backend == "local":
        from .engines.local import LocalEngine

        return LocalEngine(actors=args.actors, owners=args.owners), ()
    try:
        from .engines.ray import RayEngine, RayEngineError
    except ImportError as err:
        raise UsageError(f"--backend {args.backend} needs Ray on this machine: pip install 'troupe[cluster]' "
                         f"({err})") from None
    return RayEngine("auto" if args.backend == "ray" else args.backend, actors=args.actors, owners=args.owners), \
        (RayEngineError,)


def _scene_path(name: str) -> Path:
    try:
        from troupe.scenes.catalog import scene_path
    except ImportError:
        scene_path = None
    if scene_path is not None:
        try:
            return scene_path(name)
        except FileNotFoundError as err:
            raise UsageError(str(err)) from None
    path = Path(name)
    if not path.is_file():
        raise UsageError(f"no scene {name!r}: no such file")
    return path


def stats_table(result) -> str:
    """Per-actor units, steals, seconds by phase and messages by type, then the frame's totals."""
    from .frame.result import phase_totals
    from .frame.rendering_actor import PHASES

    head = f"{'actor':<10}{'units':>7}{'steals':>8}{'served':>8}{'relayed':>8}{'in':>5}{'out':>5}" + \
        "".join(f"{p + ' s':>11}" for p in PHASES) + "  messages received"
    lines = [head]
    for name in sorted(result.actor_stats, key=lambda n: (len(n), n)):
        s = result.actor_stats[name]
        received = {k.split(".", 1)[1]: v for k, v in s["messages"].items() if k.startswith("received.")}
        lines.append(f"{name:<10}{s['units']:>7}{s['steals_sent']:>8}{s['steals_served']:>8}{s['steals_relayed']:>8}"
                     f"{s['units_in']:>5}{s['units_out']:>5}" + "".join(f"{s['time'][p]:>11.3f}" for p in PHASES)
                     + "  " + ", ".join(f"{k} {v}" for k, v in sorted(received.items())))
    totals = phase_totals(result.actor_stats)
    lines.append(f"{'total':<10}{sum(s['units'] for s in result.actor_stats.values()):>7}" + " " * 34
                 + "".join(f"{totals[p]:>11.3f}" for p in PHASES))
    rate = result.paths / result.trace_seconds if result.trace_seconds else float("nan")
    lines.append(f"tracing {result.trace_seconds:.3f} s of {result.seconds:.3f} s; {rate:,.0f} paths/s; "
                 f"runtime overhead {100 * result.overhead:.2f}% (1 − Σ trace / (actors × tracing wall)); "
                 f"estimated relative error {result.error_estimate():.4f}")
    if result.duplicates or result.reissued or result.lost or result.nonfinite:
        lines.append(f"duplicate tiles {result.duplicates}, re-issued units {result.reissued}, lost actors "
                     f"{', '.join(result.lost) or 'none'}, non-finite values zeroed {result.nonfinite}")
    return "\n".join(lines)


def _blender(argv: list[str]) -> int:
    try:
        from troupe.addon import install
    except ImportError as err:
        raise UsageError(f"the Blender add-on installer is not available: {err}") from None
    return install.main(argv) or 0


def _warm(args) -> int:
    import time

    from .engines.engine import KERNEL_SOURCES
    from .render import kernel_files
    from .render.jit import KERNEL_CACHE, compile_events
    from .render.tracer import PathTracer

    start = time.perf_counter()
    with compile_events() as compiled:
        source = PathTracer.warm(on_compile=lambda: print(f"troupe: compiling the tracer for this host "
                                                          f"(key {kernel_files.host_key()}), once", flush=True))
    seconds = time.perf_counter() - start
    if compiled:
        for name, took, within in compiled:
            print(f"troupe: compiled {name} in {took:.1f} s, with the {within} functions it calls")
    print(f"troupe: kernels {KERNEL_SOURCES[source]} in {seconds:.1f} s: {KERNEL_CACHE}")
    return 0


def _scenes(args) -> int:
    try:
        from troupe.scenes.catalog import build_all
    except ImportError as err:
        raise UsageError(f"the scene catalog is not available: {err}") from None
    for path in build_all():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
