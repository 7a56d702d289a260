"""Rendered viewport shading in the real Blender (Debian's 3.4.1) under Xvfb: the shading is offered for Troupe,
the viewport shows Troupe's image (against Solid shading and the F12 image's brightness), an edit made during the
session shows within 2 s without re-sending the geometry, rotating the view restarts accumulation, leaving Rendered
shading stops the actors and closing Blender leaves no process.

The startup script drives the interface from a timer: the test writes a command file, the script carries it out
and marks it done; another timer writes the viewport sessions' counters (ViewportSession.stats) and where the
camera frame lies on screen to viewport.json. Screenshots are kept in $TROUPE_TEST_ARTIFACTS.
"""
from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

# The binary test's fixtures (display, home, scene_file) and helpers: the same installed Blender and scene.
from test_blender_binary import (ARTIFACTS, Interface, actor_processes, display, home,  # noqa: F401
                                 processes_left_after_exit, read_rgb, render, scene_file)

pytestmark = pytest.mark.slow

# The end of a startup script that defines COMMANDS (name -> a function returning what to answer) and state():
# a timer carries out the commands the test writes (Viewport.command) and writes state() to viewport.json.
SERVE_COMMANDS = """
def mark(name, **data):
    with open(os.path.join(out, name + ".tmp"), "w") as f:
        json.dump({"time": time.time(), **data}, f)
    os.replace(os.path.join(out, name + ".tmp"), os.path.join(out, name))

def serve():
    if os.path.exists(os.path.join(out, "quit")):  # Interface.quit
        bpy.ops.wm.quit_blender()
        return None
    command_file = os.path.join(out, "command")
    if os.path.exists(command_file):
        with open(command_file) as f:
            name = f.read().strip()
        os.remove(command_file)
        mark("done-" + name, **COMMANDS[name]())
    mark("viewport.json", **state())
    return 0.05

bpy.app.timers.register(serve)
with open(os.path.join(out, "ready"), "w") as f:  # Interface.wait_for reads a time
    f.write(repr(time.time()))
"""

# The viewport's startup script: commands, the counters and the camera frame's place on screen.
VIEWPORT_STARTUP = """
import bpy, json, math, os, sys, time
from bpy_extras.view3d_utils import location_3d_to_region_2d
from mathutils import Quaternion
out = os.environ["TROUPE_GUI_OUT"]
viewport = sys.modules["troupe_render.viewport"]
scene = bpy.context.scene
scene.view_settings.view_transform = "Standard"  # the screen's sRGB is then the image's, as the F12 EXR is
scene.troupe.preview_samples = int(os.environ["TROUPE_GUI_SAMPLES"])
ball, lamp = bpy.data.objects["Sphere"], bpy.data.objects["Panel"]
material = bpy.data.materials.new("Ball")
material.use_nodes = True
principled = material.node_tree.nodes["Principled BSDF"]
principled.inputs["Base Color"].default_value = (0.8, 0.1, 0.1, 1.0)
ball.data.materials.append(material)
window = bpy.context.window_manager.windows[0]
area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
region = next(r for r in area.regions if r.type == "WINDOW")
space = area.spaces.active
space.overlay.show_overlays = False
space.show_gizmo = False
space.region_3d.view_perspective = "CAMERA"  # the viewport frames what F12 renders

def camera_frame():
    camera = scene.camera
    corners = [camera.matrix_world @ v for v in camera.data.view_frame(scene=scene)]
    points = [location_3d_to_region_2d(region, space.region_3d, c) for c in corners]
    if any(p is None for p in points):
        return None
    return [min(p.x for p in points), min(p.y for p in points), max(p.x for p in points), max(p.y for p in points)]

def sessions():
    return [s.stats() for s in viewport.sessions()]

def rendered():
    try:
        space.shading.type = "RENDERED"
        return {"offered": space.shading.type == "RENDERED"}
    except TypeError as err:  # Blender offers Rendered only for an engine that draws the viewport
        return {"offered": False, "error": str(err)}

def change():
    stats = sessions()
    principled.inputs["Base Color"].default_value = (0.1, 0.8, 0.1, 1.0)
    lamp.location.z -= 1.0
    return {"scene_version": stats[0]["scene_version"] if stats else None}

def recolour():  # the ball's colour alone, green and red in turn (for benchmarks/viewport.py)
    stats = sessions()
    colour = principled.inputs["Base Color"].default_value
    principled.inputs["Base Color"].default_value = (0.1, 0.8, 0.1, 1.0) if colour[0] > 0.5 else (0.8, 0.1, 0.1, 1.0)
    return {"scene_version": stats[0]["scene_version"] if stats else None}

def rotate():
    r3d = space.region_3d
    r3d.view_perspective = "PERSP"
    r3d.view_rotation = Quaternion((0, 0, 1), math.radians(20)) @ r3d.view_rotation
    return {}

def solid():
    space.shading.type = "SOLID"
    return {}

COMMANDS = {"rendered": rendered, "change": change, "recolour": recolour, "rotate": rotate, "solid": solid}

def state():
    return {"sessions": sessions(), "frame": camera_frame(),
            "region": [region.x, region.y, region.width, region.height], "window": [window.width, window.height]}
""" + SERVE_COMMANDS


