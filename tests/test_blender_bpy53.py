"""The add-on's bpy tests on Blender 5.3 too: the export, render, passes, region, sampling, denoise, light paths,
shading program and extension tests (FILES), which run in the bpy module (5.0.1 in this suite's .venv, Python
3.11), run again in .venv-bpy53 (bpy 5.3, Python 3.13, made by scripts/setup-bpy53.sh), as one pytest run in a
subprocess, and each of those files is a test here that passes only if all of its tests passed there."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]

ROOT = Path(__file__).resolve().parent.parent
PYTHON = ROOT / ".venv-bpy53" / "bin" / "python"
# The add-on suite of the bpy module, and what only Blender 5.3 has (test_blender_thin_wall.py, which the main suite
# does not collect: tests/conftest.py). Not the others of tests/test_blender_*.py: test_blender_binary.py and
# test_blender_viewport_gui.py drive Debian's Blender 3.4.1, and test_blender_install.py needs no Blender.
FILES = ("test_blender_export.py", "test_blender_render.py", "test_blender_passes.py", "test_blender_extension.py",
         "test_blender_textures.py", "test_blender_viewport.py", "test_blender_thin_wall.py", "test_blender_region.py",
         "test_blender_sampling.py", "test_blender_denoise.py", "test_blender_light_paths.py",
         "test_blender_preview.py", "test_blender_environment.py", "test_blender_visibility.py",
         "test_blender_mix_shader.py", "test_blender_color_attributes.py", "test_blender_programs.py")


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> tuple[subprocess.CompletedProcess, list[ElementTree.Element]]:
    """The bpy 5.3 run of FILES: the finished process and its test cases (JUnit XML)."""
    assert PYTHON.is_file(), "no .venv-bpy53: bash scripts/setup-bpy53.sh makes it (scripts/test.sh runs it)"
    report = tmp_path_factory.mktemp("bpy53") / "junit.xml"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    done = subprocess.run([str(PYTHON), "-m", "pytest", *(f"tests/{name}" for name in FILES), "-q", "-rfEs",
                           "-p", "no:cacheprovider", f"--junitxml={report}"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=2100)
    assert report.is_file(), done.stdout[-5000:] + done.stderr[-5000:]
    return done, list(ElementTree.parse(report).getroot().iter("testcase"))


def test_the_second_environment_is_blender_5_3_on_python_3_13():
    done = subprocess.run([str(PYTHON), "-c", "import sys, bpy; print(*sys.version_info[:2], *bpy.app.version[:2])"],
                          capture_output=True, text=True, timeout=300)
    assert done.stdout.split() == ["3", "13", "5", "3"], done.stdout + done.stderr
    assert sys.version_info[:2] == (3, 11)  # and this suite's is Blender 5.0's


def test_the_files_are_the_add_on_suite_of_the_bpy_module():
    uses_bpy = re.compile(r"^bpy = pytest\.importorskip\(", re.MULTILINE)
    assert all(uses_bpy.search((ROOT / "tests" / name).read_text()) for name in FILES)


@pytest.mark.parametrize("name", FILES)
def test_every_test_of_the_file_passes_on_bpy_5_3(results, name):
    done, cases = results
    mine = [c for c in cases if c.get("classname", "").split(".")[:2] == ["tests", name[:-len(".py")]]]
    assert mine, f"no test of {name} ran on bpy 5.3:\n{done.stdout[-5000:]}{done.stderr[-3000:]}"
    failed = {f"{c.get('name')}: {e.tag}": (e.get("message") or "")[:500] for c in mine for e in c
              if e.tag in ("failure", "error", "skipped")}
    assert not failed, f"on bpy 5.3: {failed}\n{done.stdout[-5000:]}"
