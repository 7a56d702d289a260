"""`troupe blender install`'s parts that need no Blender: what it installs for which Blender, and its errors.
(The whole command, into Debian's Blender under a fresh HOME, is tested in test_blender_binary.py.)"""
from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import pytest

from troupe.addon import install

TROUPE = Path(sys.executable).with_name("troupe")


def blender(numpy: bool, pxr: bool) -> install.BlenderInfo:
    return install.BlenderInfo("blender", (4, 2, 0), (3, 11), Path("/nowhere"), numpy, pxr,
                               "1.26.4" if numpy else None)


def names(specs):
    return sorted(re.split(r"[<>=!~\[]", spec, maxsplit=1)[0] for spec in specs)


def test_a_blender_without_numpy_or_pxr_gets_both_with_numpy_pinned_to_troupes_own():
    specs = install.requirements(blender(numpy=False, pxr=False))
    assert f"numpy=={importlib.metadata.version('numpy')}" in specs
    assert names(specs) == ["OpenEXR", "embreex", "msgpack", "numba", "numpy", "openimageio", "pyoidn", "tqdm",
                            "usd-core"]


def test_blenders_bundled_numpy_and_pxr_are_kept_and_ray_comes_only_with_cluster():
    assert names(install.requirements(blender(numpy=True, pxr=True))) == ["OpenEXR", "embreex", "msgpack", "numba",
                                                                       "openimageio", "pyoidn", "tqdm"]
    with_cluster = install.requirements(blender(numpy=True, pxr=True), cluster=True)
    assert "ray" in names(with_cluster) and "pytest" not in names(with_cluster)


def test_a_missing_blender_is_a_one_line_error_through_the_troupe_command(tmp_path):
    done = subprocess.run([str(TROUPE), "blender", "install", "--blender", str(tmp_path / "no-blender")],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert f"troupe: error: no Blender at '{tmp_path / 'no-blender'}'" in done.stderr


def test_something_that_is_not_blender_is_named(tmp_path):
    fake = tmp_path / "blender"
    fake.write_text("#!/bin/sh\necho not blender\n")
    fake.chmod(0o755)
    with pytest.raises(install.InstallError, match="is not a Blender that runs Python scripts"):
        install.probe(str(fake))


@pytest.mark.slow
def test_pip_resolves_against_a_bundled_numpy_and_leaves_it_out(tmp_path):
    install.pip_install(["OpenEXR>=3.2"], tmp_path, blender(numpy=True, pxr=True), wheels=None)
    installed = {p.name for p in tmp_path.iterdir()}
    assert any(name.startswith("openexr-") for name in installed)
    assert not any(name.startswith("numpy") for name in installed)
