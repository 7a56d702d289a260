"""The path tracer's kernel: one compiled function traces a whole work unit, a path at a time.

Unidirectional path tracing with next-event estimation and multiple importance sampling (power heuristic) between
light and BSDF sampling, Russian roulette, and Mitsuba's meaning of `max_depth` (1 renders only directly visible
emitters, 2 adds direct lighting, −1 is unbounded). Embree is called for every ray (`embree.intersect`,
`embree.occluded`); the materials and lights are their modules' scalar functions, which only evaluate and sample.

Random dimensions: 0–1 pixel jitter, 2–3 lens; then per vertex, from its first: light choice, light point (2),
lobe, direction (2), roulette, one spare. A dimension's number is a pure function of the path's key and the
dimension, so which dimensions a scene draws changes none of the others.

A thin sheet of glass (bsdfs/thin_dielectric.py) that a path crosses is a vertex that scatters nothing: the path
goes on along its line, its length (`depth`, which max_depth and roulette count) and its MIS state (the density of
the last real bounce, measured from where that bounce was) unchanged, as a shadow ray crossing the sheet sees it.
So the light through a window is found both by light samples and by the paths that hit the light, with one MIS
weight between them. Each crossing still takes its own random dimensions.

Light paths by type, as Cycles counts them (options `limits` on): each bounce is diffuse, glossy or transmission
by the lobe its BSDF sample chose (`surface.bounce_kind1`), and a sheet's crossing or a cut-out's masked part passed
is transparent. A path whose diffuse, glossy or transmission bounces exceed their limit ends at its next surface
as one whose depth ran out does: that surface's emission counts, sheets are still crossed. One whose transparent
passes exceed theirs ends at its next surface even if that is a sheet or a masked part (which then adds nothing),
and its shadow rays pass no more of them than it has left. Cycles' limits are these counts' (its kernel compares
with the limit + 1), so max_depth = total bounces + 2 and a limit of 0 still lets one bounce of its kind find
emitters. Clamping (options `clamping`) scales down each contribution whose channels' mean exceeds Cycles' clamp:
the direct one for what the first surface gathers (emitters seen by the camera, its light samples and the emitters
its BSDF sample finds), the indirect one for all later contributions. With a transparent film (options
`transparent`), camera rays that reach the world through nothing but masked parts of cut-outs leave it out and
count as transparent in the unit's alpha sums; light samples and later bounces still see it.
"""
from __future__ import annotations

import numpy as np

from ..scene.scene_data import SEEN_BY_CAMERA, SEEN_BY_SHADOW
from . import closures, rng, shading, sobol
from .bsdfs import surface, thin_dielectric
from .camera import HEIGHT, LENS_RADIUS, TAN_Y, generate1
from .embree import intersect, occluded
from .jit import leaf, njit
from .lights import emissive_mesh, light_set
from .lights.base import PMF, VISIBILITY
from .sampling import basis, power_heuristic

RR_DEPTH = 5  # Mitsuba's default: roulette starts after five bounces
RR_MAX_SURVIVAL = 0.95
FAR = 1e30
MAX_VERTICES = 1024  # sheet crossings, which a depth limit does not count, end somewhere: a guard against a stack
DIMS_CAMERA = 4
DIMS_PER_BOUNCE = 8
LIGHT_CHOICE, LIGHT_POINT, LOBE, DIRECTION, ROULETTE, CLOSURE = 0, 1, 3, 4, 6, 7
MIS, BSDF_ONLY, LIGHT_ONLY = 0, 1, 2  # how emitters are found (see PathTracer)
NO_LIMIT = 1 << 40  # a bounce limit that is none
# A path's bounce counts by kind: surface.DIFFUSE_BOUNCE, GLOSSY_BOUNCE and TRANSMISSION_BOUNCE, then these.
TRANSPARENT_BOUNCE, ENDED = 3, 4  # transparent passes; 1 once a kind ran out (the path's next surface is its last)
# Indices in options: whether bounces are limited by kind, the four limits from LIMITS on, clamping, a
# transparent film, and whether any triangle or light is hidden from some kind of ray.
LIMITS_ON, LIMITS, CLAMPING, TRANSPARENT, ANY_HIDDEN, ANY_MIXTURE = 11, 12, 16, 17, 18, 19


