"""Catmull–Clark subdivision at load: a polygon mesh whose `subdivisionScheme` is "catmullClark" becomes the quads
of a few levels of refinement, their points moved onto the limit surface.

The rules are the published ones (Catmull & Clark 1978; sharp and semi-sharp creases from DeRose, Kass & Truong
1998), as OpenSubdiv applies them for USD, Blender's Subdivision modifier and usdview: each level splits an n-gon
into n quads around a face point; an edge point is the mean of its edge's ends and the two face points beside it
(the ends' midpoint on a sharp edge); a vertex point is (n-2)/n of the vertex plus 1/n² of each neighbour and of
each face point around it (n its valence), 3/4 of the vertex plus 1/8 of its two neighbours along a crease, and
the vertex itself at a corner (three or more sharp edges, or an authored corner). A sharpness s in (0, 1) blends
the sharp and smooth rules by s; the edges (and corners) a sharp one refines into are s - 1 sharp, and sharpness
10 or more is infinite (USD's SHARPNESS_INFINITE). Boundary edges, and edges of more than two faces, are
infinitely sharp; with `interpolateBoundary = "edgeAndCorner"` (USD's default) a boundary vertex of one face is a
corner as well. After the last level each point is replaced by its limit: (n² v + 4 Σ neighbours + Σ diagonals) /
(n (n + 5)) inside, (a + 4 v + b) / 6 on a crease, v at a corner.

Every step is linear in the points, so a refinement is kept as stencils (sparse rows of weights) that refine any
other per-point data the same way: vertex primvars with the points, varying ones by the bilinear rules (face
centroid, edge midpoint, vertex kept), and faceVarying ones on their own topology (the mesh's faces over the
primvar's indices), whose boundaries, the seams of its UV islands, are sharp; `faceVaryingLinearInterpolation =
"all"` refines them bilinearly instead. Children keep their parent's face index (for GeomSubsets and uniform
primvars) and its corner order, so that every refinement of one mesh yields the same quads.
"""
from __future__ import annotations

import numpy as np

SHARPNESS_INFINITE = 10.0