class Viewport(Interface):
    """Blender's interface with the viewport startup script: commands, counters and screenshots of the frame."""

    def __init__(self, home, scene_file, display, out, samples, startup: str = VIEWPORT_STARTUP):
        """`startup`: a script that serves commands and writes its state to viewport.json as VIEWPORT_STARTUP."""
        super().__init__(home, scene_file, display, out, samples, startup=startup,
                         args=("-p", "0", "0", "960", "600"))

    def command(self, name: str, seconds: float = 30) -> dict:
        """Have the startup script carry out `name`; what it answers, with the time it did."""
        (self.out / f"done-{name}").unlink(missing_ok=True)  # an earlier answer to the same command
        (self.out / "command").write_text(name)
        deadline = time.monotonic() + seconds
        while not (self.out / f"done-{name}").exists():
            assert self.process.poll() is None, f"Blender exited: {(self.out / 'blender.log').read_text()[-3000:]}"
            assert time.monotonic() < deadline, f"'{name}' not done after {seconds} s"
            time.sleep(0.05)
        return json.loads((self.out / f"done-{name}").read_text())

    def state(self) -> dict:
        return json.loads((self.out / "viewport.json").read_text())

    def wait_until(self, condition, seconds: float, what: str) -> dict:
        deadline = time.monotonic() + seconds
        while True:
            assert self.process.poll() is None, f"Blender exited: {(self.out / 'blender.log').read_text()[-3000:]}"
            state = self.state() if (self.out / "viewport.json").exists() else None  # None: not written yet
            if state is not None and condition(state):
                return state
            assert time.monotonic() < deadline, f"no {what} after {seconds} s: {json.dumps(state)[-2000:]}"
            time.sleep(0.05)

    def frame_pixels(self, path: Path, state: dict) -> np.ndarray:
        """A screenshot of Blender's window, kept at `path`: its pixels inside the camera frame (the inner 80 %),
        as linear RGB from the screen's sRGB."""
        window = self.xdotool("search", "--sync", "--onlyvisible", "--name", r"^Blender").split()[0]
        path.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["import", "-window", window, str(path)], env={"DISPLAY": self.display, "PATH": "/usr/bin"},
                       check=True, timeout=60)
        pixels = subprocess.run(["convert", str(path), "-depth", "8", "rgb:-"], capture_output=True, check=True,
                                timeout=60).stdout
        width, height = state["window"]
        screen = np.frombuffer(pixels, np.uint8).reshape(height, width, 3) / 255.0
        region_x, region_y = state["region"][:2]
        x0, y0, x1, y1 = state["frame"]
        inset_x, inset_y = (x1 - x0) * 0.1, (y1 - y0) * 0.1
        # Blender's coordinates run from the bottom left; the screenshot's rows from the top.
        columns = slice(int(region_x + x0 + inset_x), int(region_x + x1 - inset_x))
        rows = slice(int(height - (region_y + y1 - inset_y)), int(height - (region_y + y0 + inset_y)))
        srgb = screen[rows, columns]
        return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)


