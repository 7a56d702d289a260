"""The payloads of the frame protocol's messages as plain wire values, and their checked readers.

Every reader raises `PayloadError` naming what is wrong, so an actor can reject a malformed message and keep
running. The shapes, by message type:

    SCENE              {"render", "frame", "hash", "settings", "scene", "groups"?}; "scene" is what the host's scene
                       opener understands: {"arrays", "meta"} inline, or a host-specific handle such as shared
                       memory; the optional "groups" maps each array group to its digest (see `group_digests`):
                       an actor keeps its BVH when the "geometry" digest is the one it was built for
    HELLO (reply)      {"render", "hash", "load", "bvh", "bvh_built"}: the actor holds the scene and its BVH;
                       "bvh_built" is true where it built the BVH anew for this SCENE
    RAY                a work unit: [unit_id, frame, x0, y0, x1, y1, s0, s1]
    TILE               {"unit", "even", "odd", "seconds", "rays", "albedo"?, "normal"?, "alpha"?}; the denoising
                       features "albedo" and "normal", and a transparent film's "alpha", travel only when the
                       frame's settings ask for them
    END_OF_FRAME       {"frame", "round", "steal", "hops", "lost"}
    STEAL              {"thief", "frame", "ticket", "hops", "direction", "lost"}
    TRANSFER           {"frame", "ticket", "units"}: an empty list of units says the steal failed
    TERMINATE_REQUEST  {"frame", "round"}
    TERMINATE_ACK      {"frame"}
    STATS              see `RenderingActor` (per-actor counters of one frame)
    ERROR              {"actor", "type", "error", "fatal", ...}
    COMPILING          {}: the actor compiles the tracer (a host that has none of its kernels) before it reads its mail
"""
from __future__ import annotations

import math

import numpy as np

from ..render.work import BOUNCE_KINDS, RenderSettings, TileResult, WorkUnit


class PayloadError(ValueError):
    """A message whose payload does not have the shape its type requires."""


def unit_to_wire(unit: WorkUnit) -> list[int]:
    return [unit.unit_id, unit.frame, unit.x0, unit.y0, unit.x1, unit.y1, unit.s0, unit.s1]


def unit_from_wire(value: object) -> WorkUnit:
    if not isinstance(value, (list, tuple)) or len(value) != 8 or not all(is_int(v) for v in value):
        raise PayloadError(f"a work unit is 8 integers [unit_id, frame, x0, y0, x1, y1, s0, s1], not {value!r:.80}")
    unit = WorkUnit(*(int(v) for v in value))
    if unit.unit_id < 0 or unit.frame < 0:  # the samplers hash the frame as an unsigned number
        raise PayloadError(f"work unit {unit.unit_id} of frame {unit.frame}: ids and frames are never negative")
    if unit.x0 < 0 or unit.y0 < 0 or unit.s0 < 0 or unit.width <= 0 or unit.height <= 0 or unit.samples <= 0:
        raise PayloadError(f"work unit {unit.unit_id} has an empty or negative range: {list(value)}")
    return unit


def check_unit_within(unit: WorkUnit, settings: RenderSettings) -> None:
    """A work unit must lie inside its frame's image and samples, which bounds what tracing it allocates."""
    if unit.x1 > settings.width or unit.y1 > settings.height or unit.s1 > settings.spp:
        raise PayloadError(f"work unit {unit.unit_id} [{unit.x0}, {unit.x1}) × [{unit.y0}, {unit.y1}), samples "
                           f"[{unit.s0}, {unit.s1}) lies outside the frame's {settings.width}×{settings.height} "
                           f"pixels at {settings.spp} spp")


# Light-path settings, which a frame's settings may leave out (RenderSettings' defaults: no limits, no clamp).
LIGHT_PATH_INTS = tuple(f"{kind}_bounces" for kind in BOUNCE_KINDS)
LIGHT_PATH_FLOATS = ("clamp_direct", "clamp_indirect")


def settings_to_wire(settings: RenderSettings) -> dict:
    return {"width": settings.width, "height": settings.height, "spp": settings.spp,
            "max_depth": settings.max_depth, "seed": settings.seed, "sampler": settings.sampler,
            "features": settings.features, "film_transparent": settings.film_transparent,
            **{k: getattr(settings, k) for k in LIGHT_PATH_INTS + LIGHT_PATH_FLOATS}}


def settings_from_wire(value: object) -> RenderSettings:
    fields = ("width", "height", "spp", "max_depth", "seed")
    if not isinstance(value, dict) or not all(is_int(value.get(k)) for k in fields):
        raise PayloadError(f"render settings need integer {', '.join(fields)}, not {value!r:.120}")
    sampler = value.get("sampler")
    if not isinstance(sampler, str):  # not compared with the samplers' names as it came: an array's == is no bool
        raise PayloadError(f"render settings: the sampler is a name, not {sampler!r:.40}")
    optional = {k: value[k] for k in (*LIGHT_PATH_INTS, *LIGHT_PATH_FLOATS, "film_transparent") if k in value}
    for k in LIGHT_PATH_INTS:
        if k in optional and not is_int(optional[k]):
            raise PayloadError(f"render settings: {k} must be an integer, not {optional[k]!r:.40}")
    for k in LIGHT_PATH_FLOATS:
        if k in optional and (not isinstance(optional[k], (int, float)) or isinstance(optional[k], bool)):
            raise PayloadError(f"render settings: {k} must be a number, not {optional[k]!r:.40}")
    try:  # RenderSettings checks the sampler, the flags and the ranges itself
        return RenderSettings(**{k: int(value[k]) for k in fields}, sampler=sampler, features=value.get("features"),
                              **optional)
    except ValueError as err:
        raise PayloadError(f"render settings: {err}") from None


