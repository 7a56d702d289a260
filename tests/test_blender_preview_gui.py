"""Previews in the real Blender (Debian's 3.4.1) under Xvfb: with Troupe as the engine, the Material tab's Preview
panel shows the preview sphere rendered by Troupe (its preview session's count of finished previews grows, and
the screenshot of the Properties editor shows the material's red sphere), as do the light's and the world's Preview
panels; one warm engine serves them all, and closing Blender leaves no process. Screenshots are kept in
$TROUPE_TEST_ARTIFACTS."""
from __future__ import annotations

import time

import numpy as np
import pytest

from test_blender_binary import ARTIFACTS, display, home, processes_left_after_exit, scene_file  # noqa: F401
from test_blender_viewport_gui import SERVE_COMMANDS, Viewport

pytestmark = pytest.mark.slow

# Commands that show each preview, and the state the test waits on: the preview session's counters and where
# the Properties editor is on screen. The Preview panels are closed by default, as Cycles' are; the script opens
# them as a user's click on their header would, and scrolls down to them.
PREVIEW_STARTUP = """
import bpy, json, os, sys, time
out = os.environ["TROUPE_GUI_OUT"]
preview = sys.modules["troupe_render.preview"]
scene = bpy.context.scene
ball, lamp = bpy.data.objects["Sphere"], bpy.data.objects["Panel"]
material = bpy.data.materials.new("Red ball")
material.use_nodes = True
material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.05, 0.05, 1.0)
ball.data.materials.append(material)
scene.world = bpy.data.worlds.new("Blue world")
scene.world.use_nodes = True
scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.1, 0.3, 0.8, 1.0)
for panel in (bpy.types.MATERIAL_PT_preview, bpy.types.DATA_PT_preview, bpy.types.TROUPE_WORLD_PT_preview):
    bpy.utils.unregister_class(panel)  # registered again, open: it is then the tab's last panel
    panel.bl_options = set()
    bpy.utils.register_class(panel)
window = bpy.context.window_manager.windows[0]
# The 3D viewport's area becomes a Properties editor: there the panels have room for the Preview.
properties = next(a for a in window.screen.areas if a.type == "VIEW_3D")
properties.type = "PROPERTIES"

def show(obj, context):
    for other in bpy.context.view_layer.objects:
        other.select_set(other is obj)
    bpy.context.view_layer.objects.active = obj
    properties.spaces.active.context = context
    scrolling[0] = time.time() + 6.0  # to the tab's end, where the Preview panel is
    return {"finished": preview.preview().stats()["finished"]}

scrolling = [0.0]

def scroll():
    region = next(r for r in properties.regions if r.type == "WINDOW")
    with bpy.context.temp_override(window=window, area=properties, region=region):
        bpy.ops.view2d.scroll_down(deltax=0, deltay=2000)

COMMANDS = {"material": lambda: show(ball, "MATERIAL"), "light": lambda: show(lamp, "DATA"),
            "world": lambda: show(ball, "WORLD")}

def state():
    if time.time() < scrolling[0]:
        scroll()
    return {"preview": preview.preview().stats(), "scrolling": time.time() < scrolling[0],
            "region": [properties.x, properties.y, properties.width, properties.height],
            "frame": [0, 0, properties.width, properties.height], "window": [window.width, window.height]}
""" + SERVE_COMMANDS


def shows_a_new_preview(before: int):
    """Whether the state shows a preview finished after `before` of at least a panel's size (not a thumbnail)."""
    def condition(state):
        stats = state["preview"]
        return stats["finished"] > before and stats["last"]["width"] >= 64 and not state["scrolling"]
    return condition


def test_the_preview_panels_show_troupes_previews_from_one_warm_engine(home, scene_file, display, tmp_path):
    gui = Viewport(home, scene_file, display, tmp_path, samples=8, startup=PREVIEW_STARTUP)
    try:
        gui.wait_until(lambda s: s["window"] == [960, 600], 20, "the sized window")
        shown = {}
        for command in ("material", "light", "world"):
            before = gui.command(command)["finished"]
            try:
                state = gui.wait_until(shows_a_new_preview(before), 60, f"a finished {command} preview")
            except AssertionError:
                gui.screenshot(ARTIFACTS / f"preview-{command}-missing.png")  # what the window showed instead
                raise
            time.sleep(1.0)  # Blender draws the finished preview in its panel
            shown[command] = (state, gui.frame_pixels(ARTIFACTS / f"preview-{command}.png", state))
        stats = gui.state()["preview"]
    finally:
        closed = gui.quit()
    assert closed
    assert processes_left_after_exit(home) == []
    assert stats["failed"] == 0 and stats["engines_made"] == 1  # one warm engine for every preview
    pixels = shown["material"][1]
    red = (pixels[..., 0] > 0.15) & (pixels[..., 0] > 3 * pixels[..., 1]) & (pixels[..., 0] > 3 * pixels[..., 2])
    assert red.sum() > 400, "no red preview sphere in the Properties editor"
    world = shown["world"][1]
    blue = (world[..., 2] > 0.3) & (world[..., 2] > 2 * world[..., 0])
    assert blue.sum() > 400, "no blue world preview in the Properties editor"
