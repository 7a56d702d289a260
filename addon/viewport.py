"""Rendered viewport shading: a session of actors per 3D viewport, rendering progressive passes in a thread.

Blender calls `view_update` when the depsgraph changed and `view_draw` whenever the viewport is drawn, both on
its main thread. One ViewportSession per engine instance (Blender makes one per viewport in Rendered shading and
frees it when the shading changes or the viewport closes) holds:

- the scene: the first `view_update` exports the depsgraph (export_depsgraph, load_stage); later ones export again
  only when `depsgraph.updates` names something the image shows (`update_kinds`: geometry, transforms, materials,
  lights, the world), never for a selection. The engine then sends only the array groups whose content hash
  changed (RenderResult.placed / .reused), so a moved light sends the lights and nothing else;
- the view: `view_draw` reads the region's matrices and size (`ViewState`); when they change, accumulation
  restarts with a camera built from them (`camera_from_view`), which is all that is sent again;
- a ViewportRenderer: a thread that owns the engine (LocalEngine or RayEngine, the same interface) and renders
  each request first at a low resolution (`resolution_dividers`: while the user navigates, only these cheap
  passes run), then at full resolution in passes of 1, 2, 4 … samples a pixel up to the viewport samples
  (`pass_targets`), in rounds of a frame session (ProgressivePasses, a RoundPlanner): the sample
  ranges of a pixel follow each other in a fixed order, so each pass's image is a pure function of the scene,
  the view and its samples, for any number of actors.

The engine cannot stop a frame without stopping its actors (`cancel`), so a restart waits for the round in
progress to end, and rounds are kept small (ROUND_PATHS) for that. Only `tag_redraw` is called from the render
thread, under a lock that `stop()` takes before it returns, so a freed engine is never touched; the thread reads
no bpy data. The image is drawn as a half-float texture between `bind_display_space_shader` and
`unbind_display_space_shader`: the values are scene-linear, and Blender applies the scene's view transform, so
the viewport matches F12. A session stops (its actors exit) when its engine is freed (`free`, from the engine's
`__del__`), when another file is loaded, when the add-on is disabled and when Blender quits (`free_all`).
"""
from __future__ import annotations

import atexit
import threading
import time
import traceback
import weakref
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

HALF_MAX = 65504.0  # the largest finite half float: the texture is RGBA16F
# The most paths of one round: a restart waits for the round in progress (about 0.07 s on two cores).
ROUND_PATHS = 1 << 16
# How often a pass still coming in is shown: each time the whole image goes into the texture and the viewport is
# redrawn, which under Xvfb's software OpenGL took most of a core at ten a second, slowing the actors fivefold.
REDRAW_SECONDS = 0.5
# An orthographic view is traced by a pinhole this many times its film's half extent away: the rays then diverge
# by under 0.1 %, which no viewport pixel shows, and the tracer needs no second projection.
ORTHO_DISTANCE = 1000.0
NORMAL_NOISE = 1e-6  # how far two evaluations of an unchanged mesh's unit normals can differ (see steady_normals)
TILE = 32  # pixels on a side, as F12's tiles

# depsgraph.updates' ID types and what each changes in the image.
_KIND_OF_ID = {"MATERIAL": "material", "NODETREE": "material", "IMAGE": "material", "TEXTURE": "material",
               "LIGHT": "light", "WORLD": "world", "CAMERA": "camera", "SCENE": "scene", "COLLECTION": "geometry",
               "MESH": "geometry"}
_ID_CLASSES = (("Object", "OBJECT"), ("Mesh", "MESH"), ("Material", "MATERIAL"), ("NodeTree", "NODETREE"),
               ("Light", "LIGHT"), ("World", "WORLD"), ("Camera", "CAMERA"), ("Scene", "SCENE"),
               ("Image", "IMAGE"), ("Texture", "TEXTURE"), ("Collection", "COLLECTION"))
# Types a selection never tags (it tags OBJECT and SCENE as types, without flags on any update).
_TAGGED_TYPES = ("MATERIAL", "NODETREE", "IMAGE", "LIGHT", "WORLD", "MESH")