class Stencils:
    """A sparse matrix as rows of weights: out[row] = Σ weight * source[col]."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, weights: np.ndarray, size: int):
        keep = weights != 0
        self.rows, self.cols, self.weights, self.size = rows[keep], cols[keep], weights[keep], size

    def __call__(self, source: np.ndarray) -> np.ndarray:
        flat = source.reshape(len(source), -1)
        out = np.empty((self.size, flat.shape[1]))
        for k in range(flat.shape[1]):
            out[:, k] = np.bincount(self.rows, self.weights * flat[self.cols, k], minlength=self.size)
        return out.reshape((self.size,) + source.shape[1:])


class _Level:
    """One split: face points from the points, then edge and vertex points from the points and face points."""

    def __init__(self, faces: Stencils, rest: Stencils):
        self.faces, self.rest = faces, rest

    def __call__(self, points: np.ndarray) -> np.ndarray:
        face_points = self.faces(points)
        return np.concatenate([face_points, self.rest(np.concatenate([points, face_points]))])


class Refinement:
    """A mesh after refinement: quads (`counts` all 4, `indices` into the refined points), each quad's face in the
    original mesh (`parent_face`), and the steps that take per-point data of the original to the refined points."""

    def __init__(self, indices: np.ndarray, parent_face: np.ndarray, steps: list, creased: np.ndarray):
        self.indices, self.parent_face, self.steps = indices, parent_face, steps
        self.counts = np.full(len(parent_face), 4, dtype=np.int64)
        self.creased = creased  # refined points on a sharp edge between two faces: shading normals not smoothed

    def __call__(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        for step in self.steps:
            values = step(values)
        return values


def refine(counts: np.ndarray, indices: np.ndarray, point_count: int, levels: int,
           creases: tuple[np.ndarray, np.ndarray] | None = None,
           corners: tuple[np.ndarray, np.ndarray] | None = None,
           boundary_corners: bool = True, holes: np.ndarray | None = None, linear: bool = False) -> Refinement:
    """`levels` (at least 1) of Catmull–Clark refinement of a mesh of `counts` faces over `indices`, its points
    then on the limit surface. `creases`: (K, 2) point pairs and their sharpness; `corners`: point indices and
    their sharpness; `boundary_corners`: interpolateBoundary "edgeAndCorner" (else "edgeOnly"); `holes`: faces
    whose children are dropped (they still shape the surface around them); `linear`: the bilinear rules instead,
    without a limit."""
    counts, indices = np.asarray(counts, np.int64), np.asarray(indices, np.int64)
    parent = np.arange(len(counts))
    crease_pairs, crease_sharpness = creases if creases is not None else (np.zeros((0, 2), np.int64), np.zeros(0))
    corner_ids, corner_sharpness = corners if corners is not None else (np.zeros(0, np.int64), np.zeros(0))
    vertex_sharpness = np.zeros(point_count)
    np.maximum.at(vertex_sharpness, np.asarray(corner_ids, np.int64), _infinite(corner_sharpness))
    n = point_count
    edge_keys, edge_sharpness = _keys(np.asarray(crease_pairs, np.int64).reshape(-1, 2), n), _infinite(crease_sharpness)
    steps = []
    for _ in range(levels):
        mesh = _Topology(counts, indices, n, edge_keys, edge_sharpness, vertex_sharpness, boundary_corners, linear)
        steps.append(mesh.split())
        indices, n, edge_keys, edge_sharpness, vertex_sharpness = mesh.children()
        counts, parent = np.full(len(indices) // 4, 4, np.int64), parent[mesh.face_of]
    final = _Topology(counts, indices, n, edge_keys, edge_sharpness, vertex_sharpness, boundary_corners, linear)
    if not linear:
        steps.append(final.limit())
    quads = indices.reshape(-1, 4)
    if holes is not None and len(holes):
        kept = ~np.isin(parent, holes)
        quads, parent = quads[kept], parent[kept]
    return Refinement(quads.reshape(-1), parent, steps, final.creased())


def _infinite(sharpness) -> np.ndarray:
    sharpness = np.asarray(sharpness, np.float64)
    return np.where(sharpness >= SHARPNESS_INFINITE, np.inf, sharpness)


def _keys(pairs: np.ndarray, n: int) -> np.ndarray:
    return np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1])


class _Topology:
    """One level's mesh: its corners, edges and the rule each edge and vertex follows."""

    def __init__(self, counts, indices, n, crease_keys, crease_sharpness, vertex_sharpness, boundary_corners, linear):
        self.counts, self.indices, self.n = counts, indices, n
        start = np.cumsum(counts) - counts
        self.face_of = np.repeat(np.arange(len(counts)), counts)  # per corner
        position = np.arange(len(indices)) - start[self.face_of]
        size = counts[self.face_of]
        self.next = indices[start[self.face_of] + (position + 1) % size]
        self.diagonal = indices[start[self.face_of] + (position + 2) % size]
        self.previous_corner = start[self.face_of] + (position - 1) % size
        keys, self.corner_edge = np.unique(_keys(np.stack([indices, self.next], axis=1), max(n, 1)),
                                           return_inverse=True)
        self.edge_lo, self.edge_hi = keys // max(n, 1), keys % max(n, 1)
        self.edge_faces = np.bincount(self.corner_edge, minlength=len(keys))
        sharp = np.zeros(len(keys))
        if len(crease_keys):
            at = np.minimum(np.searchsorted(keys, crease_keys), len(keys) - 1)
            found = keys[at] == crease_keys
            np.maximum.at(sharp, at[found], crease_sharpness[found])
        sharp[self.edge_faces != 2] = np.inf
        if linear:
            sharp[:] = np.inf
        self.sharp = sharp

        self.valence = np.bincount(np.concatenate([self.edge_lo, self.edge_hi]), minlength=n)
        self.faces_around = np.bincount(indices, minlength=n)
        sharp_edges = sharp > 0
        ends = np.concatenate([self.edge_lo[sharp_edges], self.edge_hi[sharp_edges]])
        self.sharp_count = np.bincount(ends, minlength=n)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.bincount(ends, np.tile(sharp[sharp_edges], 2), minlength=n) / self.sharp_count
        self.edge_blend = np.where(self.sharp_count >= 2, np.clip(np.nan_to_num(mean, posinf=1.0), 0.0, 1.0), 0.0)
        corner = vertex_sharpness.copy()
        if boundary_corners:
            corner[(self.faces_around == 1)] = np.inf
        # A vertex whose faces do not make one fan (and so have no smooth rule), or no face at all, stays put.
        corner[(self.sharp_count < 2) & (self.valence != self.faces_around)] = np.inf
        corner[self.faces_around == 0] = np.inf
        if linear:
            corner[:] = np.inf
        self.vertex_sharpness = corner
        self.corner_blend = np.clip(corner, 0.0, 1.0)

    def _vertex_weights(self):
        """Each vertex's weight on the smooth rule, on the crease rule and on itself alone (a corner)."""
        keep = 1.0 - self.corner_blend
        smooth = keep * (1.0 - self.edge_blend)
        crease = np.where(self.sharp_count == 2, keep * self.edge_blend, 0.0)
        alone = self.corner_blend + np.where(self.sharp_count > 2, keep * self.edge_blend, 0.0)
        return smooth, crease, alone

    def split(self) -> _Level:
        n, faces, edges = self.n, len(self.counts), len(self.edge_lo)
        faces_stencil = Stencils(self.face_of, self.indices, 1.0 / self.counts[self.face_of], faces)
        rows, cols, weights = [], [], []

        def add(r, c, w):
            rows.append(r), cols.append(c), weights.append(np.broadcast_to(w, np.shape(r)))

        blend = np.clip(self.sharp, 0.0, 1.0)
        ends = 0.5 * blend + 0.25 * (1.0 - blend)
        add(np.arange(edges), self.edge_lo, ends)
        add(np.arange(edges), self.edge_hi, ends)
        add(self.corner_edge, n + self.face_of, 0.25 * (1.0 - blend[self.corner_edge]))

        smooth, crease, alone = self._vertex_weights()
        valence = np.maximum(self.valence, 1).astype(np.float64)
        vertex_rows = edges + np.arange(n)
        add(vertex_rows, np.arange(n), smooth * (valence - 2) / valence + crease * 0.75 + alone)
        for a, b in ((self.edge_lo, self.edge_hi), (self.edge_hi, self.edge_lo)):
            add(edges + a, b, smooth[a] / valence[a] ** 2)
            along = self.sharp > 0
            add(edges + a[along], b[along], crease[a[along]] / 8)
        add(edges + self.indices, n + self.face_of, smooth[self.indices] / valence[self.indices] ** 2)
        rest = Stencils(np.concatenate(rows), np.concatenate(cols), np.concatenate(weights), edges + n)
        return _Level(faces_stencil, rest)

    def children(self):
        """The next level's quads and the sharpness they inherit."""
        faces, edges, n = len(self.counts), len(self.edge_lo), self.n
        child_n = faces + edges + n
        quads = np.stack([faces + edges + self.indices, faces + self.corner_edge, self.face_of,
                          faces + self.corner_edge[self.previous_corner]], axis=1)
        creased = np.isfinite(self.sharp) & (self.sharp > 1) | np.isinf(self.sharp) & (self.edge_faces == 2)
        lo, hi, mid = self.edge_lo[creased], self.edge_hi[creased], faces + np.flatnonzero(creased)
        pairs = np.concatenate([np.stack([faces + edges + lo, mid], 1), np.stack([mid, faces + edges + hi], 1)])
        sharpness = np.tile(self.sharp[creased] - 1.0, 2)
        vertex_sharpness = np.zeros(child_n)
        vertex_sharpness[faces + edges:] = np.maximum(self.vertex_sharpness - 1.0, 0.0)
        vertex_sharpness[faces + edges:][self.faces_around == 1] = 0.0  # boundary corners are found anew
        return quads.reshape(-1), child_n, _keys(pairs, child_n), sharpness, vertex_sharpness

    def limit(self) -> Stencils:
        """Each point of this (all-quad) mesh moved to the limit surface."""
        n = self.n
        smooth, crease, alone = self._vertex_weights()
        valence = np.maximum(self.valence, 1).astype(np.float64)
        scale = 1.0 / (valence * (valence + 5.0))
        rows = [np.arange(n)]
        cols = [np.arange(n)]
        weights = [smooth * valence ** 2 * scale + crease * (2.0 / 3.0) + alone]
        for a, b in ((self.edge_lo, self.edge_hi), (self.edge_hi, self.edge_lo)):
            along = self.sharp > 0
            rows += [a, a[along]]
            cols += [b, b[along]]
            weights += [4.0 * smooth[a] * scale[a], crease[a[along]] / 6.0]
        rows.append(self.indices)
        cols.append(self.diagonal)
        weights.append(smooth[self.indices] * scale[self.indices])
        return Stencils(np.concatenate(rows), np.concatenate(cols), np.concatenate(weights), n)

    def creased(self) -> np.ndarray:
        inner = (self.sharp >= 1.0) & (self.edge_faces == 2)
        marked = np.zeros(self.n, dtype=bool)
        marked[self.edge_lo[inner]] = marked[self.edge_hi[inner]] = True
        return marked


