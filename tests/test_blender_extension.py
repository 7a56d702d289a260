"""The Blender 4.2+ extension: build_extension.py's zip passes Blender's own validation, installs into bpy 5.0.1's
extension repository under a fresh HOME with its wheels, registers the Troupe engine and renders."""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from troupe.addon import build_extension  # noqa: E402

pytestmark = pytest.mark.slow

BLENDER_EXT = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"

INSTALL_AND_RENDER = """
import bpy, math, sys
zip_path, image_path = sys.argv[-2:]
assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                enable_on_install=True) == {"FINISHED"}
engine = next(e for e in bpy.types.RenderEngine.__subclasses__() if getattr(e, "bl_idname", "") == "TROUPE")
print("ENGINE-MODULE", engine.__module__)
bpy.ops.wm.read_homefile(use_empty=True)
scene = bpy.context.scene
bpy.ops.mesh.primitive_plane_add(size=10)
sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
scene.collection.objects.link(sun)
camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
camera.location = (0, 0, 5)
scene.collection.objects.link(camera)
scene.camera = camera
scene.render.engine = "TROUPE"
scene.render.resolution_x = scene.render.resolution_y = 16
scene.troupe.samples, scene.troupe.actors = 4, 1
scene.render.filepath = image_path
scene.render.image_settings.file_format = "OPEN_EXR"
bpy.ops.render.render(write_still=True)
"""


@pytest.fixture(scope="module")
def extension(tmp_path_factory) -> Path:
    return build_extension.build(["linux-x64"], tmp_path_factory.mktemp("extension"))


def test_the_zip_holds_the_addon_its_manifest_and_every_listed_wheel(extension):
    with zipfile.ZipFile(extension) as archive:
        names = set(archive.namelist())
        manifest = archive.read("blender_manifest.toml").decode()
    assert {"__init__.py", "engine.py", "export.py", "session.py", "blender_manifest.toml"} <= names
    assert "build_extension.py" not in names and not any("__pycache__" in n for n in names)
    listed = [line for line in manifest.splitlines() if line.startswith("wheels = ")][0]
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    assert [w.split("/")[1].split("-")[0].lower() for w in wheels] == ["embreex", "llvmlite", "msgpack", "numba",
                                                                       "openexr", "openimageio", "tqdm", "troupe"]
    assert all(f'"./{w}"' in listed for w in wheels)
    assert 'platforms = ["linux-x64"]' in manifest


def test_blenders_extension_tool_validates_the_zip(extension):
    done = subprocess.run([sys.executable, str(BLENDER_EXT), "validate", str(extension)], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_extension_installs_registers_troupe_and_renders(extension, tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    script = tmp_path / "install_and_render.py"
    script.write_text(INSTALL_AND_RENDER)
    image = tmp_path / "render.exr"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_USER_", "XDG_CONFIG_HOME"))}
    env["HOME"] = str(home)
    done = subprocess.run([sys.executable, str(script), str(extension), str(image)], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "ENGINE-MODULE bl_ext.user_default.troupe.engine" in done.stdout
    site = next((home / ".config" / "blender").glob("*/extensions/.local/lib/python3.11/site-packages"))
    assert {"embreex", "llvmlite", "msgpack", "numba", "troupe"} <= {p.name for p in site.iterdir()}
    import OpenEXR

    with OpenEXR.File(str(image)) as exr:
        pixels = np.array(exr.channels()["RGBA"].pixels)
    assert np.isfinite(pixels).all() and pixels[..., :3].mean() > 0.01
