"""Material, world and light previews: the Properties editor's Preview panels and the thumbnails of materials,
worlds and lights, rendered by Troupe as Cycles renders them.

Blender renders a preview by calling the engine's `render` with `is_preview` set, on a job thread, with a depsgraph
of its own preview scene (a sphere, a cube or a shader ball on a floor, its lights and world, the size of the
panel or the icon). One warm local engine of PREVIEW_ACTORS actors serves every preview, one at a time: its actors
start with the first preview and stay, so a thumbnail costs its export and its samples, never a troupe's start.
Each preview is progressive: passes of 1, 2, 4 … PREVIEW_SAMPLES samples a pixel (ProgressivePasses), each shown
as it completes; Blender's `test_break` (the material changed again, the panel closed, Esc) ends it between two
small rounds without stopping the actors. The engine stops when the add-on is disabled and when Blender quits.
"""
from __future__ import annotations

import atexit
import sys
import threading
import time
from dataclasses import replace

PREVIEW_SAMPLES = 16  # Cycles' previews converge over a few seconds; a thumbnail needs few samples
PREVIEW_ACTORS = 2  # a thumbnail of 128² pixels is 16 tiles: more actors would mostly wait
ROUND_PATHS = 1 << 14  # the most paths of one round: how long a superseded preview keeps the actors
IMPORT_WAIT_SECONDS = 120.0  # the most a preview waits for the main thread to import the engine (see register)

# Set once the engine's modules (numba and llvmlite with them) are imported: see register().
_engine_imported = threading.Event()


class PreviewSession:
    """The warm engine behind every preview, and what it rendered (`stats`), for tests and benchmarks."""

    def __init__(self):
        self.backend = None
        self.lock = threading.Lock()  # Blender may run several preview jobs at once; the engine takes one
        self.counters = {"previews": 0, "finished": 0, "superseded": 0, "failed": 0, "engines_made": 0}
        self.last: dict | None = None  # the last finished preview: its size, samples, time and mean colour
        self._reported: set[str] = set()

    def render(self, engine, depsgraph) -> None:
        _engine_imported.wait(IMPORT_WAIT_SECONDS)
        with self.lock:
            self.counters["previews"] += 1
            try:
                self._render(engine, depsgraph)
            except Exception as err:  # noqa: BLE001 - a preview's failure is said once on the console, not raised
                from .session import failure_message

                self.counters["failed"] += 1
                message = failure_message(err, print_traceback=str(err) not in self._reported)
                if message not in self._reported:
                    self._reported.add(message)
                    print(f"Troupe: a preview failed: {message}", file=sys.stderr)

    def _render(self, engine, depsgraph) -> None:
        from troupe.backend.scene.usd_loader import load_stage

        from .export import export_depsgraph
        from .session import Film, render_settings, start_backend, tile_view
        from .viewport import ProgressivePasses, pass_targets

        started = time.perf_counter()
        scene = depsgraph.scene
        # The preview scene's own Troupe settings are the defaults: only its size and its film are Blender's.
        settings = replace(render_settings(scene), spp=PREVIEW_SAMPLES)
        # A preview's warnings (the preview scene's floor, an unsupported node) would be said for every thumbnail.
        scene_data = load_stage(export_depsgraph(depsgraph).stage, f"the preview of '{scene.name}'")
        if engine.test_break():
            return self._superseded()
        backend = self._engine()
        start_backend(backend)
        film = Film(engine, settings.width, settings.height)

        def on_pass(rasterizer, samples):
            film.flush()

        planner = ProgressivePasses(settings, pass_targets(settings.spp), round_paths=ROUND_PATHS,
                                    superseded=engine.test_break, on_pass=on_pass)
        backend.render(scene_data, settings, planner=planner,
                       on_tile=lambda tile, rasterizer: film.add(tile_view(tile, rasterizer)))
        if planner.passes < len(planner.targets):
            return self._superseded()
        self.counters["finished"] += 1
        self.last = {"width": settings.width, "height": settings.height, "samples": settings.spp,
                     "seconds": time.perf_counter() - started, "mean": [float(v) for v in film.rgb.mean((0, 1))],
                     "alpha": float(film.alpha.mean()), "id": scene.name}

    def _superseded(self) -> None:
        self.counters["superseded"] += 1

    def _engine(self):
        if self.backend is None:
            from .session import BackendConfig, make_backend

            self.backend = make_backend(BackendConfig("LOCAL", PREVIEW_ACTORS, ""))
            self.counters["engines_made"] += 1
        return self.backend

    def stats(self) -> dict:
        return {**self.counters, "last": self.last}

    def close(self) -> None:
        with self.lock:
            if self.backend is not None:
                self.backend.close()
            self.backend = None


_preview: PreviewSession | None = None


def preview() -> PreviewSession:
    global _preview
    if _preview is None:
        _preview = PreviewSession()
    return _preview


def render(engine, depsgraph) -> None:
    preview().render(engine, depsgraph)


def _import_engine() -> None:
    try:
        import troupe.backend.engines.local  # noqa: F401 - imported for its side effect: numba is loaded
        from numba.core.registry import cpu_target

        # numba imports more of itself (its string and character types) when it first loads or compiles a
        # function; on the preview's job thread that import crashed Blender 3.4 under Xvfb too (SIGSEGV in
        # unmarshalling numba.cpython.unicode, loading the cached kernel for the first preview).
        cpu_target.target_context.refresh()
    finally:
        _engine_imported.set()  # a failed import is the preview's to report


def register() -> None:
    """Have Blender's main thread import the engine soon after the add-on is enabled: a preview runs on a job
    thread, and numba's first import there (it initialises LLVM) crashed Blender 3.4 under Xvfb, whose software
    OpenGL runs its own LLVM on the main thread at the same time. Without an interface nothing draws, and a job
    thread imports it itself."""
    import bpy

    if bpy.app.background:
        _engine_imported.set()
    else:
        bpy.app.timers.register(_import_engine, first_interval=0.0, persistent=True)  # kept when a file loads


def free() -> None:
    """Stop the previews' actors (the next preview starts them again)."""
    global _preview
    if _preview is not None:
        _preview.close()
        _preview = None


atexit.register(free)
