"""Material and world previews through Blender's preview render (the job behind the Preview panels and the
thumbnails; `ID.asset_generate_preview` runs it without an interface): Troupe renders them with one warm engine,
with Cycles' alpha (Blender's preview floor is see-through to the camera), the material's colour, no actors started
per thumbnail, a superseded preview ended between rounds, and no actor left once Blender exits.
tests/test_blender_viewport_gui.py shows the same previews in Blender's window."""
from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from troupe.addon import preview  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


def generate_preview(datablock, engine: str = "TROUPE", seconds: float = 180) -> np.ndarray:
    """`datablock`'s preview image rendered by `engine`, as Blender keeps it: (h, w, 4) RGBA, rows from the
    bottom. Without an interface the job's end is never collected (bpy.app.is_job_running stays true), so the
    image is taken once it has pixels, Troupe's preview has ended (for a Troupe engine) and it has stayed the same
    for STEADY_SECONDS."""
    bpy.context.scene.render.engine = engine
    ended = _previews_ended()
    datablock.asset_mark()  # Blender renders an asset's preview on request
    datablock.asset_generate_preview()
    deadline = time.monotonic() + seconds
    last, steady_since = None, time.monotonic()
    while True:
        assert time.monotonic() < deadline, f"the preview of {datablock.name} is not done after {seconds} s"
        time.sleep(0.1)
        width, height = datablock.preview.image_size
        image = np.array(datablock.preview.image_pixels_float, np.float32).reshape(height, width, 4)
        if last is None or not np.array_equal(image, last):
            last, steady_since = image, time.monotonic()
        ready = image.any() and (_previews_ended() > ended or not engine.startswith("TROUPE"))
        if ready and time.monotonic() - steady_since >= STEADY_SECONDS:
            return image


STEADY_SECONDS = 1.0


def _previews_ended() -> int:
    stats = preview.preview().stats()
    return stats["finished"] + stats["superseded"] + stats["failed"]


def material(name: str, color) -> bpy.types.Material:
    made = bpy.data.materials.new(name)
    made.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    return made