def drawn(state: dict) -> dict | None:
    """What the viewport session last drew (ViewportSession.stats()["drawn"]), if there is a session."""
    sessions = state["sessions"]
    return sessions[0]["drawn"] if sessions else None


def green_over_red(pixels: np.ndarray) -> float:
    return float(pixels[..., 1].mean() / pixels[..., 0].mean())


def test_rendered_viewport_shows_troupe_and_follows_edits_and_the_view(home, scene_file, display, tmp_path):
    samples = 8
    f12 = render(home, scene_file, tmp_path, "-f", "1")
    assert f12.returncode == 0, f12.stdout + f12.stderr
    f12_image = read_rgb(tmp_path / "out" / "frame_0001.exr")
    gui = Viewport(home, scene_file, display, tmp_path, samples)
    try:
        # The window takes its size (-p) after the startup script ran; then the camera frame is where it stays.
        state = gui.wait_until(lambda s: s["window"] == [960, 600] and s["frame"] is not None and
                               s["frame"][2] - s["frame"][0] > 100, 20, "camera frame in the sized window")
        time.sleep(1.0)  # Solid shading drawn at that size
        solid = gui.frame_pixels(ARTIFACTS / "viewport-solid.png", state)

        assert gui.command("rendered")["offered"]
        state = gui.wait_until(lambda s: (drawn(s) or {}).get("samples") == samples, 90, "finished viewport image")
        session = state["sessions"][0]
        assert session["engine"] == "LocalEngine" and session["exports"] == 1 and not session["render_error"]
        assert drawn(state)["width"] == state["region"][2] and drawn(state)["height"] == state["region"][3]
        shown = gui.frame_pixels(ARTIFACTS / "viewport-rendered.png", state)
        assert shown.shape == solid.shape
        assert np.abs(shown - solid).mean() > 0.05  # not the Solid shading
        # As bright as the F12 image of the same camera (the screen holds values up to 1).
        assert shown.mean() == pytest.approx(np.clip(f12_image, 0, 1).mean(), rel=0.15)

        before = gui.command("change")  # the ball turns green and the light comes down
        changed = gui.wait_until(lambda s: (drawn(s) or {}).get("scene_version", 0) > before["scene_version"],
                                 10, "image of the edited scene")
        assert drawn(changed)["time"] - before["time"] < 2.0
        changed = gui.wait_until(lambda s: drawn(s)["samples"] == samples and
                                 drawn(s)["generation"] == s["sessions"][0]["generation"], 60, "finished image")
        session = changed["sessions"][0]
        assert session["placed"]["geometry"] == 1 and set(session["last_placed"]) <= {"materials", "lights"}
        green = gui.frame_pixels(ARTIFACTS / "viewport-edited.png", changed)
        assert green_over_red(green) > 1.1 * green_over_red(shown)  # the ball turned from red to green

        gui.command("rotate")
        rotated = gui.wait_until(lambda s: drawn(s)["generation"] > session["generation"] and
                                 drawn(s)["samples"] == samples, 60, "image of the rotated view")
        new = rotated["sessions"][0]
        first_pass = next(p for p in new["passes"] if p["generation"] == drawn(rotated)["generation"])
        assert first_pass["samples"] == 1 and first_pass["width"] < drawn(rotated)["width"]  # restarted, low-res
        assert new["exports"] == session["exports"] and new["last_placed"] == ["camera"]

        assert actor_processes(home)
        gui.command("solid")  # Blender frees the viewport's engine: its actors exit
        deadline = time.monotonic() + 10
        while actor_processes(home) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert actor_processes(home) == [] and gui.state()["sessions"] == []
    finally:
        closed = gui.quit()
    assert closed
    assert processes_left_after_exit(home) == []
