"""`troupe blender install`: put the add-on and its Python dependencies into a Blender, for the current user.

    troupe blender install [--blender PATH] [--wheels DIR] [--cluster]

What a user would do by hand, for the Blender at PATH (default: `blender` on PATH):
1. ask that Blender (run in the background) for its version, its Python's version, its user script folder and the
   modules it already has (numpy, and pxr from Blender 4 on);
2. pip-install the dependencies it lacks into `<user scripts>/modules` (binary wheels for its Python), and copy the
   `troupe.protocol` and `troupe.backend` packages next to them;
3. copy the add-on into `<user scripts>/addons/troupe_render`;
4. enable it and save the preferences, so that the next plain `blender` start, interface or `-b`, has Troupe.

`--wheels DIR` installs from the wheels in DIR only (a render farm without access to the package index);
`--cluster` adds Ray, for rendering on a cluster (Render Properties > Performance > Backend: Remote).
"""
from __future__ import annotations

import argparse
import importlib.metadata
import json
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ADDON_MODULE = "troupe_render"
# The add-on's own source files; the extension's manifest and wheels are for the other way of installing.
_NOT_COPIED = ("__pycache__", "wheels", "blender_manifest.toml", "build_extension.py", "*.zip")
_BACKEND_PACKAGES = ("protocol", "backend")
_MARK = "TROUPE-PROBE "
_PROBE = f"""
import bpy, importlib.util, json, sys
found = {{}}
for name in ("numpy", "pxr"):
    found[name] = importlib.util.find_spec(name) is not None
numpy_version = None
if found["numpy"]:
    import numpy
    numpy_version = numpy.__version__
print({_MARK!r} + json.dumps({{
    "blender": list(bpy.app.version), "python": list(sys.version_info[:2]),
    "scripts": bpy.utils.script_path_user(), "has": found, "numpy": numpy_version}}))
"""
_ENABLE = f"""
import addon_utils, bpy, sys
module = addon_utils.enable({ADDON_MODULE!r}, default_set=True, persistent=True)
engines = {{getattr(e, "bl_idname", None) for e in bpy.types.RenderEngine.__subclasses__()}}
if module is None or "TROUPE" not in engines:
    print("TROUPE-ENABLE failed")
    sys.exit(1)
bpy.ops.wm.save_userpref()
# The tracer compiles here, once, rather than in the first render's actors.
import time
from troupe.backend.render.tracer import PathTracer
start = time.perf_counter()
PathTracer.warm()
print(f"TROUPE-ENABLE ok; kernels ready in {{time.perf_counter() - start:.1f}} s")
"""


class InstallError(Exception):
    """The installation cannot go on; the message says why and what to do."""


@dataclass
class BlenderInfo:
    binary: str
    version: tuple[int, ...]
    python: tuple[int, int]
    scripts: Path
    has_numpy: bool
    has_pxr: bool
    numpy: str | None


def run_blender(binary: str, script: str, factory: bool) -> subprocess.CompletedProcess:
    command = [binary, "-b", *(["--factory-startup"] if factory else []), "--python-exit-code", "1",
               "--python-expr", script]
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=300)
    except FileNotFoundError:
        raise InstallError(f"no Blender at {binary!r}; pass --blender PATH") from None
    except subprocess.TimeoutExpired:
        raise InstallError(f"{binary} did not finish within 300 s") from None


def probe(binary: str) -> BlenderInfo:
    """What the Blender at `binary` is and already has."""
    done = run_blender(binary, _PROBE, factory=True)
    for line in done.stdout.splitlines():
        if line.startswith(_MARK):
            found = json.loads(line[len(_MARK):])
            return BlenderInfo(binary, tuple(found["blender"]), tuple(found["python"]), Path(found["scripts"]),
                               found["has"]["numpy"], found["has"]["pxr"], found["numpy"])
    raise InstallError(f"{binary} is not a Blender that runs Python scripts:\n{done.stdout[-2000:]}"
                       f"{done.stderr[-2000:]}")


def requirements(info: BlenderInfo, cluster: bool = False) -> list[str]:
    """The troupe package's own dependencies that this Blender lacks (its bundled numpy and pxr are kept), with
    the "cluster" extra's if asked for."""
    wanted = []
    for spec in importlib.metadata.requires("troupe") or []:
        extra = re.search(r"extra\s*==\s*['\"](\w+)['\"]", spec)
        if extra and not (cluster and extra.group(1) == "cluster"):
            continue
        name = re.split(r"[<>=!~;\s\[]", spec, maxsplit=1)[0]
        if name == "numpy":
            if info.has_numpy:
                continue
            # The numpy this troupe runs with is known to work with the other wheels.
            spec = f"numpy=={importlib.metadata.version('numpy')}"
        if name == "usd-core" and info.has_pxr:
            continue
        wanted.append(spec.split(";")[0].strip())
    return wanted


