"""An importer for the Materials and Geometry Format (MGF 2.0) that writes a USD stage.

`read_mgf(path)` parses a file into an `MGFScene`: triangle meshes grouped by material (and, for emitters, by
object), the materials converted to the UsdPreviewSurface subset Troupe renders, and counts. `write_usd(scene,
path, view)` writes the stage. The MGF reference (Greg Ward, LBL, 1995) defines the semantics followed here:

- Vertices are looked up when a geometric entity uses them and transformed by the transform in effect *then*.
- `xf` arguments act on the objects left to right; a nested context's arguments are applied before its
  enclosing context's. `-a N` makes N instances, instance k applying the arguments that follow (up to the next
  `-a` or `-i`) k times; several `-a` make the product array; `-i N` repeats the following arguments N times.
  A transform with a mirror reverses the vertex order so that the surfaces keep their orientation.
- `f` polygons may hold holes through seams; they are triangulated by ear clipping. A negative radius of `sph`,
  `cyl` or `cone` turns its surface inward. `ring` faces along its centre vertex's normal.

Material approximations (the renderer has Lambertian diffuse, a GGX specular lobe, thin glass and emission):

- Colour: a CIE (x, y) chromaticity (from `cxy`, `cspec` or `cct`) and a luminous value Y (the reflectance or
  emittance) become XYZ and then linear RGB in Radiance's primaries (R 0.640 0.330, G 0.290 0.600, B 0.150 0.060)
  with the equal-energy white point, so MGF's neutral (x = y = 1/3) is grey and RGB luminance is
  0.265 R + 0.670 G + 0.065 B, as in Radiance (the converter these files came from). Out-of-gamut components are
  clipped to [0, 1] for reflectances.
- `rd` → diffuseColor. `rs rho alpha` → specular workflow with specularColor = rho × colour and roughness =
  sqrt(alpha): MGF's alpha is the RMS facet slope, which is close to GGX's alpha, and UsdPreviewSurface's
  roughness is perceptual (alpha = roughness²). A material without `rs` has specularColor 0 (purely Lambertian).
- `ed` is diffuse emittance in lumens per square metre; the emitted radiance is ed / (π · 179) W sr⁻¹ m⁻²
  (179 lm/W is Radiance's luminous efficacy of white light) times the colour → emissiveColor.
- `ts` (specular transmission) makes a thin sheet of glass (troupe:thinWalled, opacity 0): MGF's `ts` and `rs` are
  a pane's transmittance and reflectance at normal incidence (Radiance's `rad2mgf` writes them so for its `glass`),
  and `sheet_from` finds the one interface reflectance r, hence the ior, and the tint t per pass that give a sheet
  exactly those two, R = r + (1 − r)² r t² / (1 − r² t²) and T = (1 − r)² t / (1 − r² t²) (bsdfs/thin_dielectric.py);
  the sheet then follows Fresnel's law at other angles. A material that diffuses more than it transmits specularly
  (rd + td > ts) stays opaque and its ts is dropped; a sheet's rd and td are dropped. `td` (diffuse transmission) is
  not rendered. Each of these warns.
- `sides`: MGF's default is 2. Non-emissive surfaces are doubleSided as `sides` says. Emitters are one-sided unless
  the file says `sides 2` explicitly, because Radiance light sources, which these files were converted from,
  radiate from their front only and the converters write no `sides`.

Bad input: an unknown or unsupported entity is skipped with an `MGFWarning` naming the file and line; a malformed
number, a wrong argument count or an undefined vertex raises `MGFError` (a ValueError) naming the file and line.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

WHITE_EFFICACY = 179.0  # lm/W, Radiance's conversion between luminous and radiometric units


class MGFError(ValueError):
    """A malformed MGF file; the message names the file and line."""


class MGFWarning(UserWarning):
    """Input that the importer skipped or approximated; the message names the file and line."""


# ---------------------------------------------------------------- colour

def _rgb_from_xyz_matrix() -> np.ndarray:
    """XYZ → RGB for Radiance's primaries and the equal-energy white point."""
    prim = np.array([[0.640, 0.330], [0.290, 0.600], [0.150, 0.060]])
    xyz = np.column_stack([prim[:, 0] / prim[:, 1], np.ones(3), (1 - prim.sum(axis=1)) / prim[:, 1]])
    white = np.array([1.0, 1.0, 1.0])  # E: x = y = 1/3, Y = 1
    scale = np.linalg.solve(xyz.T, white)
    return np.linalg.inv(xyz.T * scale)


XYZ_TO_RGB = _rgb_from_xyz_matrix()
NEUTRAL_XY = (1.0 / 3.0, 1.0 / 3.0)


def xy_to_rgb(xy: tuple[float, float], luminance: float) -> np.ndarray:
    """Linear RGB (Radiance primaries, white E) of chromaticity `xy` with luminous value `luminance`."""
    x, y = xy
    xyz = np.array([x / y, 1.0, (1.0 - x - y) / y]) * luminance
    return np.maximum(XYZ_TO_RGB @ xyz, 0.0)


