"""The render session: the backend that stays warm between renders, and the render of one frame into Blender.

Blender is the master and rasterizer actor here: `Session.render` exports the depsgraph to USD, loads it into Troupe's
SceneData, and runs the engine's frame in a helper thread while Blender's render thread draws each tile as the engine's
rasterizer has it, shows progress and watches for Esc. The add-on uses only the engine interface
(`troupe.backend.engines.engine.Engine`): start, render, cancel, close. The engine (its actor processes and the scene
they hold) is kept between renders, so the next F12 press or animation frame starts at once; of the scene, only the
array groups whose content hash changed are sent again (a frame where only the camera moved sends only the camera, and
the actors keep their BVH). `free()` stops everything; it runs when the add-on is disabled and when Blender exits.
"""
from __future__ import annotations

import atexit
import contextlib
import os
import queue
import socket
import sys
import threading
import time
import traceback
import types
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .export import export_depsgraph

POLL_SECONDS = 0.05  # how often the render thread looks for tiles and for Esc
DRAW_SECONDS = 0.25  # how often the image and the statistics are redrawn
ACTOR_NICENESS = 10  # below the interface (0), which must keep handling Esc while the actors take every core
# The passes of the view layer's "Denoising Data", named and laid out as Cycles' (name, channels, ids, type).
DENOISING_PASSES = (("Denoising Normal", 3, "XYZ", "VECTOR"), ("Denoising Albedo", 3, "RGB", "COLOR"))
# With Denoise on, Combined is the denoised image and this pass the image as rendered, as in Cycles.
NOISY_PASS = ("Noisy Image", 4, "RGBA", "COLOR")


# Errors whose message is already written for the user; anything else is a bug and gets its traceback printed.
EXPECTED_ERRORS = ("TroupeError", "ExportError", "SceneError", "RenderFailed", "RayEngineError", "VersionMismatch",
                   "DenoiseError")


def failure_message(err: BaseException, print_traceback: bool = True) -> str:
    """What the user is told of a failure; an unexpected one is a bug, and its traceback goes to the console."""
    if type(err).__name__ in EXPECTED_ERRORS:
        return str(err)
    if print_traceback:
        traceback.print_exception(type(err), err, err.__traceback__)
    return f"{type(err).__name__}: {err}"


class TroupeError(Exception):
    """A failure to show the user as it is: the message says what went wrong and what to change."""


def _check_online_access() -> None:
    """Blender 4.2+ lets the user forbid add-ons the network (Preferences › System › Allow Online Access, or
    --offline-mode); the Remote backend then refuses rather than connect. Older Blenders have no such setting."""
    import bpy

    if not getattr(bpy.app, "online_access", True):
        raise TroupeError("the Remote backend connects to a cluster over the network, and Blender's online access "
                          "is off: allow it in Preferences > System > Network, or choose the Local backend")


class Cancelled(Exception):
    """The user pressed Esc."""


@dataclass(frozen=True)
class BackendConfig:
    kind: str  # "LOCAL" or "REMOTE"
    actors: int  # 0: one per CPU core
    address: str