def update_kinds(depsgraph) -> set[str]:
    """What a depsgraph's updates change in the image: a set of "geometry", "transform", "material", "light",
    "world", "camera" (the scene camera's data or object: `view_draw` sees what the view shows of it), "scene"
    (a flagged change of the scene itself) and "other". Empty for selection-only updates: selecting or making an
    object active tags only the scene (and objects as a type) with none of the geometry, transform or shading
    flags, and an update without flags changes nothing the image shows. A material edit can be missing from
    `depsgraph.updates` (seen in bpy 5.0.1) while its ID type is tagged, so the types that only the image
    depends on are asked for too."""
    kinds = set()
    for update in depsgraph.updates:
        flags = update.is_updated_geometry, update.is_updated_transform, update.is_updated_shading
        if not any(flags):  # a selection, an active object, a setting of the scene
            continue
        id_type = _id_type(update.id)
        if id_type == "OBJECT":
            if update.id.type == "CAMERA":
                kinds.add("camera")
                continue
            for flag, kind in zip(flags, ("geometry", "transform", "material")):
                if flag:
                    kinds.add(kind)
            continue
        kinds.add(_KIND_OF_ID.get(id_type, "other"))
    for id_type in _TAGGED_TYPES:
        if depsgraph.id_type_updated(id_type):
            kinds.add(_KIND_OF_ID[id_type])
    return kinds


def _id_type(datablock) -> str:
    """An ID's type as `ID.id_type` names it ("OTHER" for the types not named here); Blender 3.4's IDs have no
    `id_type`, so there it is found from the ID's class."""
    id_type = getattr(datablock, "id_type", None)
    if id_type:
        return id_type
    import bpy

    for class_name, id_type in _ID_CLASSES:
        if isinstance(datablock, getattr(bpy.types, class_name)):
            return id_type
    return "OTHER"


def needs_export(kinds: set[str]) -> bool:
    """Whether the scene must be exported again: the view (and with it the scene camera) is the camera group."""
    return bool(kinds - {"camera"})


def camera_from_view(view_matrix, window_matrix, perspective: bool, width: int, height: int):
    """A Troupe Camera that shows what a 3D viewport region shows: `view_matrix` (world to view) and
    `window_matrix` (view to clip space, OpenGL's convention, which already holds the lens, the region's aspect
    and, looking through a camera, its zoom and offset within the region). Views look down -Z with +Y up, as a
    UsdGeom.Camera does. An orthographic view becomes a distant pinhole (ORTHO_DISTANCE)."""
    from troupe.backend.scene.scene_data import Camera

    view = np.asarray(view_matrix, np.float64).reshape(4, 4)
    window = np.asarray(window_matrix, np.float64).reshape(4, 4)
    to_world = np.linalg.inv(view)
    if perspective:
        # x_ndc = P00 · x / -z − P02, so the film at distance 1 spans ±1 / P00 around P02 / P00.
        near, far = window[2, 3] / (window[2, 2] - 1.0), window[2, 3] / (window[2, 2] + 1.0)
        return Camera(to_world=to_world, tan_half_x=1.0 / window[0, 0], tan_half_y=1.0 / window[1, 1],
                      shift_x=window[0, 2] / window[0, 0], shift_y=window[1, 2] / window[1, 1],
                      near=max(near, 1e-6), far=far, resolution=(width, height))
    half_x, half_y = 1.0 / window[0, 0], 1.0 / window[1, 1]
    centre_x, centre_y = -window[0, 3] / window[0, 0], -window[1, 3] / window[1, 1]
    near, far = (window[2, 3] + 1.0) / window[2, 2], (window[2, 3] - 1.0) / window[2, 2]
    distance = ORTHO_DISTANCE * max(half_x, half_y)
    to_world = to_world @ np.array([[1, 0, 0, centre_x], [0, 1, 0, centre_y], [0, 0, 1, distance], [0, 0, 0, 1]],
                                   np.float64)
    return Camera(to_world=to_world, tan_half_x=half_x / distance, tan_half_y=half_y / distance,
                  near=max(distance + near, 1e-6), far=distance + far, resolution=(width, height))


def pass_targets(spp: int) -> list[int]:
    """The samples a pixel has after each pass: 1, 2, 4 … doubling, and `spp` last."""
    targets = [1]
    while targets[-1] < spp:
        targets.append(min(spp, 2 * targets[-1]))
    return targets


def resolution_dividers(width: int, height: int, start_resolution: int, pixel_size: int) -> list[int]:
    """The dividers of the region's size for a request's passes, the last one the full-resolution one
    (`pixel_size`, Blender's preview pixel size): first the power of two that brings the larger side to at most
    `start_resolution` pixels (Cycles' start resolution; 0: none), then a quarter of it at a time."""
    dividers = [pixel_size]
    if start_resolution > 0:
        divider = pixel_size
        while max(width, height) / divider > start_resolution:
            divider *= 2
        while divider > pixel_size:
            dividers.insert(-1, divider)
            divider //= 4
    return dividers


