"""The cp311 extension zip on the oldest Blender it is for: Blender 4.2's bpy module in .venv-bpy42
(scripts/setup-bpy42.sh) installs it into its extension repository under a fresh HOME, registers the Troupe engine
and renders, denoised by the zip's pyoidn. test_blender_extension.py does the same on bpy 5.0.1 (and, in
test_blender_bpy53.py's run, the cp313 zip on 5.3)."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from test_blender_extension import INSTALL, RENDER, installed_and_denoised, run_in_fresh_home, zips  # noqa: F401

pytestmark = pytest.mark.slow

PYTHON = Path(__file__).resolve().parents[1] / ".venv-bpy42" / "bin" / "python"


def test_the_environment_is_blender_4_2_on_python_3_11():
    done = subprocess.run([str(PYTHON), "-c", "import bpy, sys; print(*bpy.app.version, *sys.version_info[:2])"],
                          capture_output=True, text=True, timeout=300)
    assert done.stdout.split() == ["4", "2", "0", "3", "11"], done.stdout + done.stderr


def test_the_cp311_extension_installs_registers_troupe_and_renders_denoised_on_blender_4_2(zips, tmp_path):
    image, home = tmp_path / "render.exr", tmp_path / "home"
    done = run_in_fresh_home(INSTALL + RENDER, home, zips["3.11", "linux-x64"], image, python=str(PYTHON))
    installed_and_denoised(done, home, "3.11", image)
    assert "/4.2/extensions/" in done.stdout