def pip_install(specs: list[str], target: Path, info: BlenderInfo, wheels: Path | None) -> None:
    if not specs:
        return
    command = [sys.executable, "-m", "pip", "install", "--upgrade", "--target", str(target),
               "--only-binary", ":all:", "--python-version", "%d.%d" % info.python, "--no-warn-script-location"]
    if wheels is not None:
        command += ["--no-index", "--find-links", str(wheels)]
    with tempfile.TemporaryDirectory() as folder:
        if info.has_numpy:
            # pip cannot see Blender's bundled numpy: resolve against its version, then drop the copy pip adds
            # (the bundled one comes first on Blender's path).
            constraints = Path(folder) / "constraints.txt"
            constraints.write_text(f"numpy=={info.numpy}\n")
            command += ["--constraint", str(constraints)]
        done = subprocess.run(command + specs, capture_output=True, text=True)
    if done.returncode != 0:
        raise InstallError(f"pip could not install {', '.join(specs)} for Blender's Python "
                           f"{'%d.%d' % info.python}:\n{done.stderr[-3000:]}")
    if info.has_numpy:
        for path in [target / "numpy", target / "numpy.libs", *target.glob("numpy-*.dist-info")]:
            shutil.rmtree(path, ignore_errors=True)


def _copy_tree(source: Path, destination: Path) -> None:
    if destination.exists():
        shutil.rmtree(destination)
    shutil.copytree(source, destination, ignore=shutil.ignore_patterns(*_NOT_COPIED))


def install(binary: str, wheels: Path | None = None, cluster: bool = False, log=print) -> BlenderInfo:
    """Install and enable the add-on in the Blender at `binary`; returns what was found there."""
    info = probe(binary)
    version = ".".join(map(str, info.version))
    if info.version < (3, 4):
        raise InstallError(f"Blender {version} is too old: Troupe needs Blender 3.4 or later")
    modules, addons = info.scripts / "modules", info.scripts / "addons"
    modules.mkdir(parents=True, exist_ok=True)
    addons.mkdir(parents=True, exist_ok=True)
    specs = requirements(info, cluster)
    log(f"troupe: Blender {version} (Python {'%d.%d' % info.python}); installing {', '.join(specs) or 'nothing'} "
        f"into {modules}")
    pip_install(specs, modules, info, wheels)
    import troupe.addon

    package_root = Path(troupe.addon.__file__).resolve().parent
    for name in _BACKEND_PACKAGES:
        module = __import__(f"troupe.{name}", fromlist=["__file__"])
        _copy_tree(Path(module.__file__).resolve().parent, modules / "troupe" / name)
    _copy_tree(package_root, addons / ADDON_MODULE)
    log(f"troupe: add-on copied to {addons / ADDON_MODULE}; enabling it")
    done = run_blender(binary, _ENABLE, factory=False)
    if "TROUPE-ENABLE ok" not in done.stdout:
        raise InstallError(f"Blender could not enable the add-on:\n{done.stdout[-3000:]}{done.stderr[-3000:]}")
    kernels = done.stdout.split("TROUPE-ENABLE ok; ")[1].splitlines()[0]
    log(f"troupe: enabled in Blender {version}; preferences saved; {kernels}. Choose Troupe under Render "
        "Properties > Render Engine, or render with: blender -b FILE.blend -E TROUPE -f 1")
    return info


def main(argv: list[str] | None = None) -> int:
    top = argparse.ArgumentParser(prog="troupe blender", description="Install the Troupe add-on into Blender.")
    commands = top.add_subparsers(dest="command", required=True)
    command = commands.add_parser("install", help="install and enable the add-on for the current user")
    command.add_argument("--blender", default=shutil.which("blender") or "blender",
                         help="the Blender executable (default: blender on PATH)")
    command.add_argument("--wheels", type=Path, default=None,
                         help="install dependencies only from the wheels in this folder")
    command.add_argument("--cluster", action="store_true",
                         help="also install Ray, to render on a cluster (the Remote backend)")
    args = top.parse_args(argv)
    try:
        install(args.blender, args.wheels, args.cluster)
    except InstallError as err:
        print(f"troupe: error: {err}", file=sys.stderr)
        return 2
    return 0
