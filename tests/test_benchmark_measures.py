"""The benchmarks' own measurements measure what they say: every unit paired, every query counted."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from troupe.backend.scene.usd_loader import load_usd
from troupe.backend.render.work import RenderSettings

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import embree_floor  # noqa: E402
import speed  # noqa: E402


@pytest.mark.slow
def test_the_paired_overhead_pairs_every_unit_and_composes_its_parts():
    settings = RenderSettings(64, 64, spp=4, max_depth=3)
    measured = speed.run_paired_overhead(load_usd(speed.CORNELL_USD), settings, rounds=2)
    assert measured["units"] == 4 and measured["rounds"] == 2
    assert measured["trace_alone_seconds"] > 0 and measured["trace_in_actor_seconds"] > 0
    assert measured["slowdown"] == pytest.approx(
        measured["trace_in_actor_seconds"] / measured["trace_alone_seconds"] - 1.0)
    assert 0.0 <= measured["not_tracing"] < 1.0 and 0.0 <= measured["frame_fixed"] < 1.0
    composed = (1 + measured["slowdown"]) / (1 - measured["not_tracing"]) / (1 - measured["frame_fixed"]) - 1
    assert measured["total"] == pytest.approx(composed)


def test_rays_per_path_counts_both_queries():
    scene = load_usd(speed.CORNELL_USD)
    counts = embree_floor.rays_per_path(scene, spp=1)
    # Every path casts its camera ray; a closed box keeps most paths going to the depth limit.
    assert 2.0 < counts["intersect"] <= 5.0 and 1.0 < counts["occluded"] <= 4.0
    assert counts["occluded"] < counts["intersect"]


def test_query_costs_are_measured_for_each_query():
    scene = load_usd(speed.CORNELL_USD)
    from troupe.backend.render.tracer import PathTracer

    geometry = PathTracer(scene, RenderSettings(8, 8)).geometry
    rng = np.random.default_rng(0)
    origins = np.full((4096, 3), 278.0)
    directions = rng.standard_normal((4096, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    cost = embree_floor.ns_per_ray(geometry, origins, directions, repeats=1)
    assert set(cost) == set(embree_floor.QUERIES) and all(np.isfinite(v) and v > 0 for v in cost.values())
