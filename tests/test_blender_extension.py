"""The Blender 4.2+ extension: build_extension.py's zips, one per Python and platform, hold the wheels of that Python
and platform with their dependencies, pass Blender's own validation, install only on the Blenders that run their
Python, and the one for the running bpy (5.0.1 here, 5.3 in test_blender_bpy53.py's run) installs into its
extension repository under a fresh HOME, registers the Troupe engine and renders, denoised by the zip's pyoidn."""
from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from troupe.addon import build_extension  # noqa: E402

BLENDER_EXT = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
PYTHON = "%d.%d" % sys.version_info[:2]
OTHER_PYTHON = next(p for p in build_extension.BUILDS if p != PYTHON)
VERSION = importlib.metadata.version("troupe")
# The Python that each Blender runs, for Blender's own check of which Blender may install a zip.
BLENDER_PYTHONS = {(4, 1, 0): (3, 11, 7), (4, 2, 0): (3, 11, 7), (4, 5, 3): (3, 11, 11), (5, 0, 1): (3, 11, 13),
                   (5, 1, 0): (3, 13, 9), (5, 3, 1): (3, 13, 9), (6, 0, 0): (3, 13, 9)}
INSTALLS_ON = {"3.11": {(4, 2, 0), (4, 5, 3), (5, 0, 1)}, "3.13": {(5, 1, 0), (5, 3, 1), (6, 0, 0)}}

INSTALL = """
import bpy, sys
zip_path = sys.argv[-2]
assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                enable_on_install=True) == {"FINISHED"}
engines = [e for e in bpy.types.RenderEngine.__subclasses__() if getattr(e, "bl_idname", "") == "TROUPE"]
print("ENGINE-MODULES", [e.__module__ for e in engines])
"""
REFUSAL = """
import tomllib, zipfile
from bl_pkg.bl_extension_ops import pkg_manifest_params_compatible_or_error_for_this_system as check
manifest = tomllib.loads(zipfile.ZipFile(zip_path).read("blender_manifest.toml").decode())
print("REFUSED-BECAUSE", check(blender_version_min=manifest["blender_version_min"],
                               blender_version_max=manifest.get("blender_version_max", ""),
                               platforms=manifest["platforms"], python_versions=[]))
"""
# As `troupe blender install` does when it enables the add-on: the kernels of the freshly installed troupe package
# compile here, not in the render's actor, where a cold compile (about a minute on two cores) outlasts the master's
# silence limit.
RENDER = """
from troupe.backend.render.tracer import PathTracer
PathTracer.warm()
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
scene.troupe.use_denoising = True
# Blender puts the extensions' site-packages before the others when it starts with one installed; installed just now,
# it was appended after this venv's, whose own pyoidn would be the one that the denoise imports.
extension_site = next(p for p in sys.path if "/extensions/.local/lib/" in p)
sys.path.remove(extension_site)
sys.path.insert(0, extension_site)
scene.render.filepath = sys.argv[-1]
scene.render.image_settings.file_format = "OPEN_EXR"
bpy.ops.render.render(write_still=True)
print("DENOISED-BY", sys.modules["pyoidn"].__file__)
"""


