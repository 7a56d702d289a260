"""The numba binding of Embree 4 against embreex on the same library, its library search, and its kernels' cache."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numba
import numpy as np
import pytest
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from troupe.backend.render import embree
from troupe.backend.scene.usd_loader import load_usd
from troupe.scenes.catalog import scene_path

RAYS = 100_000


@numba.njit
def trace(handle, scratch, origins, directions, tfar):
    n = len(origins)
    t, prim = np.empty(n, np.float32), np.empty(n, np.int64)
    u, v = np.empty(n, np.float32), np.empty(n, np.float32)
    for i in range(n):
        o, d = origins[i], directions[i]
        t[i], prim[i], u[i], v[i] = embree.intersect(handle, scratch, o[0], o[1], o[2], d[0], d[1], d[2], 0.0,
                                                     tfar[i])
    return t, prim, u, v


@numba.njit
def occlusion(handle, scratch, origins, directions, tfar):
    blocked = np.empty(len(origins), np.bool_)
    for i in range(len(origins)):
        o, d = origins[i], directions[i]
        blocked[i] = embree.occluded(handle, scratch, o[0], o[1], o[2], d[0], d[1], d[2], 0.0, tfar[i])
    return blocked


@pytest.fixture(scope="module")
def cornell_rays():
    triangles = load_usd(scene_path("cornell")).triangles
    lower, upper = triangles.reshape(-1, 3).min(axis=0), triangles.reshape(-1, 3).max(axis=0)
    rng = np.random.default_rng(7)
    origins = rng.uniform(lower + 1.0, upper - 1.0, (RAYS, 3)).astype(np.float32)
    directions = rng.normal(size=(RAYS, 3))
    directions = (directions / np.linalg.norm(directions, axis=1, keepdims=True)).astype(np.float32)
    return triangles, origins, directions


def embreex_scene(triangles, robust):
    scene = rtcore_scene.EmbreeScene(robust=robust)
    TriangleMesh(scene, triangles)
    return scene


# embreex's own default is robust; the box's floor and the blocks' bottoms are coplanar, so the two modes differ.
@pytest.mark.parametrize("robust", [False, True])
def test_intersect_matches_embreex(cornell_rays, robust):
    triangles, origins, directions = cornell_rays
    far = np.full(RAYS, 1e30, np.float32)
    # embreex writes the hit distances into the array it is given.
    expected = embreex_scene(triangles, robust).run(origins, directions, dists=far.copy(), output=1)
    scene = embree.EmbreeScene(triangles, robust=robust)
    t, prim, u, v = trace(scene.handle, embree.ray_scratch(), origins, directions, far)
    scene.close()

    assert 0.5 < (expected["primID"] >= 0).mean() < 1.0  # the box is open at the front only
    np.testing.assert_array_equal(prim, expected["primID"])
    hit = prim >= 0
    np.testing.assert_allclose(t[hit], expected["tfar"][hit], rtol=1e-5)
    assert np.all(np.isinf(t[~hit]))
    np.testing.assert_allclose(u[hit], expected["u"][hit], atol=1e-5)
    np.testing.assert_allclose(v[hit], expected["v"][hit], atol=1e-5)


@pytest.mark.parametrize("robust", [False, True])
def test_occluded_matches_embreex(cornell_rays, robust):
    triangles, origins, directions = cornell_rays
    tfar = np.random.default_rng(8).uniform(0.0, 600.0, RAYS).astype(np.float32)
    expected = embreex_scene(triangles, robust).run(origins, directions, dists=tfar.copy(), query="OCCLUDED") != -1
    scene = embree.EmbreeScene(triangles, robust=robust)
    blocked = occlusion(scene.handle, embree.ray_scratch(), origins, directions, tfar)
    scene.close()

    assert 0.2 < expected.mean() < 0.8  # both answers are tested
    np.testing.assert_array_equal(blocked, expected)


def tessellated_box(cells, lower, upper):
    """A closed box, each face a grid of cells x cells squares; faces meeting at an edge share its points exactly."""
    grid = np.linspace(0.0, 1.0, cells + 1)
    triangles = []
    for normal in range(3):
        a, b = [axis for axis in range(3) if axis != normal]
        for side in (0.0, 1.0):
            points = np.zeros((cells + 1, cells + 1, 3))
            points[..., a], points[..., b] = np.meshgrid(grid, grid, indexing="ij")
            points[..., normal] = side
            p00, p10, p01, p11 = points[:-1, :-1], points[1:, :-1], points[:-1, 1:], points[1:, 1:]
            triangles += [np.stack([p00, p10, p11], axis=2), np.stack([p00, p11, p01], axis=2)]
    unit = np.concatenate([t.reshape(-1, 3, 3) for t in triangles])
    return (np.asarray(lower) + unit * (np.asarray(upper) - np.asarray(lower))).astype(np.float32)


BOX_LOWER, BOX_UPPER = np.array([-100.0, 20.0, 50.0]), np.array([300.0, 250.0, 400.0])


@pytest.fixture(scope="module")
def large_box():
    """49k triangles: enough that the buffers are no small allocations, which hide memory copied from a freed
    array."""
    return tessellated_box(64, BOX_LOWER, BOX_UPPER)


def rays_towards(targets, rng):
    origins = rng.uniform(BOX_LOWER + 10.0, BOX_UPPER - 10.0, targets.shape)
    distance = np.linalg.norm(targets - origins, axis=1)
    return origins.astype(np.float32), ((targets - origins) / distance[:, None]).astype(np.float32), distance


def test_every_triangle_is_where_it_was_given(large_box):
    # From inside a box every face is in view, so the ray to a triangle's centre meets that triangle first.
    origins, directions, distance = rays_towards(large_box.astype(np.float64).mean(axis=1), np.random.default_rng(9))
    scene = embree.EmbreeScene(large_box)
    far = np.full(len(origins), 1e30, np.float32)
    t, prim, _, _ = trace(scene.handle, embree.ray_scratch(), origins, directions, far)
    scene.close()

    np.testing.assert_array_equal(prim, np.arange(len(large_box)))
    np.testing.assert_allclose(t, distance, rtol=1e-4)


def test_robust_scene_is_watertight(large_box):
    """Rays aimed at points on the edges that triangles share all hit, at the distance of the point."""
    rng = np.random.default_rng(10)
    chosen, edge = rng.integers(0, len(large_box), RAYS), rng.integers(0, 3, RAYS)
    start, end = large_box[chosen, edge].astype(np.float64), large_box[chosen, (edge + 1) % 3].astype(np.float64)
    origins, directions, distance = rays_towards(start + rng.uniform(0.0, 1.0, (RAYS, 1)) * (end - start), rng)
    scene = embree.EmbreeScene(large_box, robust=True)
    t, prim, _, _ = trace(scene.handle, embree.ray_scratch(), origins, directions, np.full(RAYS, 1e30, np.float32))
    scene.close()

    assert np.all(prim >= 0)
    np.testing.assert_allclose(t, distance, rtol=1e-4)


def test_empty_scene_misses_everything(cornell_rays):
    _, origins, directions = cornell_rays
    scene = embree.EmbreeScene(np.zeros((0, 3, 3), np.float32))
    scratch = embree.ray_scratch()
    far = np.full(RAYS, 1e30, np.float32)
    t, prim, _, _ = trace(scene.handle, scratch, origins, directions, far)
    assert np.all(prim == -1) and np.all(np.isinf(t))
    assert not occlusion(scene.handle, scratch, origins, directions, far).any()
    scene.close()
    scene.close()  # idempotent


def test_scratch_is_aligned_and_holds_a_ray_hit():
    for _ in range(8):
        floats, words = embree.ray_scratch()
        assert floats.dtype == np.float32 and words.dtype == np.uint32 and floats.flags.c_contiguous
        assert floats.ctypes.data == words.ctypes.data  # two views of one buffer
        assert floats.ctypes.data % 16 == 0 and floats.nbytes >= 96


def test_library_search_names_the_folders_and_patterns(tmp_path):
    empty, other = tmp_path / "empty", tmp_path / "other"
    empty.mkdir()
    with pytest.raises(ImportError) as raised:
        embree.find_library([empty, other], ["libembree4*.so*", "embree4*.dll"])
    message = str(raised.value)
    for folder in (empty, other):
        for pattern in ("libembree4*.so*", "embree4*.dll"):
            assert str(folder / pattern) in message


def test_library_search_finds_the_wheels_library():
    folders, patterns = embree.embreex_library_search()
    assert embree.find_library(folders, patterns).name.startswith("libembree4")


KERNEL = """
import json
import sys