@leaf(inline=False)
def draw1(sampler, key0, key1, dim):
    if sampler == rng.SOBOL:
        return sobol.point1(key0, key1, dim)
    return rng.independent(key0, key1, dim)


@leaf(inline=False)
def draw2(sampler, key0, key1, dim):
    if sampler == rng.SOBOL:
        return sobol.point2(key0, key1, dim)
    return rng.independent(key0, key1, dim), rng.independent(key0, key1, dim + 1)


@leaf
def emission_weight(strategy, bsdf_pdf, light_pdf):
    """The weight of an emitter that a ray hit; camera rays (bsdf_pdf 0) see emitters at full weight."""
    if strategy == BSDF_ONLY:
        return 1.0
    if bsdf_pdf <= 0.0:
        return 1.0
    if strategy == LIGHT_ONLY:
        return 0.0
    return power_heuristic(bsdf_pdf, light_pdf)


@leaf(inline=False)
def cut_away1(material_ids, textures, prim, bu, bv):
    """Whether the hit lies in a cut-out's masked part: its opacity texture below the material's
    opacityThreshold (read at the finest level: a mask is not blurred by distance)."""
    m = material_ids[prim]
    threshold = textures.cutout[m]
    if threshold <= 0.0 or not textures.masks[m] & (1 << shading.OPACITY):
        return False  # a cut-out of constant opacity is either whole or, masked everywhere, not in the scene
    return shading.opacity1(textures, m, prim, bu, bv, 0.0) < threshold


@leaf(inline=False)  # off the path of renders without clamps: four inlined copies would grow the loop
def clamp1(r, g, b, limit):
    """Cycles' sample clamp: a contribution whose channels' mean magnitude exceeds `limit` is scaled down, colour
    kept, to that mean (Cycles compares the channels' sum with 3 × its setting). 0: no clamp."""
    total = abs(r) + abs(g) + abs(b)
    if limit > 0.0 and total > 3.0 * limit:
        scale = 3.0 * limit / total
        return r * scale, g * scale, b * scale
    return r, g, b


@leaf
def transparent_left1(options, counts):
    """The transparent passes a path has left before its next surface is its last: NO_LIMIT without limits."""
    if options[LIMITS_ON] == 0:
        return NO_LIMIT
    return options[LIMITS + TRANSPARENT_BOUNCE] + 1 - counts[TRANSPARENT_BOUNCE]


@leaf(inline=False)
def first_hit1(scene, scratch, material_ids, textures, visibility, seen_by, epsilon, ox, oy, oz, dx, dy, dz, t_max,
               passes):
    """The nearest hit along the ray that no cut-out masks away and whose triangle rays of kind `seen_by` (a
    SEEN_BY_* bit) see, passing at most `passes` masked parts: (t, prim, bu, bv, intersection rays cast, masked
    parts passed, whether the hit is a masked part the ray could not pass). Only scenes with cut-outs or hidden
    triangles call it: the others call Embree directly (and `occluded` for shadows)."""
    t_min = 0.0
    cast = 0
    passed = 0
    while True:
        t, prim, bu, bv = intersect(scene, scratch, ox, oy, oz, dx, dy, dz, t_min, t_max)
        cast += 1
        if prim >= 0 and not visibility[prim] & seen_by:
            t_min = t + epsilon  # not there for this kind of ray: no transparent pass either
            continue
        if prim < 0 or not cut_away1(material_ids, textures, prim, bu, bv):
            return t, prim, bu, bv, cast, passed, False
        if passed >= passes:
            return t, prim, bu, bv, cast, passed, True
        passed += 1
        t_min = t + epsilon


