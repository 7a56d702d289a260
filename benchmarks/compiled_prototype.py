"""A feasibility measurement for issue 2's design decision: the Cornell box's bounce compiled, against the tracer.

    .venv/bin/pip install numba==0.68.1   # the version measured; this script alone needs it, the project does not
    .venv/bin/python benchmarks/compiled_prototype.py [--spp 16] [--repeats 3]

The question: how far would compiling the wavefront's steps take Troupe towards issue 2's throughput targets, with
Embree still called through embreex between the steps? This is the tracer's loop for the scenes it covers
(Lambertian surfaces lit by single-sided emissive triangles, a pinhole camera; it refuses any other scene): per
bounce, embreex's INTERSECT, then one numba kernel that adds the emission hit (MIS-weighted), samples a light point
by power and area, weighs it with MIS, samples the cosine lobe, plays Russian roulette from the fifth bounce and
writes the next wavefront and the shadow rays compacted; then embreex's OCCLUDED and a kernel that adds the lit
samples. Its random numbers are `sobol`'s Owen-scrambled points, from `rng.path_keys`. It is a prototype for a
measurement, not a second renderer: nothing of the project uses it.

Prints, from one run on this machine, each one's paths per CPU-second over the same work units (fastest of
--repeats), their ratio, and each image's channel means against the Mitsuba reference: the prototype does the same
work when its means agree.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

try:
    import numba as nb
except ImportError:
    sys.exit("compiled_prototype.py needs numba (.venv/bin/pip install numba); the project does not")

from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

BENCHMARKS = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCHMARKS))
import anchors  # noqa: E402

CORNELL_USD = BENCHMARKS.parent / "scenes" / "cornell.usda"


@nb.njit(inline="always")
def mix(x):
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@nb.njit(inline="always")
def rev32(x):
    U = np.uint32
    x = U(((x >> U(1)) & U(0x55555555)) | U((x & U(0x55555555)) << U(1)))
    x = U(((x >> U(2)) & U(0x33333333)) | U((x & U(0x33333333)) << U(2)))
    x = U(((x >> U(4)) & U(0x0F0F0F0F)) | U((x & U(0x0F0F0F0F)) << U(4)))
    x = U(((x >> U(8)) & U(0x00FF00FF)) | U((x & U(0x00FF00FF)) << U(8)))
    return U((x >> U(16)) | U(x << U(16)))


@nb.njit(inline="always")
def lk(x):
    U = np.uint32
    x = U(x ^ U(x * U(0x6C50B47C)))
    x = U(x ^ U(x * U(0xB82F1E52)))
    x = U(x ^ U(x * U(0xC7AFE638)))
    x = U(x ^ U(x * U(0x8D22F6E6)))
    return x


@nb.njit(inline="always")
def sobol2(pixel_hash, rev_index, dim):
    bits = mix(pixel_hash ^ (np.uint64(dim + 1) * np.uint64(0xD1B54A32D192ED03)))
    index = rev32(lk(np.uint32((rev_index + bits) & np.uint64(0xFFFFFFFF))))
    seed_x = np.uint32(bits >> np.uint64(32))
    second = index
    for b, m in ((1, 0x55555555), (2, 0x33333333), (4, 0x0F0F0F0F), (8, 0x00FF00FF), (16, 0x0000FFFF)):
        second = np.uint32(second ^ ((second >> np.uint32(b)) & np.uint32(m)))
    U = np.uint32
    s2 = U(seed_x ^ U(0x9E3779B1))
    s2 = U(s2 * U(0x85EBCA6B))
    s2 = U(s2 ^ (s2 >> U(16)))
    s2 = U(s2 * U(0x9E3779B1))
    s2 = U(s2 ^ (s2 >> U(13)))
    x = rev32(lk(U(index + seed_x))) * (1.0 / 4294967296.0)
    y = rev32(lk(U(second + s2))) * (1.0 / 4294967296.0)
    return x, y


@nb.njit(cache=True)
def camera(px, py, ph, ri, width, height, rot, origin, tanx, tany, o32, d32):
    for i in range(len(px)):
        jx, jy = sobol2(ph[i], ri[i], 0)
        x = (2.0 * (px[i] + jx) / width - 1.0) * tanx
        y = (1.0 - 2.0 * (py[i] + jy) / height) * tany
        inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
        lx, ly, lz = x * inv, y * inv, -inv
        for c in range(3):
            o32[i, c] = origin[c]
            d32[i, c] = rot[c, 0] * lx + rot[c, 1] * ly + rot[c, 2] * lz


@nb.njit(cache=True)
def shade(n, depth, max_depth, o32, d32, prim, u_b, v_b, tfar, path, ph, ri, beta, pdf_prev, L,
          v0, e1, e2, ng_t, alb, emi, tri_pdf_area, emitting, cdf, eps,
          # outputs: next wavefront, shadow rays
          no32, nd32, npath, nph, nri, nbeta, npdf, so32, sd32, stmax, scontrib, spath):
    k = 0
    s = 0
    dim = 4 + 8 * depth
    for i in range(n):
        pr = prim[i]
        if pr < 0:
            continue
        dx, dy, dz = d32[i, 0], d32[i, 1], d32[i, 2]
        nx, ny, nz = ng_t[pr, 0], ng_t[pr, 1], ng_t[pr, 2]
        cos_o = -(dx * nx + dy * ny + dz * nz)
        b0, b1, b2 = beta[i, 0], beta[i, 1], beta[i, 2]
        pid = path[i]
        if tri_pdf_area[pr] > 0 and cos_o > 0:
            w = 1.0
            if pdf_prev[i] > 0:
                lp = tri_pdf_area[pr] * tfar[i] * tfar[i] / cos_o
                a = pdf_prev[i] * pdf_prev[i]
                w = a / (a + lp * lp)
            L[pid, 0] += b0 * emi[pr, 0] * w
            L[pid, 1] += b1 * emi[pr, 1] * w
            L[pid, 2] += b2 * emi[pr, 2] * w
        if depth + 1 >= max_depth:
            continue
        if cos_o < 0:
            nx, ny, nz = -nx, -ny, -nz
        bu, bv = u_b[i], v_b[i]
        px = v0[pr, 0] + bu * e1[pr, 0] + bv * e2[pr, 0] + nx * eps
        py = v0[pr, 1] + bu * e1[pr, 1] + bv * e2[pr, 1] + ny * eps
        pz = v0[pr, 2] + bu * e1[pr, 2] + bv * e2[pr, 2] + nz * eps
        ar, ag, ab = alb[pr, 0], alb[pr, 1], alb[pr, 2]
        h, r = ph[i], ri[i]
        # NEE
        usel, _ = sobol2(h, r, dim)
        ua, ub = sobol2(h, r, dim + 1)
        j = 0
        while j < len(cdf) - 1 and usel >= cdf[j]:
            j += 1
        lt = emitting[j]
        sq = np.sqrt(ua)
        c1, c2 = 1.0 - sq, ub * sq
        lx = v0[lt, 0] + c1 * e1[lt, 0] + c2 * e2[lt, 0] - px
        ly = v0[lt, 1] + c1 * e1[lt, 1] + c2 * e2[lt, 1] - py
        lz = v0[lt, 2] + c1 * e1[lt, 2] + c2 * e2[lt, 2] - pz
        d2 = lx * lx + ly * ly + lz * lz
        dist = np.sqrt(d2)
        if dist > 0:
            lx, ly, lz = lx / dist, ly / dist, lz / dist
            cos_l = -(lx * ng_t[lt, 0] + ly * ng_t[lt, 1] + lz * ng_t[lt, 2])
            cos_s = lx * nx + ly * ny + lz * nz
            if cos_l > 0 and cos_s > 0:
                lpdf = tri_pdf_area[lt] * d2 / cos_l
                bpdf = cos_s / np.pi
                w = lpdf * lpdf / (lpdf * lpdf + bpdf * bpdf)
                sc = w / lpdf * cos_s / np.pi
                so32[s, 0], so32[s, 1], so32[s, 2] = px, py, pz
                sd32[s, 0], sd32[s, 1], sd32[s, 2] = lx, ly, lz
                stmax[s] = dist * (1.0 - 1e-6) - 2.0 * eps
                scontrib[s, 0] = b0 * ar * emi[lt, 0] * sc
                scontrib[s, 1] = b1 * ag * emi[lt, 1] * sc
                scontrib[s, 2] = b2 * ab * emi[lt, 2] * sc
                spath[s] = pid
                s += 1
        # BSDF sample: cosine hemisphere around n
        u1, u2 = sobol2(h, r, dim + 2)
        rr = np.sqrt(u1)
        phi = 2.0 * np.pi * u2
        lx, ly, lz = rr * np.cos(phi), rr * np.sin(phi), np.sqrt(1.0 - u1)
        sign = 1.0 if nz >= 0 else -1.0
        a = -1.0 / (sign + nz)
        bb = nx * ny * a
        tx, ty, tz = 1.0 + sign * nx * nx * a, sign * bb, -sign * nx
        sx, sy, sz = bb, sign + ny * ny * a, -ny
        wx = tx * lx + sx * ly + nx * lz
        wy = ty * lx + sy * ly + ny * lz
        wz = tz * lx + sz * ly + nz * lz
        pdf = lz / np.pi
        if pdf <= 0:
            continue
        b0, b1, b2 = b0 * ar, b1 * ag, b2 * ab
        if depth + 1 >= 5:  # RR_DEPTH
            uq, _ = sobol2(h, r, dim + 3)
            q = min(max(b0, max(b1, b2)), 0.95)
            if uq >= q:
                continue
            b0, b1, b2 = b0 / q, b1 / q, b2 / q
        if max(b0, max(b1, b2)) <= 0:
            continue
        no32[k, 0], no32[k, 1], no32[k, 2] = px, py, pz
        nd32[k, 0], nd32[k, 1], nd32[k, 2] = wx, wy, wz
        npath[k], nph[k], nri[k] = pid, h, r
        nbeta[k, 0], nbeta[k, 1], nbeta[k, 2] = b0, b1, b2
        npdf[k] = pdf
        k += 1
    return k, s


@nb.njit(cache=True)
def add_unoccluded(s, found, scontrib, spath, L):
    for i in range(s):
        if found[i] == -1:
            p = spath[i]
            L[p, 0] += scontrib[i, 0]
            L[p, 1] += scontrib[i, 1]
            L[p, 2] += scontrib[i, 2]


class CompiledBounce:
    """The prototype tracer of one scene: the tables its kernels read, and the wavefront loop between them."""

    def __init__(self, scene, settings):
        from troupe.backend.render.camera import CameraRays
        from troupe.backend.render.sampling import luminance

        emission = scene.emission[scene.material_ids].astype(np.float64)
        emitting = np.flatnonzero(luminance(emission) > 0)
        coated = (scene.metallic > 0) | scene.specular_f0.any(axis=1)
        if len(scene.light_kind) or coated.any() or scene.double_sided[emitting].any() or not len(emitting) \
                or scene.camera.lens_radius > 0:
            raise SystemExit("the prototype covers Lambertian surfaces lit by single-sided emissive triangles, seen "
                             "by a pinhole camera, only")
        tri = scene.triangles.astype(np.float64)
        self.v0, self.e1, self.e2 = tri[:, 0].copy(), tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        cross = np.cross(self.e1, self.e2)
        double_area = np.linalg.norm(cross, axis=1)
        normal = cross / np.where(double_area > 0, double_area, 1.0)[:, None]
        power = luminance(emission[emitting]) * 0.5 * double_area[emitting] * np.pi
        cdf = np.cumsum(power / power.sum())
        cdf[-1] = 1.0
        pdf_area = np.zeros(len(tri))
        pdf_area[emitting] = power / power.sum() / (0.5 * double_area[emitting])
        self.tables = (self.v0, self.e1, self.e2, normal, scene.base_color[scene.material_ids].astype(np.float64),
                       emission, pdf_area, emitting, cdf, max(1e-5 * scene.extent, 4.0 * scene.magnitude * 2.0 ** -24))
        self.camera = CameraRays(scene.camera, settings.width, settings.height)
        self.settings = settings
        self.embree = rtcore_scene.EmbreeScene()
        TriangleMesh(self.embree, np.ascontiguousarray(scene.triangles, np.float32))

    def trace(self, unit) -> np.ndarray:
        """The unit's per-pixel radiance sums, (h, w, 3)."""
        from troupe.backend.render import rng

        s, cam = self.settings, self.camera
        w, h, spp = unit.width, unit.height, unit.samples
        ys, xs = np.mgrid[unit.y0:unit.y1, unit.x0:unit.x1]
        px, py = np.repeat(xs.ravel(), spp), np.repeat(ys.ravel(), spp)
        keys = rng.path_keys(s.seed, unit.frame, py * s.width + px, np.tile(np.arange(unit.s0, unit.s1), w * h))
        ph, ri = np.ascontiguousarray(keys[:, 0]), np.ascontiguousarray(keys[:, 1])
        n = len(px)
        o32, d32 = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
        camera(px, py, ph, ri, s.width, s.height, cam.rotation, cam.origin, cam.tan_x, cam.tan_y, o32, d32)
        o32 += cam.near * d32
        radiance, path, beta, pdf_prev = np.zeros((n, 3)), np.arange(n), np.ones((n, 3)), np.zeros(n)
        following = [np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, np.int64),
                     np.empty(n, np.uint64), np.empty(n, np.uint64), np.empty((n, 3)), np.empty(n)]
        shadow = [np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, np.float32),
                  np.empty((n, 3)), np.empty(n, np.int64)]
        depth, live = 0, n
        while live:
            hit = self.embree.run(o32[:live], d32[:live], dists=np.full(live, 1e30, np.float32), output=1)
            live, lit = shade(live, depth, s.max_depth, o32, d32, hit["primID"], hit["u"], hit["v"], hit["tfar"],
                              path, ph, ri, beta, pdf_prev, radiance, *self.tables, *following, *shadow)
            if lit:
                found = self.embree.run(shadow[0][:lit], shadow[1][:lit], dists=shadow[2][:lit].copy(),
                                        query="OCCLUDED")
                add_unoccluded(lit, found, shadow[3], shadow[4], radiance)
            current = [o32, d32, path, ph, ri, beta, pdf_prev]
            o32, d32, path, ph, ri, beta, pdf_prev = following
            following = current
            depth += 1
        return radiance.reshape(h, w, spp, 3).sum(axis=2)