def steady_normals(previous, scene):
    """`scene` with `previous`'s normals where they differ only in their last bits (1e-6 at most): Blender
    computes smooth normals on several threads, so two evaluations of an unchanged mesh can differ by an ulp,
    which would change the geometry's hash and have every actor receive the geometry and rebuild its BVH."""
    old, new = previous.normals, scene.normals
    if old is new or old.shape != new.shape or not np.array_equal(previous.triangles, scene.triangles):
        return scene
    if np.abs(old - new).max(initial=0.0) > NORMAL_NOISE:
        return scene
    return replace(scene, normals=old)


def display_rgba(rgb: np.ndarray, region: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """A (h, w, 3) image as the texture's (h, w, 4) RGBA, rows from the bottom as OpenGL's, values clamped to what
    a half float holds (a firefly above 65504 would become infinity) and never NaN. With a render `region` (x0, y0,
    x1, y1, rows from the top), the pixels outside it are transparent black: the viewport shows through there."""
    rgba = np.ones((*rgb.shape[:2], 4), np.float32)
    rgba[..., :3] = np.nan_to_num(rgb[::-1], nan=0.0, posinf=HALF_MAX, neginf=0.0).clip(0.0, HALF_MAX)
    if region is not None:
        x0, y0, x1, y1 = region
        inside = np.zeros(rgb.shape[:2], bool)
        inside[y0:y1, x0:x1] = True
        rgba[~inside[::-1]] = 0.0
    return rgba


def border_pixels(border: tuple, width: int, height: int) -> tuple[int, int, int, int] | None:
    """A render border, fractions (x0, y0, x1, y1) of the view with rows from the top, as the pixels of a
    `width` × `height` image (at least one); None without a border."""
    if not border:
        return None
    x0, y0, x1, y1 = (int(round(f * size)) for f, size in zip(border, (width, height, width, height)))
    x0, y0 = min(max(x0, 0), width - 1), min(max(y0, 0), height - 1)
    return x0, y0, min(max(x1, x0 + 1), width), min(max(y1, y0 + 1), height)


def resized(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """`image` brought to width × height by taking the nearest pixel: the last pass stays on screen, blocky,
    while the next one's tiles replace it."""
    rows = (np.arange(height) * image.shape[0]) // height
    columns = (np.arange(width) * image.shape[1]) // width
    return image[rows][:, columns]


class ProgressivePasses:
    """The rounds of one frame session: pass k gives every tile its samples [targets[k - 1], targets[k]), in
    rounds of at most `round_paths` paths (whole units of a tile and at most SAMPLES_PER_UNIT samples, as F12's;
    at least one unit), so that a restart waits for no more than one small round. A RoundPlanner (see
    adaptive.AdaptiveSampler). `next_round` ends the frame early, with no units, once `superseded()`;
    `on_pass(rasterizer, samples)` runs in the render's thread as each pass is complete."""

    def __init__(self, settings, targets: list[int], *, tile: int = TILE, frame: int = 0,
                 round_paths: int = ROUND_PATHS, superseded: Callable[[], bool] = lambda: False,
                 on_pass: Callable[[object, int], None] = lambda rasterizer, samples: None,
                 noise_threshold: float | None = None, min_samples: int = 1, time_limit: float = 0.0,
                 clock: Callable[[], float] = time.perf_counter, region: tuple[int, int, int, int] | None = None):
        from troupe.backend.frame.adaptive import region_tiles
        from troupe.backend.frame.master import SAMPLES_PER_UNIT

        self.settings, self.targets, self.tile, self.frame = settings, targets, tile, frame
        self.round_paths, self.step = round_paths, SAMPLES_PER_UNIT
        self.superseded, self.on_pass = superseded, on_pass
        self.noise_threshold, self.min_samples = noise_threshold, min_samples
        self.time_limit, self._clock, self._started = time_limit, clock, clock()
        # The tiles still sampled (clipped to a render `region`): with a noise threshold, those whose error is
        # above it (see _converged).
        self.tiles = region_tiles(settings, region, tile)
        self.converged: list[tuple[int, int, int, int]] = []
        self.passes = 0  # passes complete
        self._pending: list = []  # the current pass's units not issued yet
        self._issued = 0  # passes whose units were all issued
        self._floor: float | None = None

    def first_round(self):
        return self._round()

    def next_round(self, rasterizer):
        if not self._pending:  # the round that just ended completed a pass
            self.passes += 1
            samples = self.targets[self.passes - 1]
            if self.noise_threshold is not None and samples >= max(2, self.min_samples):
                self._converged(rasterizer, samples)
            self.on_pass(rasterizer, samples)
            if self.passes == len(self.targets) or not self.tiles:
                return []
        if self.time_limit and self._clock() - self._started >= self.time_limit:
            return []
        return [] if self.superseded() else self._round()

    def _converged(self, rasterizer, samples: int) -> None:
        """Stop the tiles whose relative error, estimated from their two half-buffers as `troupe render
        --noise-threshold` estimates it (adaptive.relative_error, with the first estimate's mean as the floor), is
        at most the threshold."""
        from troupe.backend.frame.adaptive import relative_error

        sums = {rect: rasterizer.tile_sums(rect) for rect in self.tiles}
        if self._floor is None:
            total = sum(float(even.sum() + odd.sum()) for even, odd, _, _ in sums.values())
            pixels = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in self.tiles) * 3
            self._floor = max(total / pixels / samples, np.finfo(np.float64).tiny)
        still = [rect for rect in self.tiles if relative_error(*sums[rect][:3], self._floor) > self.noise_threshold]
        self.converged += [rect for rect in self.tiles if rect not in still]
        self.tiles = still

    def result(self, rasterizer) -> None:
        """What the engine's RenderResult.adaptive holds: nothing, the passes are uniform."""
        return None

    def _round(self):
        if not self._pending:
            self._pending = self._pass_units(self._issued)
            self._issued += 1
        units, paths = [], 0
        while self._pending and (not units or paths + self._paths(self._pending[0]) <= self.round_paths):
            unit = self._pending.pop(0)
            units.append(unit)
            paths += self._paths(unit)
        return units

    def _pass_units(self, index: int):
        from troupe.backend.render.work import WorkUnit

        s0, s1 = (self.targets[index - 1] if index else 0), self.targets[index]
        # Ranges cut on F12's grid of SAMPLES_PER_UNIT samples.
        cuts = sorted({s0, s1, *range(-(-s0 // self.step) * self.step, s1, self.step)})
        return [WorkUnit(0, self.frame, x0, y0, x1, y1, a, b) for x0, y0, x1, y1 in self.tiles
                for a, b in zip(cuts, cuts[1:])]

    @staticmethod
    def _paths(unit) -> int:
        return (unit.x1 - unit.x0) * (unit.y1 - unit.y0) * (unit.s1 - unit.s0)


@dataclass(frozen=True)
class ViewState:
    """What a 3D viewport region shows: its size and matrices (flattened, so that states compare exactly)."""

    width: int
    height: int
    view_matrix: tuple
    window_matrix: tuple
    perspective: bool
    camera_zoom_offset: tuple = ()  # looking through the camera: its frame's zoom and offset in the region
    border: tuple = ()  # a render region: fractions (x0, y0, x1, y1) of the view, rows from the top; () for none

    @classmethod
    def of(cls, context) -> ViewState:
        region, data = context.region, context.region_data
        through_camera = data.view_perspective == "CAMERA"
        return cls(region.width, region.height, tuple(v for row in data.view_matrix for v in row),
                   tuple(v for row in data.window_matrix for v in row), bool(data.is_perspective),
                   (data.view_camera_zoom, *data.view_camera_offset) if through_camera else (),
                   view_border(context, through_camera))

    def camera(self, width: int, height: int):
        return camera_from_view(self.view_matrix, self.window_matrix, self.perspective, width, height)


def view_border(context, through_camera: bool) -> tuple:
    """The viewport's render region as Cycles takes it: looking through the camera, the scene's Render Region
    (Output › Format) within the camera's frame; otherwise the 3D view's own (View › Render Region, Ctrl B).
    Fractions (x0, y0, x1, y1) of the view with rows from the top, or () for none."""
    region, space = context.region, context.space_data
    if through_camera:
        render = context.scene.render
        frame = camera_frame(context) if render.use_border else None
        if frame is None:
            return ()
        fx0, fy0, fx1, fy1 = frame
        x0, x1 = fx0 + render.border_min_x * (fx1 - fx0), fx0 + render.border_max_x * (fx1 - fx0)
        bottom, top = fy0 + render.border_min_y * (fy1 - fy0), fy0 + render.border_max_y * (fy1 - fy0)
    elif getattr(space, "use_render_border", False):
        x0, x1 = space.render_border_min_x * region.width, space.render_border_max_x * region.width
        bottom, top = space.render_border_min_y * region.height, space.render_border_max_y * region.height
    else:
        return ()
    return x0 / region.width, 1.0 - top / region.height, x1 / region.width, 1.0 - bottom / region.height


def camera_frame(context) -> tuple[float, float, float, float] | None:
    """Where the scene camera's frame lies in the 3D view, in the region's pixels from its bottom left."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    scene, camera = context.scene, context.scene.camera
    if camera is None:
        return None
    corners = [camera.matrix_world @ v for v in camera.data.view_frame(scene=scene)]
    points = [location_3d_to_region_2d(context.region, context.region_data, c) for c in corners]
    if any(p is None for p in points):
        return None
    return min(p.x for p in points), min(p.y for p in points), max(p.x for p in points), max(p.y for p in points)


@dataclass(frozen=True)
class ViewportOptions:
    """The scene's settings that the viewport's image depends on, read on the main thread."""

    settings: object  # RenderSettings; its size and samples are the viewport's own
    samples: int
    start_resolution: int
    pixel_size: int
    noise_threshold: float | None = None  # a tile's relative error at which its passes stop (None: off)
    min_samples: int = 1  # the samples of every pixel before the noise threshold is checked
    time_limit: float = 0.0  # seconds of full-resolution passes (0: none)
    denoise: bool = False  # each full-resolution pass denoised (the settings then gather the features)


@dataclass
class ViewportImage:
    """One image for the viewport: its pixels as the texture takes them, and what they show."""

    rgba: np.ndarray  # (h, w, 4) float32, rows from the bottom
    samples: int  # samples every pixel has at least: those of the frame's last whole pass (0 before the first)
    generation: int  # the request it belongs to: one per restart of accumulation
    scene_version: int  # the export it shows
    made: float  # time.time() when it was made


@dataclass
class _Request:
    scene: object  # SceneData
    scene_version: int
    view: ViewState
    options: ViewportOptions
    generation: int


class ViewportRenderer:
    """The engine of one viewport and the thread that renders with it. The main thread sets the scene, the view
    and the options; each change restarts accumulation (a new generation); `latest()` is the newest image.
    `redraw()` is called from the thread whenever a new image is there, never after `stop()` returned."""

    def __init__(self, backend, redraw: Callable[[], None], round_paths: int = ROUND_PATHS, start=None):
        self.backend, self.redraw, self.round_paths = backend, redraw, round_paths
        self.start_backend = start or (lambda backend: backend.start())
        self.error: BaseException | None = None
        self.counters = {"restarts": 0, "renders": 0, "passes": 0}
        self.placed: dict[str, int] = {}  # array group -> the renders that sent it
        self.last_placed: list[str] = []  # the groups sent for the current request (since the last restart)
        self.passes: list[dict] = []  # the last passes completed: generation, scene version, size, samples, time
        self._scene, self._scene_version, self._view, self._options = None, 0, None, None
        self._generation = 0
        self._latest: ViewportImage | None = None
        self._changed = threading.Condition()
        self._stopped = False
        self._redraw_lock = threading.Lock()  # held while redraw() runs; stop() takes it to end them
        self._thread = threading.Thread(target=self._run, name="troupe-viewport", daemon=True)
        self._thread.start()

    # --- the main thread's side ---
    def set_scene(self, scene, version: int) -> None:
        with self._changed:
            self._scene, self._scene_version = scene, version
            self._restart()

    def set_view(self, view: ViewState) -> None:
        with self._changed:
            if view != self._view:
                self._view = view
                self._restart()

    def set_options(self, options: ViewportOptions) -> None:
        with self._changed:
            if options != self._options:
                self._options = options
                self._restart()

    def latest(self) -> ViewportImage | None:
        return self._latest

    @property
    def generation(self) -> int:
        return self._generation

    def stop(self) -> None:
        """Stop rendering and the engine's actors; no redraw() runs once this returns."""
        with self._redraw_lock:
            with self._changed:
                self._stopped = True
                self._changed.notify_all()
        self.backend.cancel()  # the round in progress ends now, not after its tiles
        self._thread.join(30.0)
        self.backend.close()

    def _restart(self) -> None:
        self._generation += 1
        self.counters["restarts"] += 1
        self._changed.notify_all()

    # --- the render thread ---
    def _superseded(self, generation: int) -> bool:
        return self._stopped or self._generation != generation

    def _next_request(self, done: int) -> _Request | None:
        with self._changed:
            while not self._stopped and (self._generation == done or None in (self._scene, self._view,
                                                                                self._options)):
                self._changed.wait()
            if self._stopped:
                return None
            return _Request(self._scene, self._scene_version, self._view, self._options, self._generation)

    def _run(self) -> None:
        from troupe.backend.frame.master import RenderCancelled

        done = 0
        try:
            self.start_backend(self.backend)  # the actors start while the main thread exports the scene
        except Exception as err:  # noqa: BLE001 - shown in the viewport; each request tries again
            traceback.print_exc()
            self.error = err
        while (request := self._next_request(done)) is not None:
            done = request.generation
            try:
                self.start_backend(self.backend)
                self._render(request)
                self.error = None
            except RenderCancelled:
                pass  # stop() cancelled it
            except Exception as err:  # noqa: BLE001 - shown in the viewport; the next change tries again
                if not self._stopped:
                    traceback.print_exc()
                    self.error = err
                    self._show(None)

    def _render(self, request: _Request) -> None:
        view, options = request.view, request.options
        self.last_placed = []
        for divider in resolution_dividers(view.width, view.height, options.start_resolution, options.pixel_size):
            if self._superseded(request.generation):
                return
            width, height = max(1, view.width // divider), max(1, view.height // divider)
            full = divider == options.pixel_size
            settings = replace(options.settings, width=width, height=height,
                               spp=options.samples if full else 1)
            self._render_frame(request, settings, pass_targets(settings.spp), options if full else None)

    def _render_frame(self, request: _Request, settings, targets: list[int],
                      full: ViewportOptions | None = None) -> None:
        """One frame session at one resolution: its passes, as ProgressivePasses plans them; at full resolution
        (`full`, the options), with its noise threshold, time limit and denoising."""
        latest = self._latest
        film = np.zeros((settings.height, settings.width, 3), np.float32)
        if latest is not None:  # the last image, enlarged, until this pass's tiles replace it
            film[:] = resized(latest.rgba[::-1, :, :3], settings.width, settings.height)
        denoise = full is not None and full.denoise
        features = np.zeros((2, *film.shape), np.float32) if denoise else None  # albedo, normal
        shown, complete = [time.perf_counter()], [0]  # when the film was last shown; its last whole pass

        def on_tile(tile, rasterizer):
            if self._superseded(request.generation):
                return
            u = tile.unit
            rgb, albedo, normal = rasterizer.tile_preview(u)
            film[u.y0:u.y1, u.x0:u.x1] = rgb
            if features is not None:
                features[0, u.y0:u.y1, u.x0:u.x1], features[1, u.y0:u.y1, u.x0:u.x1] = albedo, normal
            if time.perf_counter() - shown[0] >= REDRAW_SECONDS:
                shown[0] = time.perf_counter()
                self._publish(request, film, complete[0])

        def on_pass(rasterizer, samples):
            if self._superseded(request.generation):
                return
            complete[0] = samples
            if samples != targets[-1]:  # the last is shown once the render returned what it sent
                self._pass_done(request, settings, film, samples, features)

        scene = replace(request.scene, camera=request.view.camera(settings.width, settings.height))
        region = border_pixels(request.view.border, settings.width, settings.height)
        limits = {} if full is None else {"noise_threshold": full.noise_threshold, "min_samples": full.min_samples,
                                          "time_limit": full.time_limit}
        planner = ProgressivePasses(settings, targets, round_paths=self.round_paths,
                                    superseded=lambda: self._superseded(request.generation), on_pass=on_pass,
                                    region=region, **limits)
        self.counters["renders"] += 1
        result = self.backend.render(scene, settings, planner=planner, on_tile=on_tile)
        self.last_placed = sorted({*self.last_placed, *result.placed})
        for group in result.placed:
            self.placed[group] = self.placed.get(group, 0) + 1
        if self._superseded(request.generation):
            return
        if complete[0] == targets[-1]:
            self._pass_done(request, settings, film, complete[0], features)
        else:  # stopped early by the time limit (a pass's tiles in so far) or the noise threshold
            self._publish(request, film, complete[0])

    def _pass_done(self, request: _Request, settings, film: np.ndarray, samples: int,
                   features: np.ndarray | None = None) -> None:
        """A whole pass: counted, listed among the last passes and shown (denoised, given the `features`)."""
        self.counters["passes"] += 1
        self.passes = [*self.passes[-15:], {"generation": request.generation, "scene_version": request.scene_version,
                                            "width": settings.width, "height": settings.height, "samples": samples,
                                            "time": time.time(), "denoised": features is not None}]
        if features is not None:
            from troupe.backend.frame.denoise import denoise

            self.counters["denoised"] = self.counters.get("denoised", 0) + 1
            film = denoise(film, features[0], features[1])
        self._publish(request, film, samples)

    def _publish(self, request: _Request, film: np.ndarray, samples: int) -> None:
        region = border_pixels(request.view.border, film.shape[1], film.shape[0])
        self._show(ViewportImage(display_rgba(film, region), samples, request.generation, request.scene_version,
                                 time.time()))

    def _show(self, image: ViewportImage | None) -> None:
        if image is not None:
            self._latest = image
        with self._redraw_lock:
            if not self._stopped:
                self.redraw()


# --- Blender's side: one session per engine instance ----------------------------------------------------------
def viewport_options(scene, context) -> ViewportOptions:
    """The scene's viewport settings: Troupe's render settings with its viewport samples and start resolution,
    and Blender's preview pixel size (Automatic: the interface's pixel size, 2 on a high-DPI display)."""
    from .session import render_settings

    props, pixel_size = scene.troupe, scene.render.preview_pixel_size
    pixels = context.preferences.system.pixel_size if pixel_size == "AUTO" else int(pixel_size)
    denoise = props.use_preview_denoising
    # The viewport draws an opaque image: a transparent film would leave the world black there, not see-through.
    settings = replace(render_settings(scene, features=denoise), film_transparent=False)
    threshold = props.preview_adaptive_threshold if props.use_preview_adaptive_sampling else None
    return ViewportOptions(settings, props.preview_samples, props.preview_start_resolution, max(1, int(round(pixels))),
                           threshold, props.preview_adaptive_min_samples, props.preview_time_limit, denoise)


class ViewportSession:
    """One rendered viewport: its scene export, its ViewportRenderer and its texture; `free()` stops it all."""

    def __init__(self, engine):
        engine_ref = weakref.ref(engine)

        def redraw():  # from the render thread, under the renderer's lock: see ViewportRenderer.stop
            engine = engine_ref()
            if engine is not None:
                engine.tag_redraw()

        self._redraw = redraw
        self.renderer: ViewportRenderer | None = None
        self.config = None  # the BackendConfig the renderer's engine was made for
        self.options: ViewportOptions | None = None
        self.scene_data = None
        self.scene_version = 0
        self.exports = 0
        self.export_seconds = 0.0  # how long the last export and load took, on Blender's main thread
        self.error: str | None = None  # a failure to export or to make the engine, shown until one succeeds
        self.drawn: dict | None = None  # what view_draw last put into the texture, and when
        self._warned: set[str] = set()
        self._texture = None
        self._texture_image: ViewportImage | None = None
        self._status = ""
        _sessions.add(self)

    def view_update(self, engine, context, depsgraph) -> None:
        from .session import BackendConfig, make_backend, start_backend

        scene = depsgraph.scene
        props = scene.troupe
        config = BackendConfig(props.backend, props.actors, props.backend_address)
        if self.renderer is None or config != self.config:
            self._stop_renderer()
            self.config = config
            try:
                backend = make_backend(config)
            except Exception as err:  # noqa: BLE001 - e.g. an unreachable cluster: said in the viewport
                self.error = _caught(err)
                self.config = None  # the next update tries again
                engine.tag_redraw()
                return
            self.error = None
            self.renderer = ViewportRenderer(backend, self._redraw, start=start_backend)
            if self.scene_data is not None:
                self.renderer.set_scene(self.scene_data, self.scene_version)
        if self.scene_data is None or needs_export(update_kinds(depsgraph)):
            self._export(engine, depsgraph)
        self.options = viewport_options(scene, context)
        self.renderer.set_options(self.options)

    def _export(self, engine, depsgraph) -> None:
        from troupe.backend.scene.usd_loader import load_stage

        from .export import export_depsgraph

        started = time.perf_counter()
        try:
            exported = export_depsgraph(depsgraph)
            scene_data = load_stage(exported.stage, f"scene '{depsgraph.scene.name}' in the viewport")
        except Exception as err:  # noqa: BLE001 - shown in the viewport; the next change exports again
            self.error = _caught(err)
            engine.tag_redraw()
            return
        self.error = None
        if self.scene_data is not None:
            scene_data = steady_normals(self.scene_data, scene_data)
        for warning in (*exported.warnings, *scene_data.warnings):
            if warning not in self._warned:  # each once: the viewport exports again after every edit
                self._warned.add(warning)
                engine.report({"WARNING"}, f"Troupe: {warning}")
        self.scene_data, self.scene_version, self.exports = scene_data, self.scene_version + 1, self.exports + 1
        self.renderer.set_scene(scene_data, self.scene_version)
        self.export_seconds = time.perf_counter() - started

    def view_draw(self, engine, context, depsgraph) -> None:
        if self.renderer is None:
            engine.update_stats("", self.status(None))
            return
        self.renderer.set_view(ViewState.of(context))
        image = self.renderer.latest()
        if image is not None:
            self._draw(engine, depsgraph.scene, context.region, image)
        status = self.status(image)
        if status != self._status:
            self._status = status
            engine.update_stats("", status)

    def status(self, image: ViewportImage | None) -> str:
        """The line the viewport shows in its corner, as Cycles' "Sample 12/32"."""
        renderer = self.renderer
        if self.error or renderer is None or renderer.error:
            return f"Troupe: {self.error or _message(renderer.error)}"
        if image is None or image.generation != renderer.generation:
            return "Troupe | Rendering"
        return f"Troupe | Sample {image.samples}/{self.options.samples}"

    def _draw(self, engine, scene, region, image: ViewportImage) -> None:
        import gpu
        from gpu_extras.presets import draw_texture_2d

        if image is not self._texture_image:
            height, width = image.rgba.shape[:2]
            pixels = gpu.types.Buffer("FLOAT", width * height * 4, image.rgba.ravel())
            self._texture = gpu.types.GPUTexture((width, height), format="RGBA16F", data=pixels)
            self._texture_image = image
            self.drawn = {"generation": image.generation, "scene_version": image.scene_version,
                          "samples": image.samples, "width": width, "height": height, "made": image.made,
                          "time": time.time()}
        gpu.state.blend_set("ALPHA_PREMULT")
        engine.bind_display_space_shader(scene)
        draw_texture_2d(self._texture, (0, 0), region.width, region.height)
        engine.unbind_display_space_shader()
        gpu.state.blend_set("NONE")

    def stats(self) -> dict:
        """What the session did, for tests and benchmarks: exports, restarts, renders, passes, the array groups
        sent (group -> renders that sent it), the last passes and the last image drawn."""
        renderer = self.renderer
        return {"exports": self.exports, "scene_version": self.scene_version, "error": self.error,
                "export_seconds": self.export_seconds,
                "triangles": 0 if self.scene_data is None else len(self.scene_data.triangles),
                "render_error": None if renderer is None or renderer.error is None else str(renderer.error),
                "generation": 0 if renderer is None else renderer.generation,
                **({} if renderer is None else renderer.counters),
                "placed": {} if renderer is None else dict(renderer.placed),
                "last_placed": [] if renderer is None else list(renderer.last_placed),
                "passes": [] if renderer is None else list(renderer.passes), "drawn": self.drawn,
                "engine": None if renderer is None else type(renderer.backend).__name__}

    def _stop_renderer(self) -> None:
        if self.renderer is not None:
            self.renderer.stop()
            self.renderer = None

    def free(self) -> None:
        """Stop rendering: the actors exit, the texture goes."""
        self._stop_renderer()
        self._texture = self._texture_image = None
        _sessions.discard(self)


def _message(err: BaseException | None) -> str:
    """What the viewport says of a failure it showed before."""
    from .session import failure_message

    return "not started" if err is None else failure_message(err, print_traceback=False)


def _caught(err: BaseException) -> str:
    """What the viewport says of a failure just caught (an unexpected one's traceback goes to the console)."""
    from .session import failure_message

    return failure_message(err)


_SESSION_ATTRIBUTE = "troupe_viewport"
_sessions: weakref.WeakSet = weakref.WeakSet()


def _session_of(engine) -> ViewportSession:
    session = getattr(engine, _SESSION_ATTRIBUTE, None)
    if session is None:
        session = ViewportSession(engine)
        setattr(engine, _SESSION_ATTRIBUTE, session)
    return session


def view_update(engine, context, depsgraph) -> None:
    _session_of(engine).view_update(engine, context, depsgraph)


def view_draw(engine, context, depsgraph) -> None:
    _session_of(engine).view_draw(engine, context, depsgraph)


def free(engine) -> None:
    """The engine instance is being freed (its viewport closed or left Rendered shading): stop its session."""
    try:
        session = getattr(engine, _SESSION_ATTRIBUTE, None)
    except ReferenceError:  # Blender freed the engine's data first; free_all finds the session
        session = None
    if session is not None:
        session.free()


def sessions() -> list[ViewportSession]:
    """The viewport sessions running now."""
    return list(_sessions)


def free_all(*args) -> None:
    """Stop every viewport session: another file is loaded, the add-on is disabled or Blender quits."""
    for session in list(_sessions):
        session.free()


def register() -> None:
    import bpy

    if _free_on_load not in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.append(bpy.app.handlers.persistent(_free_on_load))


def unregister() -> None:
    import bpy

    if _free_on_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_free_on_load)
    free_all()


def _free_on_load(*args) -> None:
    free_all()


atexit.register(free_all)