def tile_to_wire(tile: TileResult) -> dict:
    value = {"unit": unit_to_wire(tile.unit), "even": tile.even, "odd": tile.odd, "seconds": float(tile.seconds),
             "rays": int(tile.rays)}
    if tile.albedo is not None:
        value.update(albedo=tile.albedo, normal=tile.normal)
    if tile.alpha is not None:
        value["alpha"] = tile.alpha
    return value


def tile_from_wire(value: object) -> TileResult:
    if not isinstance(value, dict):
        raise PayloadError(f"a TILE payload is a dict, not {type(value).__name__}")
    unit = unit_from_wire(value.get("unit"))
    buffers = {}
    for key in ("even", "odd", "albedo", "normal"):
        array = value.get(key)
        if array is None and key in ("albedo", "normal"):
            buffers[key] = None
            continue
        if not isinstance(array, np.ndarray) or array.shape != (unit.height, unit.width, 3) or \
                array.dtype.kind != "f":
            shape = getattr(array, "shape", type(array).__name__)
            raise PayloadError(f"TILE of unit {unit.unit_id}: {key} must be floats of shape ({unit.height}, "
                               f"{unit.width}, 3), not {getattr(array, 'dtype', '')}{shape}")
        buffers[key] = array.astype(np.float32, copy=False)
    alpha = value.get("alpha")
    if alpha is not None and (not isinstance(alpha, np.ndarray) or alpha.shape != (unit.height, unit.width) or
                              alpha.dtype.kind != "f"):
        raise PayloadError(f"TILE of unit {unit.unit_id}: alpha must be floats of shape ({unit.height}, "
                           f"{unit.width}), not {getattr(alpha, 'dtype', '')}{getattr(alpha, 'shape', '')}")
    seconds, rays = value.get("seconds", 0.0), value.get("rays", 0)
    # The master scales its time limits by the slowest unit's seconds: a value that is no time at all must not
    # reach them.
    if not isinstance(seconds, (int, float)) or isinstance(seconds, bool) or not 0.0 <= seconds < math.inf:
        raise PayloadError(f"TILE of unit {unit.unit_id}: seconds must be a finite number ≥ 0, not {seconds!r:.40}")
    if not is_int(rays) or rays < 0:
        raise PayloadError(f"TILE of unit {unit.unit_id}: rays must be an integer ≥ 0, not {rays!r:.40}")
    return TileResult(unit, buffers["even"], buffers["odd"], float(seconds), int(rays), buffers["albedo"],
                      buffers["normal"], None if alpha is None else alpha.astype(np.float32, copy=False))


def require(value: object, keys: tuple[str, ...], what: str) -> dict:
    """`value` as a dict holding at least `keys`, else PayloadError naming the message."""
    if not isinstance(value, dict):
        raise PayloadError(f"a {what} payload is a dict, not {type(value).__name__}")
    missing = [k for k in keys if k not in value]
    if missing:
        raise PayloadError(f"a {what} payload lacks {', '.join(missing)}")
    return value


def is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


# The groups a scene's arrays travel in, so that a frame re-sends only the groups that changed: in an animation the
# camera, lights or materials move far more often than the geometry, whose BVH is the costly part to rebuild.
# The images are a group of their own: a material edit re-sends only the small material tables.
GEOMETRY_ARRAYS = ("triangles", "normals", "material_ids", "double_sided", "texcoords", "corner_values")


def array_group(name: str) -> str:
    """The group of a `SceneData.to_arrays` array: "geometry", "lights", "camera", "textures" or "materials"."""
    if name in GEOMETRY_ARRAYS:
        return "geometry"
    if name.startswith("light_"):
        return "lights"
    if name.startswith("texture_"):
        return "textures"
    if name.startswith("camera."):
        return "camera"
    return "materials"


def group_arrays(arrays: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """`arrays` split by `array_group`."""
    groups: dict[str, dict[str, np.ndarray]] = {}
    for name, array in arrays.items():
        groups.setdefault(array_group(name), {})[name] = array
    return groups


def group_digests(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    """A content hash of each group's arrays (names, dtypes, shapes and bytes)."""
    import hashlib

    digests = {}
    for group, members in group_arrays(arrays).items():
        h = hashlib.sha256(group.encode())
        for name in sorted(members):
            a = np.ascontiguousarray(members[name])
            h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
            h.update(a.data)
        digests[group] = h.hexdigest()
    return digests


def scene_digest(arrays: dict[str, np.ndarray], meta: dict, groups: dict[str, str] | None = None) -> str:
    """A content hash of a scene's arrays and plain values: the same scene is never sent twice. `groups`: the
    arrays' `group_digests`, where the caller has them already (the arrays are then not hashed again)."""
    import hashlib
    import json

    groups = group_digests(arrays) if groups is None else groups
    h = hashlib.sha256(json.dumps(meta, sort_keys=True, default=repr).encode())
    h.update(json.dumps(groups, sort_keys=True).encode())
    return h.hexdigest()