def time_frame(trace, units, settings) -> tuple[float, np.ndarray]:
    """The CPU seconds of one frame traced by `trace` (unit → per-pixel sums), and the frame's image."""
    sums = np.zeros((settings.height, settings.width, 3))
    start = time.process_time()
    for unit in units:
        sums[unit.y0:unit.y1, unit.x0:unit.x1] += trace(unit)
    return time.process_time() - start, sums / settings.spp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from troupe.backend.frame.master import plan_frame
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings

    scene = load_usd(CORNELL_USD)
    settings = RenderSettings(256, 256, args.spp, max_depth=6)
    units = plan_frame(settings, frame=0)
    compiled, tracer = CompiledBounce(scene, settings), PathTracer(scene, settings)
    compiled.trace(units[0])  # compiles the kernels
    tracer.trace(units[0])
    reference = anchors.channel_means(anchors.read_exr(anchors.MITSUBA_REFERENCE)) \
        if anchors.MITSUBA_REFERENCE.exists() else None
    paths = settings.width * settings.height * settings.spp
    # Alternating, so that a burst of load from elsewhere lands on both.
    best = {"numpy": (float("inf"), None), "compiled": (float("inf"), None)}
    for _ in range(args.repeats):
        for name, trace in (("numpy", lambda u: tracer.trace(u).sums), ("compiled", compiled.trace)):
            seconds, image = time_frame(trace, units, settings)
            if seconds < best[name][0]:
                best[name] = (seconds, image)
    print(f"Cornell box, 256², {args.spp} spp, max depth 6; CPU time, fastest of {args.repeats}, alternating")
    print()
    print("| tracer | paths per CPU-second | mean R, G, B vs reference |")
    print("|---|---:|---|")
    for name, (seconds, image) in best.items():
        means = anchors.channel_means(image)
        against = "—" if reference is None else ", ".join(f"{(a / b - 1) * 100:+.2f} %"
                                                          for a, b in zip(means, reference))
        label = "Troupe's tracer (numpy)" if name == "numpy" else "the bounce compiled (numba prototype)"
        print(f"| {label} | {paths / seconds / 1e6:.3f} M | {against} |")
    print()
    print(f"compiled / numpy: {best['numpy'][0] / best['compiled'][0]:.2f}×")
    return 0


if __name__ == "__main__":
    sys.exit(main())