def _lobe(lam, mu, s_lo, s_hi):
    s = np.where(lam < mu, s_lo, s_hi)
    return np.exp(-0.5 * ((lam - mu) / s) ** 2)


def cie_cmf(lam: np.ndarray) -> np.ndarray:
    """CIE 1931 colour-matching functions (N, 3), Wyman, Sloan & Shirley's multi-lobe fit (JCGT 2013)."""
    xb = 1.056 * _lobe(lam, 599.8, 37.9, 31.0) + 0.362 * _lobe(lam, 442.0, 16.0, 26.7) \
        - 0.065 * _lobe(lam, 501.1, 20.4, 26.2)
    yb = 0.821 * _lobe(lam, 568.8, 46.9, 40.5) + 0.286 * _lobe(lam, 530.9, 16.3, 31.1)
    zb = 1.217 * _lobe(lam, 437.0, 11.8, 36.0) + 0.681 * _lobe(lam, 459.0, 26.0, 13.8)
    return np.stack([xb, yb, zb], axis=-1)


def spectrum_xy(lam: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    xyz = (cie_cmf(lam) * values[:, None]).sum(axis=0)
    total = xyz.sum()
    if total <= 0:
        raise ValueError("spectrum has no visible energy")
    return float(xyz[0] / total), float(xyz[1] / total)


def blackbody_xy(kelvin: float) -> tuple[float, float]:
    lam = np.arange(380.0, 781.0, 5.0)
    metres = lam * 1e-9
    c2 = 1.4388e-2  # m·K
    planck = 1.0 / (metres ** 5 * np.expm1(c2 / (metres * kelvin)))
    return spectrum_xy(lam, planck)


# ---------------------------------------------------------------- materials

@dataclass
class Material:
    """An MGF material context; each component keeps the colour that was current when it was set."""

    name: str
    sides: int = 2
    sides_given: bool = False
    rd: float = 0.0
    rd_xy: tuple = NEUTRAL_XY
    td: float = 0.0
    td_xy: tuple = NEUTRAL_XY
    ed: float = 0.0
    ed_xy: tuple = NEUTRAL_XY
    rs: float = 0.0
    rs_xy: tuple = NEUTRAL_XY
    rs_alpha: float = 0.0
    ts: float = 0.0
    ts_xy: tuple = NEUTRAL_XY
    ts_alpha: float = 0.0
    ior: float = 0.0

    def snapshot(self) -> tuple:
        return tuple(getattr(self, k) for k in self.__dataclass_fields__)

    def copy(self, name: str) -> "Material":
        m = Material(*self.snapshot())
        m.name = name
        return m

    @property
    def emissive(self) -> bool:
        return self.ed > 0.0

    @property
    def clear(self) -> bool:
        """Whether it is a sheet of glass: it transmits specularly more than it diffuses."""
        return self.ts > 0.0 and self.ts >= self.rd + self.td and not self.emissive


def _sheet_tint(r: float, transmittance: float) -> float:
    """The tint t per pass with which a sheet of interface reflectance r transmits `transmittance` at normal
    incidence: the positive root of T r² t² + (1 − r)² t − T = 0, in the form that stays exact as r → 0."""
    a = (1.0 - r) ** 2
    return 2.0 * transmittance / (a + math.sqrt(a * a + 4.0 * (transmittance * r) ** 2))


def _sheet_reflectance(r: float, t: float) -> float:
    return r + (1.0 - r) ** 2 * r * t * t / (1.0 - r * r * t * t)


def _vec3(v) -> str:
    return "(" + ", ".join(f"{float(c):.4f}" for c in v) + ")"


def sheet_from(reflectance: float, transmittance: np.ndarray) -> tuple[float, np.ndarray, bool]:
    """(ior, tint per colour, exact) of the thin sheet whose reflectance and transmittance at normal incidence are
    `reflectance` and `transmittance` (per colour; its luminance decides r). Where no sheet can do both (R + T
    above what a clear sheet gives), the tint is 1 and `exact` is False: the sheet keeps the reflectance."""
    target = 0.265 * transmittance[0] + 0.670 * transmittance[1] + 0.065 * transmittance[2]
    lo, hi = 0.0, min(max(reflectance, 0.0), 0.999)
    for _ in range(100):  # R(r, t(r)) grows with r: bisect for R = reflectance
        r = 0.5 * (lo + hi)
        if _sheet_reflectance(r, min(_sheet_tint(r, target), 1.0)) < reflectance:
            lo = r
        else:
            hi = r
    r = 0.5 * (lo + hi)
    tint = np.array([_sheet_tint(r, float(c)) for c in transmittance])
    exact = bool((tint <= 1.005).all())  # (a colour a little off neutral may ask a clear sheet for 0.1 % more)
    root = math.sqrt(r)
    return (1.0 + root) / (1.0 - root), np.minimum(tint, 1.0), exact


@dataclass
class SurfaceMaterial:
    """The UsdPreviewSurface inputs for one MGF material state; `sheet` (ior, tint) makes it a thin glass."""

    name: str
    diffuse: np.ndarray
    emission: np.ndarray  # radiance, W sr⁻¹ m⁻²
    specular: np.ndarray
    roughness: float
    double_sided: bool
    sheet: tuple[float, np.ndarray] | None = None

    @classmethod
    def from_mgf(cls, m: Material, name: str) -> "SurfaceMaterial":
        diffuse = np.minimum(xy_to_rgb(m.rd_xy, m.rd), 1.0)
        specular = np.minimum(xy_to_rgb(m.rs_xy, m.rs), 1.0)
        emission = xy_to_rgb(m.ed_xy, m.ed / (math.pi * WHITE_EFFICACY))
        double = m.sides == 2 and (m.sides_given or not m.emissive)
        if m.clear:
            ior, tint, _ = sheet_from(m.rs, xy_to_rgb(m.ts_xy, m.ts))
            zero = np.zeros(3)
            return cls(name, zero, emission, zero, 0.0, True, (ior, tint))
        return cls(name, diffuse, emission, specular, math.sqrt(max(m.rs_alpha, 0.0)), double)


# ---------------------------------------------------------------- transforms

def _rotation(axis: int, degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(4)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def parse_xform(args: list[str], number) -> list[np.ndarray]:
    """The 4×4 matrices (column vectors) of an MGF transform specification, one per array instance.

    `number(text)` converts an argument, raising MGFError for a malformed one.
    """
    segments: list[tuple[str, int, list[np.ndarray]]] = [("i", 1, [])]  # (kind, count, ops)
    k = 0

    def take(n):
        nonlocal k
        if k + n > len(args):
            raise ValueError(f"transform argument {args[k - 1]} needs {n} values")
        vals = [number(a) for a in args[k:k + n]]
        k += n
        return vals

    while k < len(args):
        flag = args[k]
        k += 1
        ops = segments[-1][2]
        if flag == "-t":
            m = np.eye(4)
            m[:3, 3] = take(3)
            ops.append(m)
        elif flag in ("-rx", "-ry", "-rz"):
            ops.append(_rotation("xyz".index(flag[2]), take(1)[0]))
        elif flag == "-s":
            ops.append(np.diag([*[take(1)[0]] * 3, 1.0]))
        elif flag in ("-mx", "-my", "-mz"):
            m = np.eye(4)
            m["xyz".index(flag[2]), "xyz".index(flag[2])] = -1.0
            ops.append(m)
        elif flag in ("-a", "-i"):
            count = take(1)[0]
            if count != int(count) or count < 1:
                raise ValueError(f"{flag} needs a positive integer, not {count}")
            segments.append((flag[1], int(count), []))
        else:
            raise ValueError(f"unknown transform argument {flag!r}")

    instances = [np.eye(4)]
    for kind, count, ops in segments:
        step = np.eye(4)
        for op in ops:
            step = op @ step
        if kind == "i":
            whole = np.linalg.matrix_power(step, count)
            instances = [whole @ m for m in instances]
        else:
            powers = [np.linalg.matrix_power(step, i) for i in range(count)]
            instances = [p @ m for m in instances for p in powers]
    return instances


# ---------------------------------------------------------------- tessellation

def _segments(radius: float, tolerance: float, max_segments: int) -> int:
    """Segments around a circle of `radius` so that a chord strays from the arc by at most `tolerance`."""
    r = abs(radius)
    if r <= tolerance:
        return 8
    return int(min(max(math.ceil(math.pi / math.acos(1.0 - tolerance / r)), 8), max_segments))


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing `axis` (unit) to a right-handed orthonormal frame (u, v, axis)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, axis)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def _grid_triangles(rows: int, cols: int) -> np.ndarray:
    """Triangles of a (rows+1) × cols vertex grid that wraps around in the column direction."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = r * cols + c
    b = r * cols + (c + 1) % cols
    d = (r + 1) * cols + c
    e = (r + 1) * cols + (c + 1) % cols
    return np.concatenate([np.stack([a, b, e], -1).reshape(-1, 3), np.stack([a, e, d], -1).reshape(-1, 3)])


def tessellate_frustum(p0, r0, p1, r1, n: int):
    """An open cone frustum from (p0, r0) to (p1, r1); radii ≥ 0; faces outward. Returns points, normals, tris."""
    axis = p1 - p0
    length = np.linalg.norm(axis)
    w = axis / length
    u, v = _frame(w)
    phi = 2 * math.pi * np.arange(n) / n
    ring = np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v)
    points = np.concatenate([p0 + r0 * ring, p1 + r1 * ring])
    slope = (r0 - r1) / length  # the normal tilts towards the narrow end
    normal = ring + slope * w
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tris = _grid_triangles(1, n)
    if r0 == 0:  # at an apex, half of each quad has no area
        tris = tris[n:]
    elif r1 == 0:
        tris = tris[:n]
    return points, np.concatenate([normal, normal]), tris


def tessellate_sphere(center, radius: float, n: int):
    """A UV sphere with n segments around and n/2 bands, vertices on the surface, facing outward."""
    bands = max(n // 2, 2)
    theta = math.pi * np.arange(1, bands) / bands
    phi = 2 * math.pi * np.arange(n) / n
    body = np.stack([np.outer(np.sin(theta), np.cos(phi)), np.outer(np.sin(theta), np.sin(phi)),
                     np.outer(np.cos(theta), np.ones(n))], -1).reshape(-1, 3)
    normals = np.concatenate([[[0.0, 0.0, 1.0]], body, [[0.0, 0.0, -1.0]]])
    i = np.arange(n)
    last, south = 1 + (bands - 2) * n, len(normals) - 1
    # rows run north to south, so the shared grid winding faces inward and is reversed here
    tris = [np.stack([np.zeros(n, int), 1 + i, 1 + (i + 1) % n], -1),
            _grid_triangles(bands - 2, n)[:, ::-1] + 1,
            np.stack([np.full(n, south), last + (i + 1) % n, last + i], -1)]
    return center + radius * normals, normals, np.concatenate(tris)


def tessellate_ring(center, normal, r_in: float, r_out: float, n: int):
    """A flat annulus (a disk when r_in is 0) facing along `normal`."""
    u, v = _frame(normal)
    phi = 2 * math.pi * np.arange(n) / n
    circle = np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v)
    if r_in <= 0:
        points = np.concatenate([center[None], center + r_out * circle])
        i = np.arange(n)
        tris = np.stack([np.zeros(n, int), 1 + i, 1 + (i + 1) % n], -1)
    else:
        points = np.concatenate([center + r_in * circle, center + r_out * circle])
        tris = _grid_triangles(1, n)[:, ::-1]
    return points, np.broadcast_to(normal, points.shape).copy(), tris


def triangulate_polygon(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (indices into `points`) of a planar polygon that may hold seamed holes, and its unit normal.

    The triangles keep the polygon's winding. Convex polygons are fanned; others are ear-clipped.
    """
    n = len(points)
    normal = np.cross(points, np.roll(points, -1, axis=0)).sum(axis=0)  # Newell's method: twice the area
    length = np.linalg.norm(normal)
    if length == 0:
        return np.zeros((0, 3), int), normal
    normal /= length
    if n == 3:
        return np.array([[0, 1, 2]]), normal
    u, v = _frame(normal)
    xy = np.stack([points @ u, points @ v], -1)  # counter-clockwise in this plane
    edge = np.roll(xy, -1, axis=0) - xy
    before = np.roll(edge, 1, axis=0)
    # The 2-D cross product written out: numpy 2 deprecates np.cross of 2-vectors.
    turn = np.arctan2(before[:, 0] * edge[:, 1] - before[:, 1] * edge[:, 0], (before * edge).sum(-1))
    if np.all(turn > -1e-9) and np.all(np.abs(turn) < math.pi - 1e-9) and abs(turn.sum() - 2 * math.pi) < 1e-6:
        i = np.arange(1, n - 1)
        return np.stack([np.zeros(n - 2, int), i, i + 1], -1), normal
    return _ear_clip(xy), normal


def _ear_clip(xy: np.ndarray) -> np.ndarray:
    scale = np.abs(xy).max() or 1.0
    eps = 1e-12 * scale * scale
    remaining = list(range(len(xy)))
    tris = []
    guard = 0
    while len(remaining) > 3 and guard < 4 * len(xy) ** 2:
        guard += 1
        m = len(remaining)
        clipped = False
        for k in range(m):
            ia, ib, ic = remaining[k - 1], remaining[k], remaining[(k + 1) % m]
            a, b, c = xy[ia], xy[ib], xy[ic]
            area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
            if area < -eps:
                continue  # reflex
            if area <= eps:  # collinear (or a seam's turning point): drop the vertex, no triangle
                if np.allclose(a, c) or np.dot(b - a, c - b) >= 0:
                    remaining.pop(k)
                    clipped = True
                    break
                continue
            others = xy[[i for i in remaining if i not in (ia, ib, ic)]]
            others = others[~(np.all(np.isclose(others, a), 1) | np.all(np.isclose(others, b), 1)
                              | np.all(np.isclose(others, c), 1))]
            if len(others):
                d1 = (b[0] - a[0]) * (others[:, 1] - a[1]) - (b[1] - a[1]) * (others[:, 0] - a[0])
                d2 = (c[0] - b[0]) * (others[:, 1] - b[1]) - (c[1] - b[1]) * (others[:, 0] - b[0])
                d3 = (a[0] - c[0]) * (others[:, 1] - c[1]) - (a[1] - c[1]) * (others[:, 0] - c[0])
                if np.any((d1 >= -eps) & (d2 >= -eps) & (d3 >= -eps)):
                    continue
            tris.append((ia, ib, ic))
            remaining.pop(k)
            clipped = True
            break
        if not clipped:  # no ear: the polygon is self-overlapping; fan what is left rather than lose it
            break
    if len(remaining) >= 3:
        tris += [(remaining[0], remaining[i], remaining[i + 1]) for i in range(1, len(remaining) - 1)]
    return np.array(tris, int).reshape(-1, 3)


# ---------------------------------------------------------------- the scene

@dataclass
class MeshGroup:
    """Triangles that share a material; emitters get one group per MGF object."""

    name: str
    material: int
    points: list = field(default_factory=list)
    normals: list = field(default_factory=list)
    triangles: list = field(default_factory=list)
    count: int = 0  # vertices so far

    def add(self, points, normals, triangles):
        self.points.append(np.asarray(points, np.float64))
        self.normals.append(np.asarray(normals, np.float64))
        self.triangles.append(np.asarray(triangles, np.int64) + self.count)
        self.count += len(points)

    def arrays(self):
        return (np.concatenate(self.points), np.concatenate(self.normals), np.concatenate(self.triangles))


@dataclass
class MGFScene:
    """What `read_mgf` found: mesh groups, their materials, counts and warnings."""

    groups: list[MeshGroup]
    materials: list[SurfaceMaterial]
    primitives: dict[str, int]  # geometric entity → instances made (after arrays)
    objects: int  # named `o` contexts
    glass_surfaces: int  # surfaces of thin glass (`ts`)
    warnings: list[str]

    @property
    def emitters(self) -> list[MeshGroup]:
        return [g for g in self.groups if np.any(self.materials[g.material].emission > 0)]

    @property
    def triangle_count(self) -> int:
        return sum(len(t) for g in self.groups for t in g.triangles)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.concatenate([p for g in self.groups for p in g.points])
        return pts.min(axis=0), pts.max(axis=0)


def prim_name(text: str) -> str:
    """`text` made a valid USD prim name."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return name if name[:1].isalpha() or name[:1] == "_" else "n_" + name


_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
GEOMETRY = ("f", "sph", "cyl", "cone", "ring")
UNSUPPORTED = ("prism", "torus", "ies", "cmix")


class _Reader:
    def __init__(self, chord_tolerance: float, max_segments: int):
        self.tolerance = chord_tolerance
        self.max_segments = max_segments
        self.vertices: dict[str, list] = {}
        self.vertex = [np.zeros(3), None]  # the current vertex context: [position, normal or None]
        self.colors: dict[str, list] = {}
        self.color = [NEUTRAL_XY]
        self.materials: dict[str, Material] = {}
        self.material = Material("default")
        self.objects: list[str] = []
        self.object_count = 0
        self.xf_stack: list[list[np.ndarray]] = [[np.eye(4)]]
        self.surface_ids: dict[tuple, int] = {}
        self.surfaces: list[SurfaceMaterial] = []
        self.groups: dict[tuple, MeshGroup] = {}
        self.primitives = dict.fromkeys(GEOMETRY, 0)
        self.glass_surfaces = 0
        self.warnings: list[str] = []
        self.warned_materials: set = set()
        self.where = ""

    # --- diagnostics
    def warn(self, message: str):
        text = f"{self.where}: {message}"
        self.warnings.append(text)
        warnings.warn(text, MGFWarning, stacklevel=4)

    def error(self, message: str) -> MGFError:
        return MGFError(f"{self.where}: {message}")

    def number(self, text: str) -> float:
        if not _NUMBER.match(text):
            raise self.error(f"malformed number {text!r}")
        return float(text)

    def numbers(self, args: list[str], count: int, entity: str) -> list[float]:
        if len(args) != count:
            raise self.error(f"{entity} takes {count} numbers, got {len(args)}")
        return [self.number(a) for a in args]

    def lookup(self, name: str) -> list:
        try:
            return self.vertices[name]
        except KeyError:
            raise self.error(f"undefined vertex {name!r}") from None

    # --- the file
    def read(self, path: Path):
        text = path.read_text(errors="replace")
        lines = text.split("\n")
        i = 0
        while i < len(lines):
            start = i
            line = lines[i]
            while line.endswith("\\") and i + 1 < len(lines):
                i += 1
                line = line[:-1] + " " + lines[i]
            i += 1
            words = line.split()
            if not words or words[0].startswith("#"):
                continue
            self.where = f"{path}:{start + 1}"
            handler = getattr(self, "e_" + words[0], None)
            if handler is None:
                if words[0] in UNSUPPORTED:
                    self.warn(f"unsupported MGF entity {words[0]!r} skipped")
                else:
                    self.warn(f"unknown entity {words[0]!r} skipped")
                continue
            handler(words[1:], path)

    # --- contexts
    def e_o(self, args, path):
        if args:
            self.objects.append(args[0])
            self.object_count += 1
        elif self.objects:
            self.objects.pop()
        else:
            self.warn("'o' closes no object")

    def e_xf(self, args, path):
        if not args:
            if len(self.xf_stack) == 1:
                self.warn("'xf' closes no transform")
            else:
                self.xf_stack.pop()
            return
        self.push_xf(args)

    def push_xf(self, args):
        try:
            local = parse_xform(args, self.number)
        except MGFError:
            raise
        except ValueError as exc:
            raise self.error(str(exc)) from None
        self.xf_stack.append([outer @ inner for outer in self.xf_stack[-1] for inner in local])

    def e_i(self, args, path):
        if not args:
            raise self.error("'i' needs a file name")
        target = (path.parent / args[0])
        if not target.exists():
            raise self.error(f"included file {args[0]!r} not found")
        if len(args) > 1:
            self.push_xf(args[1:])
        where = self.where
        self.read(target)
        self.where = where
        if len(args) > 1:
            self.xf_stack.pop()

    def _context(self, args, table, make, copy, entity):
        """The get/set rules shared by `c`, `m` and `v`: `x`, `x id`, `x id =`, `x id = template`."""
        if not args:
            return make("")
        name = args[0]
        if len(args) == 1:
            if name not in table:
                raise self.error(f"undefined {entity} {name!r}")
            return table[name]
        if args[1] != "=" or len(args) > 3:
            raise self.error(f"malformed {entity} context")
        if len(args) == 3:
            if args[2] not in table:
                raise self.error(f"undefined {entity} {args[2]!r}")
            table[name] = copy(table[args[2]], name)
        else:
            table[name] = make(name)
        return table[name]

    def e_c(self, args, path):
        self.color = self._context(args, self.colors, lambda n: [NEUTRAL_XY], lambda c, n: list(c), "colour")

    def e_cxy(self, args, path):
        x, y = self.numbers(args, 2, "cxy")
        if not (0 < y and x >= 0 and x + y <= 1):
            raise self.error(f"chromaticity ({x}, {y}) is outside the spectrum locus triangle")
        self.color[0] = (x, y)

    def e_cspec(self, args, path):
        if len(args) < 4:
            raise self.error("cspec needs l_min, l_max and at least two values")
        vals = [self.number(a) for a in args]
        lam = np.linspace(vals[0], vals[1], len(vals) - 2)
        try:
            self.color[0] = spectrum_xy(lam, np.array(vals[2:]))
        except ValueError as exc:
            raise self.error(str(exc)) from None

    def e_cct(self, args, path):
        (kelvin,) = self.numbers(args, 1, "cct")
        if kelvin <= 0:
            raise self.error("cct needs a positive temperature")
        self.color[0] = blackbody_xy(kelvin)

    def e_m(self, args, path):
        self.material = self._context(args, self.materials, Material, Material.copy, "material")

    def e_sides(self, args, path):
        (sides,) = self.numbers(args, 1, "sides")
        if sides not in (1, 2):
            raise self.error("sides must be 1 or 2")
        self.material.sides, self.material.sides_given = int(sides), True

    def _component(self, key, args, count):
        vals = self.numbers(args, count, key)
        if not 0 <= vals[0] <= (math.inf if key == "ed" else 1):
            raise self.error(f"{key} {vals[0]} is out of range")
        setattr(self.material, key, vals[0])
        setattr(self.material, key + "_xy", self.color[0])
        if count == 2:
            setattr(self.material, key + "_alpha", vals[1])

    def e_rd(self, args, path):
        self._component("rd", args, 1)

    def e_td(self, args, path):
        self._component("td", args, 1)

    def e_ed(self, args, path):
        self._component("ed", args, 1)

    def e_rs(self, args, path):
        self._component("rs", args, 2)

    def e_ts(self, args, path):
        self._component("ts", args, 2)

    def e_ir(self, args, path):
        self.material.ior = self.numbers(args, 2, "ir")[0]

    def e_v(self, args, path):
        self.vertex = self._context(args, self.vertices, lambda n: [np.zeros(3), None],
                                    lambda v, n: [v[0].copy(), None if v[1] is None else v[1].copy()], "vertex")

    def e_p(self, args, path):
        self.vertex[0] = np.array(self.numbers(args, 3, "p"))

    def e_n(self, args, path):
        nrm = np.array(self.numbers(args, 3, "n"))
        length = np.linalg.norm(nrm)
        self.vertex[1] = nrm / length if length > 0 else None

    # --- geometry
    def surface(self) -> tuple[int, Material]:
        """The current material's row."""
        m = self.material
        key = m.snapshot()
        if key not in self.warned_materials and (m.ts > 0 or m.td > 0):
            self.warned_materials.add(key)
            if m.clear:
                ior, tint, exact = sheet_from(m.rs, xy_to_rgb(m.ts_xy, m.ts))
                dropped = f"; its rd {m.rd} and td {m.td} dropped" if m.rd > 0 or m.td > 0 else ""
                fit = "" if exact else " (rs + ts exceed a clear sheet's: its transmittance is lowered)"
                self.warn(f"material {m.name!r} (rs {m.rs}, ts {m.ts}) is a thin sheet of glass: ior {ior:.3f}, "
                          f"tint {_vec3(tint)}{fit}{dropped}")
            else:
                self.warn(f"material {m.name!r} transmits (td {m.td}, ts {m.ts}): transmission dropped")
        if key not in self.surface_ids:
            base = prim_name(m.name or "default")
            taken = {s.name for s in self.surfaces}
            name, k = base, 1
            while name in taken:
                k += 1
                name = f"{base}_{k}"
            self.surface_ids[key] = len(self.surfaces)
            self.surfaces.append(SurfaceMaterial.from_mgf(m, name))
        return self.surface_ids[key], m

    def emit(self, kind: str, make):
        """Adds one instance per transform of the primitive `make(matrix) -> (points, normals, tris)`."""
        sid, mat = self.surface()
        instances = self.xf_stack[-1]
        self.primitives[kind] += len(instances)
        if mat.clear:
            self.glass_surfaces += len(instances)
        if mat.emissive:
            key = (sid, "/".join(self.objects) or mat.name)
            name = prim_name(key[1])
        else:
            key, name = (sid, None), self.surfaces[sid].name
        group = self.groups.get(key)
        if group is None:
            group = self.groups[key] = MeshGroup(name, sid)
        for matrix in instances:
            made = make(matrix)
            if made is not None:
                group.add(*made)

    @staticmethod
    def place(matrix, points):
        return points @ matrix[:3, :3].T + matrix[:3, 3]

    @staticmethod
    def scale_of(matrix) -> float:
        return abs(np.linalg.det(matrix[:3, :3])) ** (1.0 / 3.0)

    def e_f(self, args, path):
        if len(args) < 3:
            raise self.error("f needs at least three vertices")
        verts = [self.lookup(a) for a in args]
        local = np.array([v[0] for v in verts])
        tris, normal = triangulate_polygon(local)
        if len(tris) == 0:
            self.warn("degenerate polygon (no area) skipped")
            return
        given = [v[1] for v in verts]
        local_normals = np.array(given) if all(g is not None for g in given) else np.tile(normal, (len(verts), 1))

        def make(matrix):
            lin = matrix[:3, :3]
            nrm = local_normals @ np.linalg.inv(lin)  # normals transform by the inverse transpose
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            t = tris[:, ::-1] if np.linalg.det(lin) < 0 else tris
            return self.place(matrix, local), nrm, t
        self.emit("f", make)

    def e_sph(self, args, path):
        if len(args) != 2:
            raise self.error("sph takes a vertex and a radius")
        center = self.lookup(args[0])[0]
        radius = self.number(args[1])
        if radius == 0:
            raise self.error("sph radius is zero")

        def make(matrix):
            n = _segments(radius * self.scale_of(matrix), self.tolerance, self.max_segments)
            pts, nrm, tris = tessellate_sphere(np.zeros(3), abs(radius), n)
            return self._finish(matrix, center + pts, nrm, tris, radius < 0)
        self.emit("sph", make)

    def _finish(self, matrix, points, normals, tris, inward):
        lin = matrix[:3, :3]
        nrm = normals @ np.linalg.inv(lin)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        if inward:
            nrm = -nrm
        if inward != (np.linalg.det(lin) < 0):
            tris = tris[:, ::-1]
        return self.place(matrix, points), nrm, tris

    def _frustum(self, kind, v0, r0, v1, r1):
        p0, p1 = self.lookup(v0)[0], self.lookup(v1)[0]
        if np.allclose(p0, p1):
            raise self.error(f"{kind} has coincident end vertices")
        if r0 * r1 < 0:
            raise self.error(f"{kind} radii must have the same sign")
        if r0 == 0 and r1 == 0:
            raise self.error(f"{kind} radii are both zero")
        inward = r0 < 0 or r1 < 0

        def make(matrix):
            n = _segments(max(abs(r0), abs(r1)) * self.scale_of(matrix), self.tolerance, self.max_segments)
            pts, nrm, tris = tessellate_frustum(p0, abs(r0), p1, abs(r1), n)
            return self._finish(matrix, pts, nrm, tris, inward)
        self.emit(kind, make)

    def e_cyl(self, args, path):
        if len(args) != 3:
            raise self.error("cyl takes a vertex, a radius and a vertex")
        r = self.number(args[1])
        self._frustum("cyl", args[0], r, args[2], r)

    def e_cone(self, args, path):
        if len(args) != 4:
            raise self.error("cone takes a vertex, a radius, a vertex and a radius")
        self._frustum("cone", args[0], self.number(args[1]), args[2], self.number(args[3]))

    def e_ring(self, args, path):
        if len(args) != 3:
            raise self.error("ring takes a vertex and two radii")
        center, normal = self.lookup(args[0])
        r_in, r_out = self.number(args[1]), self.number(args[2])
        if normal is None:
            raise self.error(f"ring centre vertex {args[0]!r} has no normal")
        if not 0 <= r_in < r_out:
            raise self.error("ring radii must satisfy 0 <= rmin < rmax")

        def make(matrix):
            n = _segments(r_out * self.scale_of(matrix), self.tolerance, self.max_segments)
            pts, nrm, tris = tessellate_ring(center, normal, r_in, r_out, n)
            return self._finish(matrix, pts, nrm, tris, False)
        self.emit("ring", make)

    def scene(self) -> MGFScene:
        if len(self.xf_stack) > 1:
            self.warn(f"{len(self.xf_stack) - 1} transform context(s) left open at the end")
        groups = [g for g in self.groups.values() if g.count]
        return MGFScene(groups, self.surfaces, self.primitives, self.object_count, self.glass_surfaces,
                        self.warnings)


def read_mgf(path, *, chord_tolerance: float = 0.001, max_segments: int = 96) -> MGFScene:
    """Parses the MGF file at `path` (and its includes).

    `chord_tolerance` (scene units, after transforms) is the largest distance between a tessellated curved
    surface and the true one; the segment count around a circle is clamped to [8, max_segments].
    """
    reader = _Reader(chord_tolerance, max_segments)
    reader.read(Path(path))
    return reader.scene()


# ---------------------------------------------------------------- views and USD

@dataclass
class View:
    """A perspective view in Radiance's terms: position, direction, up, full horizontal/vertical angles (deg)."""

    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    up: tuple[float, float, float]
    horizontal: float
    vertical: float

    @classmethod
    def parse(cls, text: str) -> "View":
        """Reads the -vp/-vd/-vu/-vh/-vv options of a Radiance view (other options are ignored)."""
        words = text.split()
        opts = {"-vp": (0.0, 0.0, 0.0), "-vd": (0.0, 1.0, 0.0), "-vu": (0.0, 0.0, 1.0), "-vh": 45.0, "-vv": 45.0}
        for i, w in enumerate(words):
            if w in ("-vp", "-vd", "-vu"):
                opts[w] = tuple(float(x) for x in words[i + 1:i + 4])
            elif w in ("-vh", "-vv"):
                opts[w] = float(words[i + 1])
            elif w.startswith("-vt") and w != "-vtv":
                raise ValueError(f"only perspective views (-vtv) are supported, not {w}")
        return cls(opts["-vp"], opts["-vd"], opts["-vu"], opts["-vh"], opts["-vv"])

    def fit(self, width: int, height: int) -> "View":
        """The view with its vertical angle widened or narrowed so that the film has the image's aspect ratio,
        keeping the horizontal angle."""
        tan_v = math.tan(math.radians(self.horizontal) / 2) * height / width
        return View(self.position, self.direction, self.up, self.horizontal, 2 * math.degrees(math.atan(tan_v)))

    def radiance_args(self) -> list[str]:
        fmt = lambda v: [f"{x:.6g}" for x in v]  # noqa: E731
        return ["-vtv", "-vp", *fmt(self.position), "-vd", *fmt(self.direction), "-vu", *fmt(self.up),
                "-vh", f"{self.horizontal:.6g}", "-vv", f"{self.vertical:.6g}"]

    def to_world(self) -> np.ndarray:
        """The camera-to-world matrix (column vectors) of a camera looking down -Z with +Y up."""
        forward = np.asarray(self.direction, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        right /= np.linalg.norm(right)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(right, forward), -forward, self.position
        return m


def write_usd(scene: MGFScene, path, view: View, *, resolution=(640, 480), meters_per_unit: float = 1.0,
              up_axis: str = "Y", doc: str = "") -> None:
    """Writes `scene` as a USD stage (usdc when `path` ends in .usdc) with a camera for `view`."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender, UsdShade, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    if doc:
        stage.GetRootLayer().documentation = doc

    looks = []
    for m in scene.materials:
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{m.name}")
        shader = UsdShade.Shader.Define(stage, f"/World/Looks/{m.name}/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        f3 = Sdf.ValueTypeNames.Color3f
        shader.CreateInput("diffuseColor", f3).Set(Gf.Vec3f(*map(float, m.diffuse)))
        shader.CreateInput("emissiveColor", f3).Set(Gf.Vec3f(*map(float, m.emission)))
        shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        shader.CreateInput("specularColor", f3).Set(Gf.Vec3f(*map(float, m.specular)))
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(m.roughness))
        shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
        if m.sheet is not None:
            ior, tint = m.sheet
            shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
            shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(float(ior))
            shader.CreateInput("troupe:transmissionColor", f3).Set(Gf.Vec3f(*map(float, tint)))
            shader.CreateInput("troupe:thinWalled", Sdf.ValueTypeNames.Bool).Set(True)
        mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        looks.append(mat)

    emitters = {id(g) for g in scene.emitters}
    used: set[str] = set()
    for g in scene.groups:
        folder = "Emitters" if id(g) in emitters else "Geometry"
        name, k = g.name, 1
        while f"{folder}/{name}" in used:
            k += 1
            name = f"{g.name}_{k}"
        used.add(f"{folder}/{name}")
        points, normals, tris = g.arrays()
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{folder}/{name}")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tris), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tris.reshape(-1).astype(np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateDoubleSidedAttr(bool(scene.materials[g.material].double_sided))
        lo, hi = points.min(axis=0), points.max(axis=0)
        mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(looks[g.material])

    fitted = view.fit(*resolution)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    focal = 50.0
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(2 * focal * math.tan(math.radians(fitted.horizontal) / 2))
    cam.CreateVerticalApertureAttr(2 * focal * math.tan(math.radians(fitted.vertical) / 2))
    lo, hi = scene.bounds()
    cam.CreateClippingRangeAttr(Gf.Vec2f(1e-3 * float(np.linalg.norm(hi - lo)), 1e3 * float(np.linalg.norm(hi - lo))))
    cam.AddTransformOp().Set(Gf.Matrix4d(fitted.to_world().T.tolist()))

    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    stage.GetRootLayer().Save()