def blender_ext():
    """Blender's extension tool (bl_pkg's cli/blender_ext.py) of the running bpy, as a module."""
    spec = importlib.util.spec_from_file_location("blender_ext", BLENDER_EXT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def read_manifest(path: Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        return tomllib.loads(archive.read("blender_manifest.toml").decode())


def run_in_fresh_home(script: str, home: Path, *args, python: str = sys.executable) -> subprocess.CompletedProcess:
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_USER_", "XDG_CONFIG_HOME"))}
    env["HOME"] = str(home)
    path = home / "script.py"
    path.write_text(script)
    return subprocess.run([python, str(path), *map(str, args)], env=env, capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def zips(tmp_path_factory) -> dict[tuple[str, str], Path]:
    """Every build: (Python, platform) → its zip."""
    output = tmp_path_factory.mktemp("extension")
    built = build_extension.build(list(build_extension.PLATFORM_TAGS), output)
    assert sorted(built) == sorted(output.iterdir())
    return {(python, platform): output / build_extension.zip_name(VERSION, build, platform)
            for python, build in build_extension.BUILDS.items() for platform in build_extension.PLATFORM_TAGS}


# --- the dependency closure, on wheels made here -------------------------------------------------------------------
def fake_wheel(folder: Path, name: str, *requires: str) -> Path:
    path = folder / f"{name}-1.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(f"{name}-1.0.dist-info/METADATA", f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n"
                         + "".join(f"Requires-Dist: {r}\n" for r in requires))
    return path


def test_the_closure_follows_the_target_platforms_markers_and_the_extras_asked_for(tmp_path):
    from packaging.requirements import Requirement

    wheels = [fake_wheel(tmp_path, "app", 'winonly; platform_system == "Windows"', 'linuxonly; sys_platform == "linux"',
                         "lib[fast]", "numpy"),
              fake_wheel(tmp_path, "lib", 'speedup; extra == "fast"', 'docs; extra == "docs"'),
              *(fake_wheel(tmp_path, name) for name in ("winonly", "linuxonly", "speedup", "docs", "numpy"))]
    names = {}
    for platform in ("windows-x64", "linux-x64"):
        chosen, missing = build_extension.closure([Requirement("app")], wheels,
                                                  build_extension.target_environment("3.13", platform))
        assert missing == []
        names[platform] = sorted(w.name.split("-")[0] for w in chosen)
    assert names == {"windows-x64": ["app", "lib", "speedup", "winonly"],
                     "linux-x64": ["app", "lib", "linuxonly", "speedup"]}  # numpy: Blender bundles it
    chosen, missing = build_extension.closure([Requirement("app")], wheels[:1],
                                              build_extension.target_environment("3.11", "windows-x64"))
    assert [w.name.split("-")[0] for w in chosen] == ["app"]
    assert sorted(str(r) for r in missing) == ['lib[fast]', 'winonly; platform_system == "Windows"']


# --- the zips ---------------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_there_is_a_zip_per_python_and_platform_named_as_blenders_split_build_names_them(zips):
    assert sorted(p.name for p in zips.values()) == sorted(
        f"troupe-{VERSION}-{tag}-{platform}.zip" for tag in ("cp311", "cp313")
        for platform in ("linux_x64", "windows_x64", "macos_arm64"))


@pytest.mark.slow
@pytest.mark.parametrize("python", list(build_extension.BUILDS))
@pytest.mark.parametrize("platform", list(build_extension.PLATFORM_TAGS))
def test_each_zip_holds_the_addon_and_the_wheels_of_its_python_and_platform_with_their_dependencies(
        zips, python, platform):
    path = zips[python, platform]
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
    manifest = read_manifest(path)
    assert {"__init__.py", "engine.py", "export.py", "session.py", "blender_manifest.toml"} <= names
    assert "build_extension.py" not in names and not any("__pycache__" in n for n in names)
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    assert sorted(manifest["wheels"]) == [f"./{w}" for w in wheels]
    expected = {"embreex", "llvmlite", "msgpack", "numba", "openexr", "openimageio", "tqdm", "troupe",
                "pyoidn", "cffi", "pycparser"}  # pyoidn's own: cffi, and cffi's pycparser
    if platform == "windows-x64":
        expected.add("colorama")  # tqdm's, on Windows only
    assert {w.split("/")[1].split("-")[0].lower() for w in wheels} == expected  # no numpy: Blender bundles it
    tag = "cp" + python.replace(".", "")
    platform_tag = {"linux-x64": "_x86_64", "windows-x64": "win_amd64", "macos-arm64": "_arm64"}[platform]
    for wheel in wheels:
        *_, python_tag, _abi, platform_tags = wheel[:-len(".whl")].split("-")
        # py3 with a platform: a wheel for any Python that loads its platform's library by cffi (pyoidn's OIDN).
        assert python_tag in {tag, "py3", "py2.py3"}, wheel
        assert platform_tags == "any" or platform_tags.endswith(platform_tag), wheel
    assert manifest["platforms"] == [platform]
    assert "network" in manifest["permissions"]  # the Remote backend's connection


@pytest.mark.slow
def test_the_cp311_builds_are_for_blender_4_2_to_5_0_and_the_cp313_builds_for_5_1_on(zips):
    for (python, _), path in zips.items():
        manifest = read_manifest(path)
        if python == "3.11":
            assert (manifest["blender_version_min"], manifest["blender_version_max"]) == ("4.2.0", "5.1.0")
        else:
            assert manifest["blender_version_min"] == "5.1.0" and "blender_version_max" not in manifest


@pytest.mark.slow
def test_blenders_extension_tool_validates_every_zip(zips, tmp_path):
    for path in zips.values():
        done = subprocess.run([sys.executable, str(BLENDER_EXT), "validate", str(path)], capture_output=True,
                              text=True)
        assert done.returncode == 0, f"{path.name}: {done.stdout}{done.stderr}"
    broken = tmp_path / "broken.zip"
    with zipfile.ZipFile(zips[PYTHON, "linux-x64"]) as source, zipfile.ZipFile(broken, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "blender_manifest.toml":
                data = data.replace(b'blender_version_min = "', b'blender_version_min = "x')
            target.writestr(item, data)
    done = subprocess.run([sys.executable, str(BLENDER_EXT), "validate", str(broken)], capture_output=True, text=True)
    assert done.returncode != 0 and "blender_version_min" in done.stdout + done.stderr


@pytest.mark.slow
def test_blenders_own_check_lets_each_build_install_only_on_the_blenders_of_its_python(zips):
    tool = blender_ext()
    for (python, platform), path in zips.items():
        manifest = read_manifest(path)
        wheel_pythons = tool.python_versions_from_wheels(manifest["wheels"])
        assert wheel_pythons == {tuple(map(int, python.split(".")))}
        for blender, blender_python in BLENDER_PYTHONS.items():
            reasons = []
            for item in (manifest, {**manifest, "python_versions": [python]}):
                # The version range alone, as the extensions site reads it, and with the wheels' Python too.
                skipped = tool.repository_filter_skip(item, filter_blender_version=blender, filter_platform=platform,
                                                      filter_python_version=blender_python,
                                                      skip_message_fn=reasons.append, error_fn=pytest.fail)
                assert skipped == (blender not in INSTALLS_ON[python]), (path.name, blender, reasons)


# --- installed into the running bpy -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_extension_for_this_python_installs_registers_troupe_and_renders(zips, tmp_path):
    image = tmp_path / "render.exr"
    home = tmp_path / "home"
    done = run_in_fresh_home(INSTALL + RENDER, home, zips[PYTHON, "linux-x64"], image)
    installed_and_denoised(done, home, PYTHON, image)


def installed_and_denoised(done: subprocess.CompletedProcess, home: Path, python: str, image: Path) -> None:
    """Assert that INSTALL + RENDER installed the zip with its wheels under `home`, registered the engine and
    rendered `image` denoised by the zip's own pyoidn."""
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "ENGINE-MODULES ['bl_ext.user_default.troupe.engine']" in done.stdout
    site = next((home / ".config" / "blender").glob(f"*/extensions/.local/lib/python{python}/site-packages"))
    assert {"embreex", "llvmlite", "msgpack", "numba", "troupe", "pyoidn", "cffi"} <= {p.name for p in site.iterdir()}
    assert f"DENOISED-BY {site / 'pyoidn' / '__init__.py'}" in done.stdout
    import OpenEXR

    with OpenEXR.File(str(image)) as exr:
        pixels = np.array(exr.channels()["RGBA"].pixels)
    assert np.isfinite(pixels).all() and pixels[..., :3].mean() > 0.01


@pytest.mark.slow
def test_the_extension_for_the_other_python_is_refused_with_blenders_reason(zips, tmp_path):
    home = tmp_path / "home"
    done = run_in_fresh_home(INSTALL + REFUSAL, home, zips[OTHER_PYTHON, "linux-x64"], "unused")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "ENGINE-MODULES []" in done.stdout
    assert not list((home / ".config" / "blender").glob("*/extensions/user_default/troupe"))
    version = ".".join(map(str, bpy.app.version))
    reason = (f"This Blender version ({version}) must be less than the maximum version (5.1.0)" if PYTHON == "3.13"
              else f"This Blender version ({version}) doesn't meet the minimum supported version (5.1.0)")
    assert f"REFUSED-BECAUSE {reason}" in done.stdout