@leaf
def facing_normal1(face_normals, vertex_normals, smooth, prim, bu, bv, dx, dy, dz):
    """The facet's normal turned towards the ray's origin, and the shading normal turned to agree with it."""
    gx, gy, gz = face_normals[prim, 0], face_normals[prim, 1], face_normals[prim, 2]
    if dx * gx + dy * gy + dz * gz >= 0.0:
        gx, gy, gz = -gx, -gy, -gz
    if not smooth[prim]:
        return gx, gy, gz, gx, gy, gz
    b0 = 1.0 - bu - bv
    sx = b0 * vertex_normals[prim, 0] + bu * vertex_normals[prim, 3] + bv * vertex_normals[prim, 6]
    sy = b0 * vertex_normals[prim, 1] + bu * vertex_normals[prim, 4] + bv * vertex_normals[prim, 7]
    sz = b0 * vertex_normals[prim, 2] + bu * vertex_normals[prim, 5] + bv * vertex_normals[prim, 8]
    length = np.sqrt(sx * sx + sy * sy + sz * sz)
    if length == 0.0:
        length = 1.0
    if sx * gx + sy * gy + sz * gz < 0.0:
        length = -length
    return gx, gy, gz, sx / length, sy / length, sz / length


@leaf(inline=False)
def shadow_transmittance1(scene, scratch, face_normals, vertex_normals, smooth, material_ids, visibility, materials,
                          textures, any_cutout, epsilon, ox, oy, oz, dx, dy, dz, t_max, passes):
    """What of a light sample's radiance reaches o along d: (r, g, b, intersection rays cast). Triangles hidden
    from shadow rays are not there; cut-away parts of cut-outs let it all through, the sheets of thin glass each
    their transmittance (at the cosine the path would see, with the shading normal the kernel's surface uses; a
    normal map is not read), anything else nothing; more than `passes` of them (the path's transparent bounces
    left) block it."""
    tr, tg, tb = 1.0, 1.0, 1.0
    t_min = 0.0
    cast = 0
    passed = 0
    while True:
        t, prim, bu, bv = intersect(scene, scratch, ox, oy, oz, dx, dy, dz, t_min, t_max)
        cast += 1
        if prim < 0:
            return tr, tg, tb, cast
        t_min = t + epsilon
        if not visibility[prim] & SEEN_BY_SHADOW:
            continue
        if passed >= passes:
            return 0.0, 0.0, 0.0, cast
        passed += 1
        if any_cutout and cut_away1(material_ids, textures, prim, bu, bv):
            continue
        m = material_ids[prim]
        w = materials[m, surface.GLASS]
        if materials[m, surface.THIN] <= 0.0 or w <= 0.0:
            return 0.0, 0.0, 0.0, cast
        gx, gy, gz, sx, sy, sz = facing_normal1(face_normals, vertex_normals, smooth, prim, bu, bv, dx, dy, dz)
        cos_o = -(dx * sx + dy * sy + dz * sz)
        if cos_o <= 0.0:
            cos_o = -(dx * gx + dy * gy + dz * gz)
        sr, sg, sb = thin_dielectric.transmittance1(materials[m, surface.TINT], materials[m, surface.TINT + 1],
                                                    materials[m, surface.TINT + 2], materials[m, surface.ETA], cos_o)
        tr, tg, tb = tr * w * sr, tg * w * sg, tb * w * sb
        if not max(tr, max(tg, tb)) > 0.0:
            return 0.0, 0.0, 0.0, cast