class SubdividedMesh:
    """A mesh's refinement (`points`) and what refines its primvars the same way (see the module docstring).
    Faces of fewer than three corners take no part; `holes` and `points.parent_face` are the mesh's own face
    indices."""

    def __init__(self, counts: np.ndarray, indices: np.ndarray, point_count: int, levels: int, creases=None,
                 corners=None, boundary_corners: bool = True, holes=(), face_varying_linear: bool = False):
        kept = counts >= 3
        faces = np.flatnonzero(kept)
        self.kept_corners = np.repeat(kept, counts)
        self.topology = dict(counts=counts[kept], indices=indices[self.kept_corners], levels=levels,
                             boundary_corners=boundary_corners, holes=np.flatnonzero(np.isin(faces, holes)))
        self.point_count, self.face_varying_linear = point_count, face_varying_linear
        self.points = refine(point_count=point_count, creases=creases, corners=corners, **self.topology)
        self.points.parent_face = faces[self.points.parent_face]
        self._varying: Refinement | None = None

    def vertex(self, values: np.ndarray) -> np.ndarray:
        """Per-point values (N, ...) of the original at the refined points."""
        return self.points(values)

    def varying(self, values: np.ndarray) -> np.ndarray:
        if self._varying is None:
            self._varying = refine(point_count=self.point_count, linear=True, **self.topology)
        return self._varying(values)

    def face_varying(self, values: np.ndarray, value_indices: np.ndarray) -> np.ndarray:
        """A faceVarying primvar's values (V, ...), indexed per corner of the original by `value_indices`, at the
        refined mesh's corners (in the order of `points.indices`)."""
        topology = dict(self.topology, indices=value_indices[self.kept_corners])
        on_values = refine(point_count=len(values), linear=self.face_varying_linear, **topology)
        return on_values(values)[on_values.indices]