def render_settings(scene, features: bool = False):
    """The scene's Troupe settings as the backend's RenderSettings (Cycles' bounces → Mitsuba's max depth);
    `features`: gather the denoising features, for the view layer's Denoising Data passes."""
    from troupe.backend.render.work import RenderSettings

    render, props = scene.render, scene.troupe
    # In integers, as Blender sizes its render result (29 % of 100 pixels is 29, where 0.29 * 100 is 28.999…).
    percentage = render.resolution_percentage
    # Cycles' "max bounces 0" is direct lighting only, which Mitsuba's (and Troupe's) max_depth calls 2.
    return RenderSettings(width=max(1, render.resolution_x * percentage // 100),
                          height=max(1, render.resolution_y * percentage // 100),
                          spp=props.samples, max_depth=props.max_bounces + 2, seed=props.seed,
                          sampler=props.sampler.lower(), features=features,
                          diffuse_bounces=props.diffuse_bounces, glossy_bounces=props.glossy_bounces,
                          transmission_bounces=props.transmission_bounces,
                          transparent_bounces=props.transparent_max_bounces, clamp_direct=props.sample_clamp_direct,
                          clamp_indirect=props.sample_clamp_indirect, film_transparent=render.film_transparent)


def render_region(scene, width: int, height: int) -> tuple[int, int, int, int] | None:
    """Blender's Render Region (Output › Format) as the backend's rectangle of pixels x0, y0, x1, y1 of the
    `width` × `height` frame, rows from the top; None without one. Blender gives the render result this
    rectangle's size, with or without Crop to Render Region, and puts it back into the whole frame itself."""
    render = scene.render
    if not render.use_border:
        return None

    # As Blender finds the region's pixels (render_init_from_main): a single-precision product, truncated.
    def pixel(fraction: float, size: int) -> int:
        return int(np.float32(fraction) * np.float32(size))

    x0, x1 = pixel(render.border_min_x, width), pixel(render.border_max_x, width)
    bottom, top = pixel(render.border_min_y, height), pixel(render.border_max_y, height)
    return x0, height - top, x1, height - bottom


@dataclass(frozen=True)
class Sampling:
    """How F12 and `blender -b` spend their samples (Sampling › Render): Noise Threshold (None: off), Min Samples
    and Time Limit (seconds; 0: none), on the adaptive rounds of `troupe render --noise-threshold`."""

    noise_threshold: float | None = None
    min_samples: int = 16
    time_limit: float = 0.0

    @classmethod
    def of(cls, scene) -> Sampling:
        props = scene.troupe
        return cls(props.adaptive_threshold if props.use_adaptive_sampling else None, props.adaptive_min_samples,
                   props.time_limit)


def noise_frame(scene) -> int:
    """The frame number in the random numbers: the scene's frame with Seed › Animated on (a new noise pattern each
    frame), else 0 (the same pattern every frame, as Cycles' default)."""
    if not scene.troupe.use_animated_seed:
        return 0
    return scene.frame_current % (1 << 31)  # Blender's frames may be negative, the frame protocol's are not


def render_frame(backend, scene_data, settings, sampling: Sampling, *, region=None, steal: bool = True,
                 frame: int = 0, on_tile=None):
    """One frame on `backend`, only `region`'s pixels (None: all), sampled as `troupe render` samples it."""
    from troupe.backend.frame.adaptive import render_sampled

    return render_sampled(backend, scene_data, settings, noise_threshold=sampling.noise_threshold,
                          min_spp=sampling.min_samples, time_limit=sampling.time_limit, region=region, frame=frame,
                          steal=steal, on_tile=on_tile)


def worker_python() -> str:
    """The Python interpreter for actor processes: Blender's own, never the blender binary or a PATH shim."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    candidate = os.path.join(sys.prefix, "bin", version)
    return candidate if os.access(candidate, os.X_OK) else sys.executable


@contextlib.contextmanager
def _plain_main():
    """Blender's __main__ is the script or text block that started it ('<blender string>' in the interface), which
    a spawned process would try to run again and fail on; the actor processes need nothing from it."""
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def _check_reachable(address: str) -> None:
    """Fail at once, with the address in the message, where connecting would only time out much later."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=2.0):
            pass
    except ValueError:
        raise TroupeError(f"backend address {address!r} is not host:port or ray://host:port") from None
    except OSError as err:
        raise TroupeError(f"cannot reach the backend at {address}: {err.strerror or err}") from None


def camera_space(normals: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """World-space normals in the camera space of Cycles' Denoising Normal: x right, y up, z along the view."""
    axes = camera_to_world[:3, :3] / np.linalg.norm(camera_to_world[:3, :3], axis=0)
    return (normals @ axes * (1.0, 1.0, -1.0)).astype(np.float32)


@dataclass
class TileView:
    """What the render thread shows of one new tile: its rectangle's mean so far, as the engine's rasterizer
    holds it (the add-on sums nothing itself), and the frame's progress with it."""

    x0: int
    y0: int
    rgb: np.ndarray  # (h, w, 3) float32
    albedo: np.ndarray | None
    normal: np.ndarray | None
    paths: int  # the tile's paths (pixels × samples)
    rays: int  # the tile's rays
    seconds: float  # the actor's time tracing it
    alpha: np.ndarray | None = None  # (h, w) float32, a transparent film's


def tile_view(tile, rasterizer) -> TileView:
    """What a new tile changed, as the engine's rasterizer holds it (in the engine's thread)."""
    u = tile.unit
    return TileView(u.x0, u.y0, *rasterizer.tile_preview(u), u.paths, tile.rays, tile.seconds,
                    rasterizer.tile_alpha(u))


class Film:
    """The Blender render result as tiles arrive: each pixel shows the mean of its samples in so far.

    The result is `region` (x0, y0, x1, y1 of the frame, rows from the top; the whole `width` × `height` frame
    without one), as Blender sizes it for a Render Region. Tiles are drawn at most every DRAW_SECONDS, as one
    rectangle around all that changed: a redraw per tile would keep Blender's interface too busy to notice Esc.
    With `camera_to_world` given, the denoising passes (DENOISING_PASSES) are drawn with the image.
    """

    def __init__(self, engine, width: int, height: int, camera_to_world: np.ndarray | None = None,
                 region: tuple[int, int, int, int] | None = None):
        self.engine = engine
        self.region = (0, 0, width, height) if region is None else region
        x0, y0, x1, y1 = self.region
        self.width, self.height = x1 - x0, y1 - y0
        self.camera_to_world = camera_to_world
        self.rgb = np.zeros((self.height, self.width, 3), np.float32)
        self.alpha = np.ones((self.height, self.width), np.float32)  # a transparent film's tiles bring theirs
        self.features = None if camera_to_world is None else np.zeros((2, self.height, self.width, 3), np.float32)
        self._dirty: list[int] | None = None  # x0, y0, x1, y1 of what changed since the last draw, in the result
        self._drawn = 0.0

    def add(self, view: TileView) -> None:
        h, w = view.rgb.shape[:2]
        x0, y0 = view.x0 - self.region[0], view.y0 - self.region[1]
        x1, y1 = x0 + w, y0 + h
        self.rgb[y0:y1, x0:x1] = view.rgb
        if view.alpha is not None:
            self.alpha[y0:y1, x0:x1] = view.alpha
        if self.features is not None and view.albedo is not None:
            self.features[0, y0:y1, x0:x1] = view.albedo
            self.features[1, y0:y1, x0:x1] = view.normal
        d = self._dirty
        self._dirty = [x0, y0, x1, y1] if d is None else [min(d[0], x0), min(d[1], y0), max(d[2], x1), max(d[3], y1)]

    def draw(self, now: float) -> bool:
        """Show what changed, if the last draw is at least DRAW_SECONDS old; True if it drew."""
        if self._dirty is None or now - self._drawn < DRAW_SECONDS:
            return False
        self.flush()
        self._drawn = now
        return True

    def flush(self) -> None:
        """Show what changed since the last draw, now."""
        if self._dirty is None:
            return
        x0, y0, x1, y1 = self._dirty
        features = None if self.features is None else self.features[:, y0:y1, x0:x1]
        self._write(x0, y0, self.rgb[y0:y1, x0:x1], features)
        self._dirty = None

    def finish(self, result, denoise: bool = False) -> None:
        """The finished frame (a RenderResult), bitwise the backend's image; with `denoise`, Combined is that image
        denoised and the Noisy Image pass (NOISY_PASS) the backend's image."""
        x0, y0, x1, y1 = self.region
        rgb, albedo, normal = (None if a is None else a[y0:y1, x0:x1] for a in (result.image, result.albedo,
                                                                                 result.normal))
        noisy = None
        if denoise:
            from troupe.backend.frame.denoise import denoise as denoised

            rgb, noisy = denoised(rgb, albedo, normal), rgb
        if result.alpha is not None:
            self.alpha = result.alpha[y0:y1, x0:x1]
        self._write(0, 0, rgb, None if self.features is None else (albedo, normal), noisy)

    def _write(self, x0: int, y0: int, rgb: np.ndarray, features=None, noisy: np.ndarray | None = None) -> None:
        height, width = rgb.shape[:2]
        rgba = np.ones((height, width, 4), np.float32)
        # Blender's rows run bottom to top; the backend's top to bottom.
        rgba[..., :3] = rgb[::-1]
        rgba[..., 3] = self.alpha[y0:y0 + height, x0:x0 + width][::-1]  # premultiplied, as Blender holds Combined
        result = self.engine.begin_result(x0, self.height - y0 - height, width, height)
        try:
            passes = result.layers[0].passes
            _set_pixels(passes["Combined"], rgba)
            if noisy is not None:
                rgba = rgba.copy()
                rgba[..., :3] = noisy[::-1]
                _set_pixels(passes[NOISY_PASS[0]], rgba)
            if features is not None:
                albedo, normal = features
                normal = camera_space(normal, self.camera_to_world)
                for (name, *_), values in zip(DENOISING_PASSES, (normal, albedo)):
                    _set_pixels(passes[name], np.ascontiguousarray(values[::-1], np.float32))
        finally:
            self.engine.end_result(result)


def _set_pixels(render_pass, rgba: np.ndarray) -> None:
    # Blender 5 takes the pass's pixels as one flat sequence, Blender 3.4 as one row of channels per pixel.
    try:
        render_pass.rect.foreach_set(rgba.ravel())
    except TypeError:
        render_pass.rect.foreach_set(rgba.reshape(-1, rgba.shape[-1]))


def timecode(seconds: float) -> str:
    """Seconds as Blender writes a time in its render statistics: MM:SS.hh, or HH:MM:SS.hh from an hour."""
    hundredths = int(round(seconds * 100))
    minutes, hundredths = divmod(hundredths, 6000)
    hours, minutes = divmod(minutes, 60)
    text = f"{minutes:02d}:{hundredths // 100:02d}.{hundredths % 100:02d}"
    return f"{hours:02d}:{text}" if hours else text


class Progress:
    """Blender's progress bar and statistics line, as Cycles': samples done of the most a pixel gets (the mean over
    the rendered pixels, which adaptive sampling may stop short of the most), the time remaining, rays per second
    and actors. Blender shows the time elapsed before it ("Time:"), in the render window and in `blender -b`.

    The rate and the time remaining count from when the first tile began to be traced, as the time limit does
    (adaptive.AdaptiveSampler), not from the actors' loading of the scene. The time remaining is that of the samples
    left at the rate so far, within the time limit where one is set: with a noise threshold, where tiles stop
    early, it is the most the render can take."""

    def __init__(self, engine, spp: int, pixels: int, actors: int, time_limit: float = 0.0,
                 clock: Callable[[], float] = time.perf_counter):
        self.engine, self.spp, self.pixels, self.actors = engine, spp, pixels, actors
        self.time_limit, self._clock = time_limit, clock
        self.started: float | None = None
        self.paths = 0
        self.rays = 0

    def add(self, view: TileView) -> None:
        if self.started is None:
            self.started = self._clock() - view.seconds
        self.paths += view.paths
        self.rays += view.rays

    @property
    def samples(self) -> int:
        """Samples done, as a mean over the rendered pixels."""
        return self.paths // self.pixels

    def text(self) -> str:
        parts = [f"Sample {self.samples}/{self.spp}"]
        if self.started is not None:
            elapsed = max(self._clock() - self.started, 1e-9)
            remaining = (self.pixels * self.spp - self.paths) * elapsed / max(self.paths, 1)
            if self.time_limit:
                remaining = max(0.0, min(self.time_limit - elapsed, remaining))
            parts += [f"Remaining:{timecode(remaining)}", f"{self.rays / elapsed:,.0f} rays/s"]
        return "Troupe | " + " | ".join(parts + [f"{self.actors} actors"])

    def show(self) -> None:
        self.engine.update_progress(min(1.0, self.paths / (self.pixels * self.spp)))
        self.engine.update_stats("", self.text())


class FrameJob:
    """One frame rendered by the backend in a helper thread, `render(on_tile)` (see `render_frame`); what its tiles
    show waits in a queue for Blender's thread."""

    def __init__(self, backend, render: Callable):
        self.backend = backend
        self.tiles: queue.Queue = queue.Queue()
        self.result = None
        self.error: BaseException | None = None
        self.cancelled = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(render,), name="troupe-master", daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def join(self) -> None:
        self._thread.join()

    def cancel(self) -> None:
        """Stop the frame at once: the engine's render ends with RenderCancelled and stops its actors."""
        self.cancelled.set()
        self.backend.cancel()

    def take_tiles(self, timeout: float) -> list:
        """The tiles that arrived, waiting up to `timeout` seconds for the first."""
        try:
            tiles = [self.tiles.get(timeout=timeout)]
        except queue.Empty:
            return []
        while not self.tiles.empty():
            tiles.append(self.tiles.get_nowait())
        return tiles

    def _on_tile(self, tile, rasterizer) -> None:
        if self.cancelled.is_set():
            raise Cancelled()
        self.tiles.put(tile_view(tile, rasterizer))

    def _run(self, render) -> None:
        from troupe.backend.frame.master import RenderCancelled

        try:
            self.result = render(self._on_tile)
        except RenderCancelled:
            self.cancelled.set()
        except BaseException as err:  # noqa: BLE001 - handed to Blender's thread, which reports it
            self.error = err


def make_backend(config: BackendConfig):
    """A new, not yet started engine for `config` (the F12 session's and each rendered viewport's). Call it from
    Blender's main thread: the Remote backend checks Blender's online access first."""
    if config.kind == "REMOTE":
        _check_online_access()
        _check_reachable(config.address)
        try:
            from troupe.backend.engines.ray import RayEngine
        except ImportError as err:
            raise TroupeError(f"a remote backend needs Ray in Blender's Python ({err}): run "
                              "troupe blender install --cluster") from None
        return RayEngine(config.address, actors=config.actors or None)
    from troupe.backend.engines.local import LocalEngine

    return LocalEngine(actors=config.actors or None, niceness=ACTOR_NICENESS, python=worker_python())


def start_backend(backend) -> None:
    """Start an engine's actors from inside Blender (see `_plain_main`), from the thread that will render."""
    with _plain_main():
        backend.start()


class Session:
    """The backend between renders; one per Blender process (see `session()`)."""

    def __init__(self):
        self.backend = None
        self.config: BackendConfig | None = None
        self.last_result = None  # the last frame's RenderResult: its image, what it placed and reused

    def _backend(self, config: BackendConfig):
        if self.backend is not None and config == self.config:
            return self.backend
        self.close()
        self.backend = make_backend(config)
        self.config = config
        return self.backend

    def close(self) -> None:
        if self.backend is not None:
            self.backend.close()
        self.backend, self.config = None, None

    def render(self, engine, depsgraph) -> None:
        """Render the depsgraph's scene at its current frame into `engine`'s result. Raises TroupeError (and the
        export's and loader's errors) with a message for the user; returns quietly when the user cancels."""
        from troupe.backend.scene.usd_loader import load_stage

        scene = depsgraph.scene
        props = scene.troupe
        frame = scene.frame_current
        passes = bool(depsgraph.view_layer.troupe.denoising_store_passes)
        denoise = props.use_denoising
        if denoise:  # before any work, so that a missing package costs no export and no render
            from troupe.backend.frame.denoise import require_denoiser

            require_denoiser()
        settings = render_settings(scene, features=passes or denoise)
        region = render_region(scene, settings.width, settings.height)
        sampling = Sampling.of(scene)
        engine.update_stats("", "Troupe | Exporting the scene")
        exported = export_depsgraph(depsgraph)
        scene_data = load_stage(exported.stage, f"scene '{scene.name}' at frame {frame}")
        for warning in (*exported.warnings, *scene_data.warnings):
            engine.report({"WARNING"}, f"Troupe: {warning}")
        if engine.test_break():
            return
        engine.update_stats("", "Troupe | Starting the actors")
        backend = self._backend(BackendConfig(props.backend, props.actors, props.backend_address))
        start_backend(backend)
        if passes:  # the render result holds only Combined unless the engine adds its passes, as Cycles does
            for name, channels, chan_id, _ in DENOISING_PASSES:
                engine.add_pass(name, channels, chan_id, layer=depsgraph.view_layer.name)
        if denoise:
            engine.add_pass(*NOISY_PASS[:3], layer=depsgraph.view_layer.name)
        film = Film(engine, settings.width, settings.height, scene_data.camera.to_world if passes else None, region)
        steal, seed_frame = props.use_load_balancing, noise_frame(scene)  # read here: bpy is not for other threads
        job = FrameJob(backend, lambda on_tile: render_frame(backend, scene_data, settings, sampling, region=region,
                                                             steal=steal, frame=seed_frame, on_tile=on_tile))
        progress = Progress(engine, settings.spp, film.width * film.height, backend.actors, sampling.time_limit)
        job.start()
        while job.running or not job.tiles.empty():
            for view in job.take_tiles(POLL_SECONDS):
                film.add(view)
                progress.add(view)
            if film.draw(time.perf_counter()):
                progress.show()
            if engine.test_break() and not job.cancelled.is_set():
                job.cancel()
        job.join()
        if job.cancelled.is_set():
            return
        if job.error is not None:
            raise job.error
        if denoise:
            engine.update_stats("", "Troupe | Denoising")
        film.finish(job.result, denoise)
        self.last_result = job.result
        engine.update_progress(1.0)
        engine.update_stats("", f"Troupe | Sample {progress.samples}/{settings.spp} | {job.result.actors} actors "
                                f"| {job.result.seconds:.2f} s")


_session: Session | None = None


def session() -> Session:
    global _session
    if _session is None:
        _session = Session()
    return _session


def free() -> None:
    """Stop the backend's actors and forget the session (the next render starts a new one)."""
    global _session
    if _session is not None:
        _session.close()
        _session = None


atexit.register(free)
