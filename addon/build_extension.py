"""Build the Blender 4.2+ extension zip: the add-on, its manifest, and the wheels of its dependencies.

    python -m troupe.addon.build_extension [--platform linux-x64 ...] [--output DIR]

Blender 4.2 and later bundle Python 3.11, numpy and pxr, so the wheels are those of the troupe package itself and
of its other dependencies, for CPython 3.11 on each platform asked for (default: all four Blender ships for). They
are downloaded with pip at build time only (pip's own cache keeps them), go into the zip's wheels/ folder, and are
listed in the zip's copy of blender_manifest.toml. Install the result with Edit > Preferences > Get Extensions >
Install from Disk, or `blender --command extension install-file -r user_default --enable troupe-VERSION.zip`.
"""
from __future__ import annotations

import argparse
import fnmatch
import importlib.metadata
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ADDON = Path(__file__).resolve().parent
PYTHON_VERSION = "3.11"  # the Python of Blender 4.2 to 5.x
# Blender's platform names → the wheel platform tags pip may pick for each, most specific first.
PLATFORM_TAGS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_14_0_arm64"],
    "macos-x64": ["macosx_10_9_x86_64", "macosx_10_15_x86_64", "macosx_11_0_x86_64"],
}
BUNDLED_BY_BLENDER = {"numpy", "usd-core"}
_SOURCES_EXCLUDED = ("__pycache__", "wheels", "build_extension.py", "*.zip")


class BuildError(Exception):
    pass


def dependencies() -> list[str]:
    """The troupe package's requirements that Blender does not bundle (no extras)."""
    wanted = []
    for spec in importlib.metadata.requires("troupe") or []:
        name = re.split(r"[<>=!~;\s\[]", spec, maxsplit=1)[0]
        if "extra ==" not in spec and name not in BUNDLED_BY_BLENDER:
            wanted.append(spec.split(";")[0].strip())
    return wanted


def _pip(*args: str) -> None:
    done = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise BuildError(f"pip {' '.join(args)} failed:\n{done.stderr[-3000:]}")


def download_wheels(platform: str, into: Path) -> None:
    """Download the dependency wheels for one platform, with their own dependencies (numba's llvmlite), into
    `into` (a pure-Python wheel serves them all); the wheels of what Blender bundles are dropped again."""
    tags = [arg for tag in PLATFORM_TAGS[platform] for arg in ("--platform", tag)]
    _pip("download", "--only-binary", ":all:", "--python-version", PYTHON_VERSION, "--implementation", "cp",
         *tags, "--dest", str(into), *dependencies())
    for wheel in into.glob("*.whl"):
        if wheel.name.split("-")[0].lower().replace("_", "-") in BUNDLED_BY_BLENDER:
            wheel.unlink()


def troupe_wheel(into: Path) -> Path:
    """A wheel of the troupe package (protocol, backend), built from the source tree this add-on is in."""
    root = ADDON.parent
    if not (root / "pyproject.toml").is_file():
        raise BuildError(f"{root} is not the troupe source tree (no pyproject.toml)")
    _pip("wheel", "--no-deps", "--wheel-dir", str(into), str(root))
    return max(into.glob("troupe-*.whl"), key=lambda p: p.stat().st_mtime)


def _wheels_for(platform: str, wheels: list[Path]) -> list[Path]:
    tags = PLATFORM_TAGS[platform]
    return [w for w in wheels if w.name.endswith("-none-any.whl") or any(t in w.name for t in tags)]


def manifest(version: str, platforms: list[str], wheels: list[str]) -> str:
    text = (ADDON / "blender_manifest.toml").read_text()
    listed = ", ".join(f'"./wheels/{name}"' for name in wheels)
    text = re.sub(r'(?m)^version = ".*"$', f'version = "{version}"', text)
    text = re.sub(r"(?m)^platforms = \[.*\]$", "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]",
                  text)
    return re.sub(r"(?m)^wheels = \[.*\]$", f"wheels = [{listed}]", text)


def build(platforms: list[str], output: Path) -> Path:
    """Build the zip for `platforms` into `output`; returns its path."""
    unknown = [p for p in platforms if p not in PLATFORM_TAGS]
    if unknown:
        raise BuildError(f"unknown platform {', '.join(unknown)}: choose from {', '.join(PLATFORM_TAGS)}")
    version = importlib.metadata.version("troupe")
    output.mkdir(parents=True, exist_ok=True)
    target = output / f"troupe-{version}.zip"
    with tempfile.TemporaryDirectory() as folder:
        fresh = Path(folder)
        chosen = {troupe_wheel(fresh)}
        for platform in platforms:
            download_wheels(platform, fresh)
            chosen.update(_wheels_for(platform, list(fresh.glob("*.whl"))))
        wheels = sorted(chosen, key=lambda w: w.name)
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(ADDON.rglob("*")):
                relative = path.relative_to(ADDON)
                if path.is_dir() or any(fnmatch.fnmatch(part, pattern) for part in relative.parts
                                        for pattern in _SOURCES_EXCLUDED):
                    continue
                if relative.name == "blender_manifest.toml":
                    archive.writestr(str(relative), manifest(version, platforms, [w.name for w in wheels]))
                else:
                    archive.write(path, str(relative))
            for wheel in wheels:
                archive.write(wheel, f"wheels/{wheel.name}")
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m troupe.addon.build_extension", description=__doc__.split("\n")[0])
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORM_TAGS),
                        help="a platform to bundle wheels for (repeatable; default: all)")
    parser.add_argument("--output", type=Path, default=Path.cwd(), help="where to write the zip (default: here)")
    args = parser.parse_args(argv)
    try:
        path = build(args.platform or list(PLATFORM_TAGS), args.output)
    except BuildError as err:
        print(f"build_extension: error: {err}", file=sys.stderr)
        return 2
    print(f"build_extension: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