def thirds(image: np.ndarray) -> np.ndarray:
    """The mean of each third-by-third region, (9, channels)."""
    h, w = image.shape[:2]
    return np.array([image[i * h // 3:(i + 1) * h // 3, j * w // 3:(j + 1) * w // 3].mean((0, 1))
                     for i in range(3) for j in range(3)])


def test_a_material_preview_is_troupes_with_cycles_alpha_and_the_materials_colour():
    before = preview.preview().stats()["finished"]
    red = generate_preview(material("Red", (0.8, 0.05, 0.05)))
    stats = preview.preview().stats()
    assert stats["finished"] == before + 1 and stats["failed"] == 0
    assert stats["last"]["samples"] == preview.PREVIEW_SAMPLES
    assert (stats["last"]["width"], stats["last"]["height"]) == red.shape[1::-1]
    cycles = generate_preview(material("Red for Cycles", (0.8, 0.05, 0.05)), engine="CYCLES")
    assert preview.preview().stats()["finished"] == before + 1  # Cycles' preview is Cycles' own
    # The preview floor is seen only by reflections and shadows, as in Cycles: the background is transparent.
    assert 0.2 < red[..., 3].mean() < 0.9
    assert np.abs(thirds(red)[:, 3] - thirds(cycles)[:, 3]).max() < 0.01
    sphere = red[..., 3] > 0.99
    r, g, b = red[sphere, :3].mean(0)
    assert r > 1.5 * g and r > 1.5 * b
    green = generate_preview(material("Green", (0.05, 0.8, 0.05)))
    r, g, b = green[green[..., 3] > 0.99, :3].mean(0)
    assert g > 1.5 * r and g > 1.5 * b  # the control: the material's own colour, not a fixed picture


def test_a_world_preview_is_troupes_and_shows_the_worlds_colour_as_cycles():
    world = bpy.data.worlds.new("Blue sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.1, 0.3, 0.8, 1.0)
    before = preview.preview().stats()["finished"]
    troupe = generate_preview(world)
    assert preview.preview().stats()["finished"] == before + 1
    cycles_world = bpy.data.worlds.new("Blue sky for Cycles")
    cycles_world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.1, 0.3, 0.8, 1.0)
    cycles = generate_preview(cycles_world, engine="CYCLES")
    assert np.abs(thirds(troupe) - thirds(cycles)).max() < 0.01
    assert troupe[..., 2].mean() > 1.5 * troupe[..., 0].mean()  # the world's blue, through the view transform


def actor_pids() -> list[int]:
    """This process's live multiprocessing children: the preview engine's actors (no other engine runs here)."""
    return sorted(p.pid for p in multiprocessing.active_children())


def test_previews_share_one_warm_engine_and_start_no_actors_per_thumbnail():
    generate_preview(material("First", (0.5, 0.5, 0.5)))
    first, actors = preview.preview().stats(), actor_pids()
    assert len(actors) == preview.PREVIEW_ACTORS
    for index in range(3):
        generate_preview(material(f"Thumbnail {index}", (0.2 * index, 0.5, 0.5)))
    later = preview.preview().stats()
    assert later["finished"] == first["finished"] + 3
    assert actor_pids() == actors and later["engines_made"] == first["engines_made"] == 1


class _SupersededAfterFirstPass:
    """The engine as the preview sees it, whose `test_break` turns true once the first pass is shown: the material
    changed again, as Blender then says."""

    def __init__(self, engine):
        self._engine, self.results = engine, 0

    def test_break(self):
        return self.results > 0

    def end_result(self, result):
        self._engine.end_result(result)
        self.results += 1

    def __getattr__(self, name):
        return getattr(self._engine, name)


class SupersededPreviewEngine(bpy.types.RenderEngine):
    """Troupe's preview with a material edited during its first pass (RenderEngine.test_break cannot be
    overridden)."""

    bl_idname = "TROUPE_SUPERSEDED_TEST"
    bl_label = "Troupe (superseded preview test)"
    bl_use_preview = True
    last = None

    def render(self, depsgraph):
        proxy = SupersededPreviewEngine.last = _SupersededAfterFirstPass(self)
        started = time.monotonic()
        preview.render(proxy, depsgraph)
        proxy.seconds = time.monotonic() - started


def test_a_superseded_preview_ends_between_rounds_and_keeps_the_actors():
    generate_preview(material("Warm up", (0.5, 0.5, 0.5)))
    before, actors = preview.preview().stats(), actor_pids()
    bpy.utils.register_class(SupersededPreviewEngine)
    try:
        generate_preview(material("Edited", (0.5, 0.2, 0.5)), engine=SupersededPreviewEngine.bl_idname)
    finally:
        bpy.utils.unregister_class(SupersededPreviewEngine)
    after = preview.preview().stats()
    assert SupersededPreviewEngine.last.results == 1  # the first pass was shown, and nothing after it
    assert after["superseded"] == before["superseded"] + 1 and after["finished"] == before["finished"]
    assert actor_pids() == actors  # ended between rounds: the actors were not stopped
    assert SupersededPreviewEngine.last.seconds < 5.0


QUIT_AFTER_A_PREVIEW = """
import multiprocessing, time, bpy, troupe.addon
from troupe.addon import preview
troupe.addon.register()
bpy.context.scene.render.engine = "TROUPE"
made = bpy.data.materials.new("Exit")
made.asset_mark()
made.asset_generate_preview()
while not preview.preview().stats()["finished"]:
    time.sleep(0.05)
print("PIDS", *(p.pid for p in multiprocessing.active_children()), flush=True)
"""


def test_no_preview_actor_outlives_blender(tmp_path):
    script = tmp_path / "quit.py"
    script.write_text(QUIT_AFTER_A_PREVIEW)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    pids = [int(p) for line in done.stdout.splitlines() if line.startswith("PIDS") for p in line.split()[1:]]
    assert len(pids) == preview.PREVIEW_ACTORS
    deadline = time.monotonic() + 5.0
    while any(os.path.exists(f"/proc/{pid}") for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(os.path.exists(f"/proc/{pid}") for pid in pids)

