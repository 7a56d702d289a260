"""The path tracer's kernel: one compiled function traces a whole work unit, a path at a time.

Unidirectional path tracing with next-event estimation and multiple importance sampling (power heuristic) between
light and BSDF sampling, Russian roulette, and Mitsuba's meaning of `max_depth` (1 renders only directly visible
emitters, 2 adds direct lighting, −1 is unbounded). Embree is called for every ray (`embree.intersect`,
`embree.occluded`); the materials and lights are their modules' scalar functions, which only evaluate and sample.

Random dimensions: 0–1 pixel jitter, 2–3 lens; then per bounce, from its first: light choice, light point (2),
lobe, direction (2), roulette, one spare. A dimension's number is a pure function of the path's key and the
dimension, so which dimensions a scene draws changes none of the others.
"""
from __future__ import annotations

import numpy as np

from . import rng, sobol
from .bsdfs import surface
from .camera import LENS_RADIUS, generate1
from .embree import intersect, occluded
from .jit import njit
from .lights import emissive_mesh, light_set
from .lights.base import PMF
from .sampling import basis, power_heuristic

RR_DEPTH = 5  # Mitsuba's default: roulette starts after five bounces
RR_MAX_SURVIVAL = 0.95
FAR = 1e30
DIMS_CAMERA = 4
DIMS_PER_BOUNCE = 8
LIGHT_CHOICE, LIGHT_POINT, LOBE, DIRECTION, ROULETTE = 0, 1, 3, 4, 6
MIS, BSDF_ONLY, LIGHT_ONLY = 0, 1, 2  # how emitters are found (see PathTracer)


@njit
def draw1(sampler, key0, key1, dim):
    if sampler == rng.SOBOL:
        return sobol.point1(key0, key1, dim)
    return rng.independent(key0, key1, dim)


@njit
def draw2(sampler, key0, key1, dim):
    if sampler == rng.SOBOL:
        return sobol.point2(key0, key1, dim)
    return rng.independent(key0, key1, dim), rng.independent(key0, key1, dim + 1)


@njit(inline="always")
def emission_weight(strategy, bsdf_pdf, light_pdf):
    """The weight of an emitter that a ray hit; camera rays (bsdf_pdf 0) see emitters at full weight."""
    if strategy == BSDF_ONLY:
        return 1.0
    if bsdf_pdf <= 0.0:
        return 1.0
    if strategy == LIGHT_ONLY:
        return 0.0
    return power_heuristic(bsdf_pdf, light_pdf)


