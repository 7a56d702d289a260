"""The real Blender binary (Debian's `blender`), after `troupe blender install` under a fresh HOME: `blender -b`
renders a frame and an animation, and in the interface (under Xvfb, driven by xdotool) F12 renders and Esc stops.

A screenshot of the interface after F12 is kept in $TROUPE_TEST_ARTIFACTS (default out/test-artifacts/).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

OpenEXR = pytest.importorskip("OpenEXR")

BLENDER = shutil.which("blender")
TROUPE = Path(sys.executable).with_name("troupe")
REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(os.environ.get("TROUPE_TEST_ARTIFACTS", REPO / "out" / "test-artifacts"))

pytestmark = [pytest.mark.slow, pytest.mark.skipif(BLENDER is None, reason="no blender executable on PATH")]

# A scene built by Blender itself, with Troupe's own settings: that they exist proves the add-on is enabled.
MAKE_SCENE = """
import bpy, math, sys
bpy.ops.wm.read_homefile(use_empty=True)
scene = bpy.context.scene
bpy.ops.mesh.primitive_plane_add(size=10)
bpy.ops.mesh.primitive_uv_sphere_add(radius=1, location=(0, 0, 1))
bpy.ops.object.shade_smooth()
ball = bpy.context.object
ball.modifiers.new("Subdivision", "SUBSURF")
ball.keyframe_insert("location", frame=1)
ball.location = (1.5, 0, 1.5)
ball.keyframe_insert("location", frame=3)
light = bpy.data.lights.new("Panel", "AREA")
light.energy, light.size = 300, 2
lamp = bpy.data.objects.new("Panel", light)
lamp.location = (0, 0, 4)
scene.collection.objects.link(lamp)
camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
camera.location, camera.rotation_euler = (0, -8, 3), (math.radians(75), 0, 0)
scene.collection.objects.link(camera)
scene.camera = camera
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 48, 100
scene.frame_start, scene.frame_end = 1, 3
scene.render.engine = "TROUPE"
scene.troupe.samples, scene.troupe.actors = 16, 2
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[-1])
"""

# Run in the interface: handlers mark the render's start, end and cancel in files (with the time), the image is
# saved when it completes, and a file named "quit" closes Blender the way a user would.
GUI_STARTUP = """
import bpy, os, time
out = os.environ["TROUPE_GUI_OUT"]
def mark(name):
    with open(os.path.join(out, name), "w") as f:
        f.write(repr(time.time()))
def complete(scene, *args):
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.data.images["Render Result"].save_render(os.path.join(out, "render.exr"))
    mark("complete")
bpy.app.handlers.render_init.append(lambda scene, *args: mark("started"))
bpy.app.handlers.render_complete.append(complete)
bpy.app.handlers.render_cancel.append(lambda scene, *args: mark("cancelled"))
bpy.context.scene.troupe.samples = int(os.environ["TROUPE_GUI_SAMPLES"])
def quit_when_asked():
    if os.path.exists(os.path.join(out, "quit")):
        bpy.ops.wm.quit_blender()
    return 0.2
bpy.app.timers.register(quit_when_asked)
mark("ready")
"""


def blender_env(home: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_USER_", "XDG_CONFIG_HOME"))}
    # The wheels are downloaded once, into the usual cache, not once per fresh HOME.
    env.setdefault("PIP_CACHE_DIR", str(Path.home() / ".cache" / "pip"))
    env["HOME"] = str(home)
    env.update(extra)
    return env


def actor_processes(home: Path, marker: str = "multiprocessing.spawn") -> list[str]:
    """Live processes started under `home` whose command line holds `marker`: by default the actor processes;
    "multiprocessing" also counts the resource tracker that lives as long as Blender does."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as environ:
                if f"HOME={home}".encode() not in environ.read().split(b"\0"):
                    continue
            with open(f"/proc/{pid}/stat") as stat:
                if stat.read().rsplit(")", 1)[1].split()[0] == "Z":
                    continue
            with open(f"/proc/{pid}/cmdline", "rb") as cmdline:
                command = cmdline.read().replace(b"\0", b" ").decode()
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if marker in command:
            found.append(command)
    return found


def processes_left_after_exit(home: Path, grace: float = 5.0) -> list[str]:
    """`actor_processes(home, "multiprocessing")` once they have had `grace` seconds to go: the resource tracker
    leaves only after it reads the end of its pipe from the exited Blender, and cleans up what it tracked."""
    deadline = time.monotonic() + grace
    while (left := actor_processes(home, "multiprocessing")) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def read_rgb(path: Path) -> np.ndarray:
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        return np.array((channels.get("RGBA") or channels["RGB"]).pixels[..., :3], np.float32)


@pytest.fixture(scope="module")
def home(tmp_path_factory) -> Path:
    home = tmp_path_factory.mktemp("home")
    install_troupe(home)
    return home