@njit
def trace_unit(scene, scratch, corners, face_normals, vertex_normals, smooth, material_ids, visibility, materials,
               closure_spans, closure_table, textures, lights, light_count, light_cdf, area_count, infinite_count,
               mesh_pmf, environment, mesh_slot_of, mesh_corners, mesh_table, mesh_cdf,
               camera, options, clamps, epsilon, x0, y0, x1, y1, s0, s1, even, odd, albedo_sums, normal_sums,
               alpha_sums):
    """Traces the unit's paths into the per-pixel sums `even` and `odd` (of even and odd sample indices) and, when
    options asks for features, the first hit's albedo and normal into their sums, and with a transparent film each
    sample's alpha into `alpha_sums`. `visibility`: each triangle's SEEN_BY_* bits. `closure_spans` and
    `closure_table`: the closures of materials that are mixtures (closures.py). `textures`: the scene's
    `KernelTextures`. `options`: width, seed, frame, sampler, max_depth, strategy, features, any_specular,
    samples_lights, any_cutout, any_sheet, limits, the diffuse, glossy, transmission and transparent bounce limits,
    clamping, transparent, any_hidden, any_mixture. `clamps`: the direct and indirect
    clamp. Returns (intersection rays, shadow rays, paths whose radiance was not finite and was dropped)."""
    width, seed, frame, sampler, max_depth, strategy = options[0], options[1], options[2], options[3], options[4], \
        options[5]
    features, any_specular, samples_lights, any_cutout, any_sheet = (
        options[6] != 0, options[7] != 0, options[8] != 0, options[9] != 0, options[10] != 0)
    # The options of light paths and the film are read where they are used, not held in locals: the path loop of a
    # render without them keeps its registers for itself.
    head = rng.frame_head(np.uint64(seed), np.uint64(frame))
    lens = camera[LENS_RADIUS] > 0.0
    # A texture footprint is a quarter of the angle a pixel subtends: the pixel's samples already average over the
    # pixel, so a filter as wide again would blur twice (pbrt-v4 narrows its ray differentials so, at 16 spp).
    spread = 0.25 * 2.0 * camera[TAN_Y] / camera[HEIGHT]
    frames, masks = textures.frames, textures.masks
    rays = 0
    shadow_rays = 0
    nonfinite = 0
    # A path's bounces by kind, in memory rather than in locals: the path loop of a render without limits keeps
    # its registers.
    counts = np.zeros(5, np.int64)
    for y in range(y0, y1):
        for x in range(x0, x1):
            key0 = rng.pixel_hash(head, y * width + x)
            sums = np.zeros(7)  # even r, g, b, odd r, g, b, and the samples that saw the world through the film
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
                seen_by = SEEN_BY_CAMERA  # the kind of ray, for ray visibility: the last bounce's (or the camera)
                depth = 0
                vertex = 0  # depth, and the sheets crossed
                travelled = 0.0
                if options[LIMITS_ON]:
                    counts[:] = 0
                # Where the last real bounce was, and how far the ray has come from there across sheets: what
                # the density of a light sample from there, for MIS, is measured from.
                bx, by, bz, carried = ox, oy, oz, 0.0
                while True:
                    spent = False  # a masked part of a cut-out that the path had no transparent bounce left for
                    if any_cutout or options[ANY_HIDDEN]:
                        passes = transparent_left1(options, counts)
                        t, prim, bu, bv, cast, passed, spent = first_hit1(
                            scene, scratch, material_ids, textures, visibility, seen_by, epsilon, ox, oy, oz, dx, dy,
                            dz, t_max, passes)
                        rays += cast
                        if options[LIMITS_ON]:
                            counts[TRANSPARENT_BOUNCE] += passed
                    else:
                        t, prim, bu, bv = intersect(scene, scratch, ox, oy, oz, dx, dy, dz, 0.0, t_max)
                        rays += 1
                    # ---- emission: lights this segment reaches ----
                    # (Clamped as direct light where Cycles' is: what the camera ray and the first surface's BSDF
                    # sample find.)
                    for j in range(area_count):
                        t_light = light_set.intersect1(lights, j, ox, oy, oz, dx, dy, dz)
                        if t_light < t and np.int64(lights[j, VISIBILITY]) & seen_by:
                            er, eg, eb = light_set.emitted1(lights, j, ox, oy, oz)
                            w = emission_weight(strategy, bsdf_pdf, lights[j, PMF] * light_set.pdf_hit1(
                                lights, j, bx, by, bz, dx, dy, dz, carried + t_light))
                            cr, cg, cb = br * er * w, bg * eg * w, bb * eb * w
                            if options[CLAMPING]:
                                cr, cg, cb = clamp1(cr, cg, cb, clamps[0] if depth <= 1 else clamps[1])
                            lr, lg, lb = lr + cr, lg + cg, lb + cb
                    if prim < 0:
                        if options[TRANSPARENT] != 0 and vertex == 0:
                            sums[6] += 1.0
                        else:
                            for j in range(area_count, area_count + infinite_count):
                                if light_set.seen1(lights, j, dx, dy, dz) and \
                                        np.int64(lights[j, VISIBILITY]) & seen_by:
                                    w = emission_weight(strategy, bsdf_pdf, lights[j, PMF] * light_set.pdf_direction1(
                                        lights, j, environment, dx, dy, dz))
                                    er, eg, eb = light_set.radiance_at_infinity1(lights, j, environment, dx, dy, dz)
                                    cr, cg, cb = br * er * w, bg * eg * w, bb * eb * w
                                    if options[CLAMPING]:
                                        cr, cg, cb = clamp1(cr, cg, cb, clamps[0] if depth <= 1 else clamps[1])
                                    lr, lg, lb = lr + cr, lg + cg, lb + cb
                    elif mesh_slot_of[prim] >= 0 and not spent:
                        er, eg, eb = emissive_mesh.emitted1(mesh_table, mesh_slot_of, prim, dx, dy, dz)
                        if masks[material_ids[prim]] & (1 << shading.EMISSION) and max(er, max(eg, eb)) > 0.0:
                            footprint = spread * (travelled + t) * frames[prim, shading.ST_PER_WORLD]
                            er, eg, eb = shading.emission1(textures, material_ids[prim], prim, bu, bv, footprint)
                        w = emission_weight(strategy, bsdf_pdf, mesh_pmf * emissive_mesh.pdf_hit1(
                            mesh_table, mesh_slot_of, prim, dx, dy, dz, carried + t))
                        cr, cg, cb = br * er * w, bg * eg * w, bb * eb * w
                        if options[CLAMPING]:
                            cr, cg, cb = clamp1(cr, cg, cb, clamps[0] if depth <= 1 else clamps[1])
                        lr, lg, lb = lr + cr, lg + cg, lb + cb
                    if vertex == 0:
                        ar, ag, ab = lr, lg, lb  # camera rays: all gathered so far is emission seen at full weight
                    travelled += t
                    last = 0 < max_depth <= depth + 1
                    # A sheet at the last depth still lets the path through, as it does the shadow rays of the
                    # vertex before it.
                    sheet = any_sheet and prim >= 0 and materials[material_ids[prim], surface.THIN] > 0.0
                    if options[LIMITS_ON]:
                        last = last or counts[ENDED] != 0
                        if spent or counts[TRANSPARENT_BOUNCE] > options[LIMITS + TRANSPARENT_BOUNCE]:
                            last, sheet = True, False
                    if (last and depth > 0 and not sheet) or prim < 0 or vertex >= MAX_VERTICES:
                        break

                    # ---- surface: position, normals, local frame ----
                    px = corners[prim, 0] + bu * corners[prim, 3] + bv * corners[prim, 6]
                    py = corners[prim, 1] + bu * corners[prim, 4] + bv * corners[prim, 7]
                    pz = corners[prim, 2] + bu * corners[prim, 5] + bv * corners[prim, 8]
                    # From the front: into the medium of a glass. The normals face the incoming ray.
                    entering = (dx * face_normals[prim, 0] + dy * face_normals[prim, 1]
                                + dz * face_normals[prim, 2]) < 0.0
                    gx, gy, gz, sx, sy, sz = facing_normal1(face_normals, vertex_normals, smooth, prim, bu, bv,
                                                            dx, dy, dz)
                    m = material_ids[prim]
                    dim = DIMS_CAMERA + DIMS_PER_BOUNCE * vertex
                    pr, pg, pb = 1.0, 1.0, 1.0
                    if options[ANY_MIXTURE] and closure_spans[m, 1] > 0:
                        # A Mix or Add Shader: this hit scatters as one of its closures (see closures.py).
                        m, pr, pg, pb = closures.pick1(closure_spans, closure_table, m,
                                                       draw1(sampler, key0, key1, dim + CLOSURE),
                                                       abs(dx * sx + dy * sy + dz * sz), not entering)
                        if m < 0:
                            break
                        br, bg, bb = br * pr, bg * pg, bb * pb
                    mt, mi = materials, m  # the material's row, or its copy as its textures make it here
                    mask = masks[m]
                    if mask:
                        nx, ny, nz = shading.shade_textured1(materials, m, textures, prim, bu, bv, spread * travelled,
                                                             sx, sy, sz)
                        mt, mi = textures.row, 0
                        # A bent normal that faces away from the viewer would leave no valid reflection.
                        if -(dx * nx + dy * ny + dz * nz) > 0.0:
                            sx, sy, sz = nx, ny, nz
                    tx, ty, tz, cx, cy, cz = basis(sx, sy, sz)
                    wox = -(dx * tx + dy * ty + dz * tz)
                    woy = -(dx * cx + dy * cy + dz * cz)
                    woz = -(dx * sx + dy * sy + dz * sz)
                    eta = surface.crossing_eta1(mt, mi, entering)
                    glass = mt[mi, surface.GLASS] > 0.0
                    if glass and woz <= 0.0:
                        # Seen past the interpolated normal's horizon (a tessellated silhouette), the side a
                        # glass is entered from is the facet's: shade with the facet's own normal.
                        sx, sy, sz = gx, gy, gz
                        tx, ty, tz, cx, cy, cz = basis(sx, sy, sz)
                        wox = -(dx * tx + dy * ty + dz * tz)
                        woy = -(dx * cx + dy * cy + dz * cz)
                        woz = -(dx * sx + dy * sy + dz * sz)
                    qx, qy, qz = px + gx * epsilon, py + gy * epsilon, pz + gz * epsilon
                    if vertex == 0:
                        if features:
                            ar += (mt[mi, surface.DIFFUSE] + mt[mi, surface.F0]) * pr
                            ag += (mt[mi, surface.DIFFUSE + 1] + mt[mi, surface.F0 + 1]) * pg
                            ab += (mt[mi, surface.DIFFUSE + 2] + mt[mi, surface.F0 + 2]) * pb
                            nx_, ny_, nz_ = sx, sy, sz
                    if last and not sheet:
                        break

                    # ---- emitter sampling ----
                    if samples_lights and not last:  # (last: a sheet, whose opaque part would lengthen the path)
                        u_select = draw1(sampler, key0, key1, dim + LIGHT_CHOICE)
                        v1, v2 = draw2(sampler, key0, key1, dim + LIGHT_POINT)
                        wx, wy, wz, dist, rr, rg, rb, light_pdf, delta, lit, b1, b2 = light_set.set_sample1(
                            lights, light_count, light_cdf, mesh_corners, mesh_table, mesh_cdf, environment, qx, qy, qz,
                            u_select, v1, v2)
                        if lit >= 0 and masks[material_ids[lit]] & (1 << shading.EMISSION) and \
                                max(rr, max(rg, rb)) > 0.0:
                            rr, rg, rb = shading.emission1(textures, material_ids[lit], lit, b1, b2, 0.0)
                        side = wx * gx + wy * gy + wz * gz  # a glass also lets light through from behind
                        if light_pdf > 0.0 and (side > 0.0 or (glass and side < 0.0)) and \
                                max(rr, max(rg, rb)) > 0.0:
                            wix = wx * tx + wy * ty + wz * tz
                            wiy = wx * cx + wy * cy + wz * cz
                            wiz = wx * sx + wy * sy + wz * sz
                            fr, fg, fb = surface.scatter_eval1(mt, mi, eta, wox, woy, woz, wix, wiy, wiz)
                            if max(fr, max(fg, fb)) > 0.0 and (wiz > 0.0) == (side > 0.0):
                                shadow_max = dist * (1.0 - 1e-6) - 2.0 * epsilon
                                if not shadow_max < FAR:  # also for inf and NaN
                                    shadow_max = FAR
                                sox, soy, soz = qx, qy, qz
                                if side < 0.0:
                                    sox, soy, soz = px - gx * epsilon, py - gy * epsilon, pz - gz * epsilon
                                vr = vg = vb = 1.0
                                shadow_rays += 1
                                if occluded(scene, scratch, sox, soy, soz, wx, wy, wz, 0.0, shadow_max):
                                    vr = vg = vb = 0.0
                                    if any_cutout or any_sheet or options[ANY_HIDDEN]:
                                        # Something is in the way: a cut-away part, a sheet or a triangle hidden
                                        # from shadows lets light by.
                                        vr, vg, vb, cast = shadow_transmittance1(
                                            scene, scratch, face_normals, vertex_normals, smooth, material_ids,
                                            visibility, materials, textures, any_cutout, epsilon, sox, soy, soz, wx,
                                            wy, wz, shadow_max, transparent_left1(options, counts))
                                        shadow_rays += cast
                                if max(vr, max(vg, vb)) > 0.0:
                                    weight = 1.0
                                    if strategy != LIGHT_ONLY and not delta:
                                        weight = power_heuristic(light_pdf, surface.scatter_pdf1(
                                            mt, mi, eta, wox, woy, woz, wix, wiy, wiz))
                                    scale = weight / light_pdf
                                    cr = br * fr * rr * vr * scale
                                    cg = bg * fg * rg * vg * scale
                                    cb = bb * fb * rb * vb * scale
                                    if options[CLAMPING]:
                                        cr, cg, cb = clamp1(cr, cg, cb, clamps[0] if depth == 0 else clamps[1])
                                    lr += cr
                                    lg += cg
                                    lb += cb

                    # ---- BSDF sampling ----
                    u_lobe = draw1(sampler, key0, key1, dim + LOBE) if any_specular else 1.0
                    v1, v2 = draw2(sampler, key0, key1, dim + DIRECTION)
                    wix, wiy, wiz, fr, fg, fb, sampled_pdf, specular_delta = surface.scatter_sample1(
                        mt, mi, eta, wox, woy, woz, u_lobe, v1, v2)
                    if sheet and specular_delta and wiz < 0.0:
                        # Across the sheet on the same line; the origin just past it, on the far side.
                        br, bg, bb = br * fr, bg * fg, bb * fb
                        if not max(br, max(bg, bb)) > 0.0:
                            break
                        ox, oy, oz = px - gx * epsilon, py - gy * epsilon, pz - gz * epsilon
                        carried += t
                        t_max = t_max - t
                        vertex += 1
                        if options[LIMITS_ON]:
                            counts[TRANSPARENT_BOUNCE] += 1
                        continue
                    if last:
                        break
                    bsdf_pdf = sampled_pdf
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
                    vertex += 1
                    if options[LIMITS_ON] or options[ANY_HIDDEN]:
                        kind = surface.bounce_kind1(mt, mi, u_lobe, wiz)
                        seen_by = SEEN_BY_CAMERA << (1 + kind)  # SEEN_BY_DIFFUSE, _GLOSSY or _TRANSMISSION
                        if options[LIMITS_ON]:
                            counts[kind] += 1
                            if counts[kind] > options[LIMITS + kind]:
                                counts[ENDED] = 1

                    # ---- Russian roulette ----
                    if depth >= RR_DEPTH:
                        survival = min(max(br, max(bg, bb)), RR_MAX_SURVIVAL)
                        if not draw1(sampler, key0, key1, dim + ROULETTE) < survival:
                            break
                        br, bg, bb = br / survival, bg / survival, bb / survival
                    if not max(br, max(bg, bb)) > 0.0:
                        break
                    ox, oy, oz = qx, qy, qz
                    bx, by, bz, carried = qx, qy, qz, 0.0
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
            if options[TRANSPARENT]:
                alpha_sums[i, j] = (s1 - s0) - sums[6]
    return rays, shadow_rays, nonfinite
