"""Which rasterizer owns a tile, and the payloads of the messages between the owners and the master.

With k > 1 owners (issue 24: one master cannot take in the TILEs of a thousand actors), each tile rectangle has
one owner, found from the rectangle alone so that the master, every rendering actor and the owners agree without a
table on the wire: the image in raster order of pixels is cut into k bands of near-equal area, and a tile belongs
to the band that holds its first pixel. Every unit of a tile has the same first pixel, so a tile's sample ranges
meet at one owner and are summed in order there; a tile whose owner is lost goes to the master instead.

    OWNERSHIP  {"render", "frame", "features", "units", "actors"}: "units" an int64 (n, 8) array of work units
               (`unit_to_wire` rows), the tiles' units this owner sums; "actors" every rendering actor's name
    TILE_DONE  {"frame", "units", "seconds", "tracers"}: unit ids whose tiles the owner took in, each with its
               trace seconds and the actor that traced it (the master's liveness and grace periods use both)
    REGION     {"frame", "rects", "sums", "alpha", "nonfinite"}: "rects" an int64 (n, 6) array of
               [x0, y0, x1, y1, samples, rays] per finished tile, "sums" their float64 (layers, h, w, 3) sums,
               "alpha" their float64 (h, w) alpha sums or None each
"""
from __future__ import annotations

import numpy as np

from .payloads import PayloadError, is_int, require, unit_from_wire
from ..render.work import WorkUnit

MASTER = "master"


def owner_names(count: int) -> list[str]:
    """The owners' actor names; none for one owner, which is the master itself."""
    return [f"owner-{i}" for i in range(count)] if count > 1 else []


def owner_index(unit: WorkUnit, width: int, height: int, count: int) -> int:
    """The band of `count` that owns `unit`'s tile: the band of the tile's first pixel in raster order."""
    return (unit.y0 * width + unit.x0) * count // (width * height)


def owner_of(unit: WorkUnit, width: int, height: int, owners: list[str], lost=()) -> str:
    """The actor that sums `unit`'s tile: its band's owner, or the master where there are none or it is lost."""
    if not owners:
        return MASTER
    owner = owners[owner_index(unit, width, height, len(owners))]
    return MASTER if owner in lost else owner


def units_to_array(units: list[WorkUnit]) -> np.ndarray:
    return np.array([[u.unit_id, u.frame, u.x0, u.y0, u.x1, u.y1, u.s0, u.s1] for u in units],
                    np.int64).reshape(-1, 8)


def units_from_array(value: object) -> list[WorkUnit]:
    if not isinstance(value, np.ndarray) or value.dtype.kind != "i" or value.ndim != 2 or value.shape[1] != 8:
        raise PayloadError(f"work units travel as an integer (n, 8) array, not {value!r:.80}")
    return [unit_from_wire(row) for row in value.tolist()]


def ownership_from_wire(value: object) -> tuple[int, int, bool, list[WorkUnit], list[str]]:
    """(render, frame, features, units, actors) of an OWNERSHIP payload."""
    p = require(value, ("render", "frame", "features", "units", "actors"), "OWNERSHIP")
    if not is_int(p["render"]) or not is_int(p["frame"]) or not isinstance(p["features"], bool) or \
            not isinstance(p["actors"], list) or not all(isinstance(a, str) for a in p["actors"]):
        raise PayloadError(f"OWNERSHIP needs integer render and frame, a features flag and actor names: {p!r:.120}")
    return int(p["render"]), int(p["frame"]), p["features"], units_from_array(p["units"]), p["actors"]


def tile_done_from_wire(value: object) -> tuple[int, list[int], list[float], list[str]]:
    """(frame, unit ids, seconds, tracers) of a TILE_DONE payload."""
    p = require(value, ("frame", "units", "seconds", "tracers"), "TILE_DONE")
    units, seconds, tracers = p["units"], p["seconds"], p["tracers"]
    if not is_int(p["frame"]) or not isinstance(units, list) or not isinstance(seconds, list) or \
            not isinstance(tracers, list) or not len(units) == len(seconds) == len(tracers) or \
            not all(is_int(u) for u in units) or not all(isinstance(t, str) for t in tracers) or \
            not all(isinstance(s, float) and 0.0 <= s < float("inf") for s in seconds):
        raise PayloadError(f"TILE_DONE needs lists of unit ids, finite seconds and actor names: {p!r:.120}")
    return int(p["frame"]), [int(u) for u in units], seconds, tracers


def region_to_wire(frame: int, tiles: list, nonfinite: int) -> dict:
    """A REGION payload from `Rasterizer.finished_tiles()`."""
    rects = np.array([[*rect, samples, rays] for rect, _, samples, rays, _ in tiles], np.int64).reshape(-1, 6)
    return {"frame": frame, "rects": rects, "sums": [t[1] for t in tiles], "alpha": [t[4] for t in tiles],
            "nonfinite": nonfinite}


def region_from_wire(value: object) -> tuple[int, list, int]:
    """(frame, [(rect, sums, samples, rays, alpha)], nonfinite) of a REGION payload; the shapes are the master's
    rasterizer's to check (`Rasterizer.install`)."""
    p = require(value, ("frame", "rects", "sums", "alpha", "nonfinite"), "REGION")
    rects, sums, alpha = p["rects"], p["sums"], p["alpha"]
    if not is_int(p["frame"]) or not is_int(p["nonfinite"]) or not isinstance(rects, np.ndarray) or \
            rects.dtype.kind != "i" or rects.ndim != 2 or rects.shape[1] != 6 or not isinstance(sums, list) or \
            not isinstance(alpha, list) or not len(rects) == len(sums) == len(alpha) or \
            not all(isinstance(s, np.ndarray) for s in sums) or \
            not all(a is None or isinstance(a, np.ndarray) for a in alpha):
        raise PayloadError(f"REGION needs (n, 6) tile rows with a sums array and an alpha or None each: {p!r:.120}")
    tiles = [((x0, y0, x1, y1), s, samples, rays, a)
             for (x0, y0, x1, y1, samples, rays), s, a in zip(rects.tolist(), sums, alpha)]
    return int(p["frame"]), tiles, int(p["nonfinite"])