@njit
def trace_unit(scene, scratch, corners, face_normals, vertex_normals, smooth, material_ids, materials,
               lights, light_count, light_cdf, area_count, infinite_count, mesh_pmf, environment,
               mesh_slot_of, mesh_corners, mesh_table, mesh_cdf,
               camera, options, epsilon, x0, y0, x1, y1, s0, s1, even, odd, albedo_sums, normal_sums):
    """Traces the unit's paths into the per-pixel sums `even` and `odd` (of even and odd sample indices) and, when
    options asks for features, the first hit's albedo and normal into their sums. `options`: width, seed, frame,
    sampler, max_depth, strategy, features, any_specular, samples_lights. Returns (intersection rays, shadow
    rays, paths whose radiance was not finite and was dropped)."""
    width, seed, frame, sampler, max_depth, strategy, features, any_specular, samples_lights = (
        options[0], options[1], options[2], options[3], options[4], options[5], options[6] != 0,
        options[7] != 0, options[8] != 0)
    head = rng.frame_head(np.uint64(seed), np.uint64(frame))
    lens = camera[LENS_RADIUS] > 0.0
    rays = 0
    shadow_rays = 0
    nonfinite = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            key0 = rng.pixel_hash(head, y * width + x)
            sums = np.zeros(6)  # even r, g, b, odd r, g, b
            feature = np.zeros(6)  # albedo r, g, b, normal x, y, z
            for s in range(s0, s1):
                key1 = rng.sample_word(s)
                if max_depth == 0:
                    continue
                u1, u2 = draw2(sampler, key0, key1, 0)
                l1, l2 = draw2(sampler, key0, key1, 2) if lens else (0.0, 0.0)
                ox, oy, oz, dx, dy, dz, t_near, t_far = generate1(camera, x, y, u1, u2, l1, l2)
                ox, oy, oz = ox + t_near * dx, oy + t_near * dy, oz + t_near * dz
                t_max = t_far - t_near
                br, bg, bb = 1.0, 1.0, 1.0
                lr, lg, lb = 0.0, 0.0, 0.0
                ar, ag, ab, nx_, ny_, nz_ = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                bsdf_pdf = 0.0  # 0 marks camera rays: what they hit is counted without MIS
                depth = 0
                while True:
                    t, prim, bu, bv = intersect(scene, scratch, ox, oy, oz, dx, dy, dz, 0.0, t_max)
                    rays += 1
                    # ---- emission: lights this segment reaches ----
                    for j in range(area_count):
                        t_light = light_set.intersect1(lights, j, ox, oy, oz, dx, dy, dz)
                        if t_light < t:
                            er, eg, eb = light_set.emitted1(lights, j, ox, oy, oz)
                            w = emission_weight(strategy, bsdf_pdf, lights[j, PMF] * light_set.pdf_hit1(
                                lights, j, ox, oy, oz, dx, dy, dz, t_light))
                            lr, lg, lb = lr + br * er * w, lg + bg * eg * w, lb + bb * eb * w
                    if prim < 0:
                        for j in range(area_count, area_count + infinite_count):
                            if light_set.seen1(lights, j, dx, dy, dz):
                                w = emission_weight(strategy, bsdf_pdf, lights[j, PMF] * light_set.pdf_direction1(
                                    lights, j, environment, dx, dy, dz))
                                er, eg, eb = light_set.radiance_at_infinity1(lights, j, environment, dx, dy, dz)
                                lr, lg, lb = lr + br * er * w, lg + bg * eg * w, lb + bb * eb * w
                    elif mesh_slot_of[prim] >= 0:
                        er, eg, eb = emissive_mesh.emitted1(mesh_table, mesh_slot_of, prim, dx, dy, dz)
                        w = emission_weight(strategy, bsdf_pdf, mesh_pmf * emissive_mesh.pdf_hit1(
                            mesh_table, mesh_slot_of, prim, dx, dy, dz, t))
                        lr, lg, lb = lr + br * er * w, lg + bg * eg * w, lb + bb * eb * w
                    if depth == 0:
                        ar, ag, ab = lr, lg, lb  # camera rays: all gathered so far is emission seen at full weight
                    last = 0 < max_depth <= depth + 1
                    if (last and depth > 0) or prim < 0:
                        break

                    # ---- surface: position, normals, local frame ----
                    px = corners[prim, 0] + bu * corners[prim, 3] + bv * corners[prim, 6]
                    py = corners[prim, 1] + bu * corners[prim, 4] + bv * corners[prim, 7]
                    pz = corners[prim, 2] + bu * corners[prim, 5] + bv * corners[prim, 8]
                    gx, gy, gz = face_normals[prim, 0], face_normals[prim, 1], face_normals[prim, 2]
                    entering = dx * gx + dy * gy + dz * gz < 0.0  # from the front: into the medium of a glass
                    if not entering:  # towards the incoming ray
                        gx, gy, gz = -gx, -gy, -gz
                    sx, sy, sz = gx, gy, gz
                    if smooth[prim]:
                        b0 = 1.0 - bu - bv
                        sx = b0 * vertex_normals[prim, 0] + bu * vertex_normals[prim, 3] + bv * vertex_normals[prim, 6]
                        sy = b0 * vertex_normals[prim, 1] + bu * vertex_normals[prim, 4] + bv * vertex_normals[prim, 7]
                        sz = b0 * vertex_normals[prim, 2] + bu * vertex_normals[prim, 5] + bv * vertex_normals[prim, 8]
                        length = np.sqrt(sx * sx + sy * sy + sz * sz)
                        if length == 0.0:
                            length = 1.0
                        if sx * gx + sy * gy + sz * gz < 0.0:
                            length = -length
                        sx, sy, sz = sx / length, sy / length, sz / length
                    tx, ty, tz, cx, cy, cz = basis(sx, sy, sz)
                    wox = -(dx * tx + dy * ty + dz * tz)
                    woy = -(dx * cx + dy * cy + dz * cz)
                    woz = -(dx * sx + dy * sy + dz * sz)
                    m = material_ids[prim]
                    eta = surface.crossing_eta1(materials, m, entering)
                    glass = materials[m, surface.GLASS] > 0.0
                    if glass and woz <= 0.0:
                        # Seen past the interpolated normal's horizon (a tessellated silhouette), the side a
                        # glass is entered from is the facet's: shade with the facet's own normal.
                        sx, sy, sz = gx, gy, gz
                        tx, ty, tz, cx, cy, cz = basis(sx, sy, sz)
                        wox = -(dx * tx + dy * ty + dz * tz)
                        woy = -(dx * cx + dy * cy + dz * cz)
                        woz = -(dx * sx + dy * sy + dz * sz)
                    qx, qy, qz = px + gx * epsilon, py + gy * epsilon, pz + gz * epsilon
                    if depth == 0:
                        if features:
                            ar += materials[m, surface.DIFFUSE] + materials[m, surface.F0]
                            ag += materials[m, surface.DIFFUSE + 1] + materials[m, surface.F0 + 1]
                            ab += materials[m, surface.DIFFUSE + 2] + materials[m, surface.F0 + 2]
                            nx_, ny_, nz_ = sx, sy, sz
                        if last:
                            break
                    dim = DIMS_CAMERA + DIMS_PER_BOUNCE * depth

                    # ---- emitter sampling ----
                    if samples_lights:
                        u_select = draw1(sampler, key0, key1, dim + LIGHT_CHOICE)
                        v1, v2 = draw2(sampler, key0, key1, dim + LIGHT_POINT)
                        wx, wy, wz, dist, rr, rg, rb, light_pdf, delta = light_set.set_sample1(
                            lights, light_count, light_cdf, mesh_corners, mesh_table, mesh_cdf, environment, qx, qy, qz,
                            u_select, v1, v2)
                        side = wx * gx + wy * gy + wz * gz  # a glass also lets light through from behind
                        if light_pdf > 0.0 and (side > 0.0 or (glass and side < 0.0)) and \
                                max(rr, max(rg, rb)) > 0.0:
                            wix = wx * tx + wy * ty + wz * tz
                            wiy = wx * cx + wy * cy + wz * cz
                            wiz = wx * sx + wy * sy + wz * sz
                            fr, fg, fb = surface.scatter_eval1(materials, m, eta, wox, woy, woz, wix, wiy, wiz)
                            if max(fr, max(fg, fb)) > 0.0 and (wiz > 0.0) == (side > 0.0):
                                shadow_max = dist * (1.0 - 1e-6) - 2.0 * epsilon
                                if not shadow_max < FAR:  # also for inf and NaN
                                    shadow_max = FAR
                                shadow_rays += 1
                                sox, soy, soz = qx, qy, qz
                                if side < 0.0:
                                    sox, soy, soz = px - gx * epsilon, py - gy * epsilon, pz - gz * epsilon
                                if not occluded(scene, scratch, sox, soy, soz, wx, wy, wz, 0.0, shadow_max):
                                    weight = 1.0
                                    if strategy != LIGHT_ONLY and not delta:
                                        weight = power_heuristic(light_pdf, surface.scatter_pdf1(
                                            materials, m, eta, wox, woy, woz, wix, wiy, wiz))
                                    scale = weight / light_pdf
                                    lr += br * fr * rr * scale
                                    lg += bg * fg * rg * scale
                                    lb += bb * fb * rb * scale

                    # ---- BSDF sampling ----
                    u_lobe = draw1(sampler, key0, key1, dim + LOBE) if any_specular else 1.0
                    v1, v2 = draw2(sampler, key0, key1, dim + DIRECTION)
                    wix, wiy, wiz, fr, fg, fb, bsdf_pdf, specular_delta = surface.scatter_sample1(
                        materials, m, eta, wox, woy, woz, u_lobe, v1, v2)
                    dx = wix * tx + wiy * cx + wiz * sx
                    dy = wix * ty + wiy * cy + wiz * sy
                    dz = wix * tz + wiy * cz + wiz * sz
                    side = dx * gx + dy * gy + dz * gz
                    if glass and (wiz > 0.0) != (side > 0.0):
                        # The interpolated normal and the facet disagree (a tessellated silhouette): a reflection
                        # that would enter the glass, or a refraction that would not, is mirrored in the facet's
                        # plane onto the side it was meant for, rather than lost or trapped inside.
                        dx, dy, dz = dx - 2.0 * side * gx, dy - 2.0 * side * gy, dz - 2.0 * side * gz
                        side = -side
                    if not (bsdf_pdf > 0.0 and (side > 0.0 or (glass and side < 0.0))):
                        break
                    br, bg, bb = br * fr / bsdf_pdf, bg * fg / bsdf_pdf, bb * fb / bsdf_pdf
                    if specular_delta:
                        bsdf_pdf = 0.0  # no light sample finds this direction: what it hits counts in full
                    if side < 0.0:
                        qx, qy, qz = px - gx * epsilon, py - gy * epsilon, pz - gz * epsilon
                    depth += 1

                    # ---- Russian roulette ----
                    if depth >= RR_DEPTH:
                        survival = min(max(br, max(bg, bb)), RR_MAX_SURVIVAL)
                        if not draw1(sampler, key0, key1, dim + ROULETTE) < survival:
                            break
                        br, bg, bb = br / survival, bg / survival, bb / survival
                    if not max(br, max(bg, bb)) > 0.0:
                        break
                    ox, oy, oz = qx, qy, qz
                    t_max = FAR
                if not (np.isfinite(lr) and np.isfinite(lg) and np.isfinite(lb)):
                    nonfinite += 1
                    lr, lg, lb = 0.0, 0.0, 0.0
                half = 3 * (s & 1)
                sums[half] += lr
                sums[half + 1] += lg
                sums[half + 2] += lb
                if features:
                    # OIDN, behind Blender's Denoise node, takes albedo in [0, 1]; NaN (a non-finite emitter
                    # seen) becomes 0.
                    feature[0] += min(max(ar, 0.0), 1.0) if ar == ar else 0.0
                    feature[1] += min(max(ag, 0.0), 1.0) if ag == ag else 0.0
                    feature[2] += min(max(ab, 0.0), 1.0) if ab == ab else 0.0
                    feature[3] += nx_
                    feature[4] += ny_
                    feature[5] += nz_
            i, j = y - y0, x - x0
            for c in range(3):
                even[i, j, c] = sums[c]
                odd[i, j, c] = sums[3 + c]
                if features:
                    albedo_sums[i, j, c] = feature[c]
                    normal_sums[i, j, c] = feature[3 + c]
    return rays, shadow_rays, nonfinite