import numpy as np

from troupe.backend.render import embree
from troupe.backend.render.jit import njit


@njit
def first_hit(handle, scratch):
    return embree.intersect(handle, scratch, 0.25, 0.25, -1.0, 0.0, 0.0, 1.0, 0.0, 10.0)


scene = embree.EmbreeScene(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32))
t, prim, u, v = first_hit(scene.handle, embree.ray_scratch())
json.dump({"hit": [float(t), int(prim), float(u), float(v)],
           "hits": sum(first_hit.stats.cache_hits.values()), "misses": sum(first_hit.stats.cache_misses.values()),
           "intersect_compiled": len(embree.intersect.overloads), "cache": first_hit.stats.cache_path},
          sys.stdout)
"""


def test_kernel_loads_from_cache_in_a_fresh_process(tmp_path):
    script = tmp_path / "kernel.py"
    script.write_text(KERNEL)
    env = dict(os.environ, TROUPE_KERNEL_CACHE=str(tmp_path / "cache"))

    def run():
        done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    # An edit to render/ between the two runs (someone else's, in a shared tree) moves the cache to a new folder;
    # only a pair of runs on the same sources tells.
    for _ in range(3):
        first, second = run(), run()
        if first["cache"] == second["cache"]:
            break
    assert first["misses"] == 1 and first["hits"] == 0
    assert second["hits"] == 1 and second["misses"] == 0
    assert second["intersect_compiled"] == 0  # the callee came with the cached kernel, not compiled again
    assert first["hit"] == second["hit"]
    assert first["hit"][1] == 0 and first["hit"] == pytest.approx([1.0, 0, 0.25, 0.25], rel=1e-6)