@pytest.fixture(scope="module")
def scene_file(home, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("scene")
    (folder / "make_scene.py").write_text(MAKE_SCENE)
    path = folder / "scene.blend"
    done = subprocess.run([BLENDER, "-b", "--python-exit-code", "1", "--python", str(folder / "make_scene.py"),
                           "--", str(path)], env=blender_env(home), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and path.is_file(), done.stdout + done.stderr
    return path


def render(home, scene_file, tmp_path, *frames) -> subprocess.CompletedProcess:
    return subprocess.run([BLENDER, "-b", str(scene_file), "-E", "TROUPE", "-o", str(tmp_path / "out" / "frame_####"),
                           "-F", "OPEN_EXR", *frames], env=blender_env(home), capture_output=True, text=True,
                          timeout=600)


def test_install_enables_troupe_for_the_next_plain_blender_start(home):
    done = subprocess.run([BLENDER, "-b", "--python-expr",
                           "import bpy; print('ENGINES', sorted(getattr(e, 'bl_idname', '') for e in "
                           "bpy.types.RenderEngine.__subclasses__()))"],
                          env=blender_env(home), capture_output=True, text=True, timeout=300)
    assert "'TROUPE'" in next(line for line in done.stdout.splitlines() if line.startswith("ENGINES"))


def test_blender_b_renders_one_frame(home, scene_file, tmp_path):
    done = render(home, scene_file, tmp_path, "-f", "1")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Troupe: " not in done.stdout.replace("Troupe | ", "")  # no error or warning report
    image = read_rgb(tmp_path / "out" / "frame_0001.exr")
    assert image.shape == (48, 64, 3) and np.isfinite(image).all() and image.mean() > 0.05
    assert actor_processes(home) == []


# The scene above with an image texture on its floor, read through a UV map: what a host that never rendered
# compiles nothing different for, and renders on its first try.
TEXTURE_THE_FLOOR = """
import bpy, sys
image = bpy.data.images.new("Chequer", 8, 8)
image.pixels = [v for i in range(64) for v in ((1.0, 0.2, 0.1, 1.0) if (i // 8 + i % 8) % 2 else (0.1, 0.3, 1.0, 1.0))]
image.filepath_raw = sys.argv[-1].replace(".blend", ".png")
image.file_format = "PNG"
image.save()
material = bpy.data.materials.new("Floor")
material.use_nodes = True
nodes = material.node_tree.nodes
texture = nodes.new("ShaderNodeTexImage")
texture.image = image
material.node_tree.links.new(texture.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
bpy.data.objects["Plane"].data.materials.append(material)
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[-1])
"""


def test_blender_b_renders_a_textured_scene_on_its_first_try_with_an_empty_kernel_cache(home, scene_file, tmp_path):
    (tmp_path / "texture.py").write_text(TEXTURE_THE_FLOOR)
    textured = tmp_path / "textured.blend"
    done = subprocess.run([BLENDER, "-b", str(scene_file), "--python-exit-code", "1", "--python",
                           str(tmp_path / "texture.py"), "--", str(textured)], env=blender_env(home),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and textured.is_file(), done.stdout + done.stderr
    kernels = tmp_path / "kernels"
    done = subprocess.run([BLENDER, "-b", str(textured), "-E", "TROUPE", "-o", str(tmp_path / "out" / "frame_####"),
                           "-F", "OPEN_EXR", "-f", "1"], env=blender_env(home, TROUPE_KERNEL_CACHE=str(kernels)),
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    image = read_rgb(tmp_path / "out" / "frame_0001.exr")
    floor = image[32:]  # the chequer shows: red squares and blue ones
    assert np.isfinite(image).all() and (floor[..., 0] > 2 * floor[..., 2]).any() and \
        (floor[..., 2] > 2 * floor[..., 0]).any()
    assert [p.name for p in kernels.rglob("*.nbc") if ".2.nbc" in p.name] == []  # one signature
    assert any(kernels.rglob(".warm-*")) and actor_processes(home) == []


def test_blender_b_renders_three_frames_of_an_animation(home, scene_file, tmp_path):
    done = render(home, scene_file, tmp_path, "-a")
    assert done.returncode == 0, done.stdout + done.stderr
    frames = [read_rgb(tmp_path / "out" / f"frame_{n:04d}.exr") for n in (1, 2, 3)]
    for image in frames:
        assert np.isfinite(image).all() and image.mean() > 0.05
    # The ball moves right between frames 1 and 3: the centre of its silhouette against the black sky (the top
    # rows, above the floor's horizon) moves from the middle column to the right.
    def ball_column(image):
        sky = image[:18].mean(axis=-1)
        return (sky * np.arange(image.shape[1])).sum() / sky.sum()
    assert ball_column(frames[0]) == pytest.approx(31.5, abs=2.0)
    assert ball_column(frames[2]) > ball_column(frames[0]) + 4.0
    assert actor_processes(home) == []


# --- the interface -------------------------------------------------------------------------------------------
@contextlib.contextmanager
def virtual_display():
    """An Xvfb display of 1280 × 800 pixels for the time of the block: its name, such as ":90"."""
    number = next(n for n in range(90, 200) if not os.path.exists(f"/tmp/.X11-unix/X{n}"))
    server = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while not os.path.exists(f"/tmp/.X11-unix/X{number}"):
            assert time.monotonic() < deadline and server.poll() is None, "Xvfb did not start"
            time.sleep(0.1)
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(10)


def install_troupe(home: Path) -> None:
    """`troupe blender install` for the Blender on PATH, under `home`."""
    done = subprocess.run([str(TROUPE), "blender", "install", "--blender", BLENDER], env=blender_env(home),
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "enabled in Blender" in done.stdout


@pytest.fixture(scope="module")
def display():
    if not (shutil.which("Xvfb") and shutil.which("xdotool") and shutil.which("import")):
        pytest.skip("needs Xvfb, xdotool and ImageMagick's import")
    with virtual_display() as name:
        yield name


class Interface:
    """Blender's interface on the Xvfb display, with the startup script's marks in `out`."""

    def __init__(self, home, scene_file, display, out, samples, startup: str = GUI_STARTUP, args=()):
        """`startup`: the script Blender runs (it marks "ready"); `args`: more of Blender's arguments."""
        self.display, self.out = display, out
        (out / "startup.py").write_text(startup)
        # Blender writes its quit.blend to the temporary folder: keep it in the test's own.
        env = blender_env(home, DISPLAY=display, TROUPE_GUI_OUT=str(out), TROUPE_GUI_SAMPLES=str(samples),
                          TMPDIR=str(out), TEMP=str(out), TMP=str(out))
        self.log = open(out / "blender.log", "w")
        self.process = subprocess.Popen([BLENDER, *args, str(scene_file), "--python", str(out / "startup.py")],
                                        env=env, stdout=self.log, stderr=subprocess.STDOUT)
        self.wait_for("ready", 120)

    def wait_for(self, mark, seconds) -> float:
        deadline = time.monotonic() + seconds
        while not (self.out / mark).exists():
            assert self.process.poll() is None, f"Blender exited: {(self.out / 'blender.log').read_text()[-3000:]}"
            assert time.monotonic() < deadline, f"no '{mark}' after {seconds} s"
            time.sleep(0.05)
        time.sleep(0.05)  # the mark's time is written just after the file appears
        return float((self.out / mark).read_text())

    def xdotool(self, *args) -> str:
        return subprocess.run(["xdotool", *args], env=dict(os.environ, DISPLAY=self.display), capture_output=True,
                              text=True, timeout=30).stdout

    def press(self, key, window_name) -> float:
        window = self.xdotool("search", "--sync", "--onlyvisible", "--name", window_name).split()[0]
        self.xdotool("mousemove", "640", "400")
        pressed = time.time()
        self.xdotool("key", "--window", window, key)
        return pressed

    def screenshot(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["import", "-window", "root", str(path)], env=dict(os.environ, DISPLAY=self.display),
                       check=True, timeout=60)

    def quit(self) -> bool:
        """Close Blender as a user would; False if it had to be killed."""
        (self.out / "quit").touch()
        try:
            self.process.wait(60)
            return True
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            return False
        finally:
            self.log.close()


def test_f12_in_the_interface_renders_the_image(home, scene_file, display, tmp_path):
    gui = Interface(home, scene_file, display, tmp_path, samples=16)
    try:
        gui.press("F12", r"^Blender \[")
        gui.wait_for("complete", 180)
        time.sleep(1.0)  # let the render window draw the final image
        gui.screenshot(ARTIFACTS / "blender-f12.png")
        image = read_rgb(tmp_path / "render.exr")
        assert image.shape == (48, 64, 3) and np.isfinite(image).all() and image.mean() > 0.05
    finally:
        closed = gui.quit()
    assert closed
    assert processes_left_after_exit(home) == []
    assert (ARTIFACTS / "blender-f12.png").stat().st_size > 10_000


def test_esc_in_the_interface_stops_the_render_and_no_actor_remains(home, scene_file, display, tmp_path):
    """The add-on's own part, from Blender's test_break to the end of the render, is held to one second by
    test_blender_render.py. Here the whole path is bounded loosely: Blender's interface under Xvfb with software
    OpenGL on a busy two-core machine takes up to seconds to hand a key press to any Python render engine (one
    that only sleeps and polls test_break measured the same), while Cycles, in C++, sees it at once."""
    gui = Interface(home, scene_file, display, tmp_path, samples=100_000)
    try:
        gui.press("F12", r"^Blender \[")
        gui.wait_for("started", 60)
        time.sleep(4.0)  # the actors are tracing
        assert actor_processes(home), "no actor processes while rendering"
        pressed = gui.press("Escape", "^Blender Render$")
        cancelled = gui.wait_for("cancelled", 30)
        assert cancelled - pressed < 5.0
        assert actor_processes(home) == []
        assert not (tmp_path / "complete").exists()
    finally:
        closed = gui.quit()
    assert closed
    assert processes_left_after_exit(home) == []
