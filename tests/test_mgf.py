"""The MGF importer (scenes/mgf.py) on hand-written snippets with known geometry, and the paper's scenes."""
import math

import numpy as np
import pytest

from troupe.scenes.mgf import (MGFError, MGFWarning, View, blackbody_xy, read_mgf, spectrum_xy, write_usd,
                               xy_to_rgb)

SQUARE = """
v a =
\tp 0 0 0
v b =
\tp 1 0 0
v c =
\tp 1 1 0
v d =
\tp 0 1 0
"""
CENTRE = """
v o =
\tp 0 0 0
\tn 0 0 1
v top =
\tp 0 0 2
"""


def load(tmp_path, text, name="t.mgf", **kw):
    path = tmp_path / name
    path.write_text(text)
    return read_mgf(path, **kw)


def geometry(scene):
    """All triangles (T, 3, 3), their unit face normals and the shading normals (T, 3, 3)."""
    tris, shading = [], []
    for g in scene.groups:
        p, n, t = g.arrays()
        tris.append(p[t])
        shading.append(n[t])
    tris = np.concatenate(tris)
    face = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    area2 = np.linalg.norm(face, axis=1)
    return tris, face / area2[:, None], np.concatenate(shading), area2 / 2


def area(scene):
    return geometry(scene)[3].sum()


# ---------------------------------------------------------------- faces

def test_unit_square_face(tmp_path):
    scene = load(tmp_path, SQUARE + "f a b c d\n")
    tris, normals, shading, areas = geometry(scene)
    assert areas.sum() == pytest.approx(1.0)
    assert np.allclose(normals, [0, 0, 1]) and np.allclose(shading, [0, 0, 1])
    assert np.allclose(tris.reshape(-1, 3).min(0), 0) and np.allclose(tris.reshape(-1, 3).max(0), [1, 1, 0])
    assert scene.primitives["f"] == 1


def test_reversed_face_faces_down(tmp_path):
    _, normals, _, _ = geometry(load(tmp_path, SQUARE + "f d c b a\n"))
    assert np.allclose(normals, [0, 0, -1])


def test_non_convex_face_keeps_its_area_and_orientation(tmp_path):
    pts = [(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)]  # an L of area 5
    text = "".join(f"v p{i} =\n\tp {x} {y} 0\n" for i, (x, y) in enumerate(pts)) + "f p0 p1 p2 p3 p4 p5\n"
    _, normals, _, areas = geometry(load(tmp_path, text))
    assert areas.sum() == pytest.approx(5.0)
    assert np.allclose(normals, [0, 0, 1])


def test_face_with_a_seamed_hole(tmp_path):
    # a 4×4 wall with a 2×2 window, written as MGF's seam: outer loop, into the hole, round it backwards, out
    outer = [(0, 0), (4, 0), (4, 4), (0, 4)]
    hole = [(1, 1), (1, 3), (3, 3), (3, 1)]
    text = "".join(f"v o{i} =\n\tp {x} {y} 0\n" for i, (x, y) in enumerate(outer))
    text += "".join(f"v h{i} =\n\tp {x} {y} 0\n" for i, (x, y) in enumerate(hole))
    text += "f o0 o1 o2 o3 h0 h1 h2 h3 h0 o3\n"
    tris, normals, _, areas = geometry(load(tmp_path, text))
    assert areas.sum() == pytest.approx(12.0)
    assert np.allclose(normals, [0, 0, 1])
    centroids = tris.mean(axis=1)
    inside_hole = (np.abs(centroids[:, 0] - 2) < 1) & (np.abs(centroids[:, 1] - 2) < 1)
    assert not inside_hole.any()


def test_vertex_normals_are_used_on_faces(tmp_path):
    text = SQUARE.replace("p 0 0 0", "p 0 0 0\n\tn 0 1 1") + "v a\n\tn 0 1 1\n"
    text += "".join(f"v {v}\n\tn 0 1 1\n" for v in "bcd") + "f a b c d\n"
    _, _, shading, _ = geometry(load(tmp_path, text))
    assert np.allclose(shading, [0, 1 / math.sqrt(2), 1 / math.sqrt(2)])


def test_vertices_are_transformed_when_used_not_when_defined(tmp_path):
    text = "xf -t 10 0 0\n" + SQUARE + "xf\nf a b c d\n"
    tris, *_ = geometry(load(tmp_path, text))
    assert np.allclose(tris.reshape(-1, 3).min(0), 0)


def test_line_continuation(tmp_path):
    tris, *_ = geometry(load(tmp_path, SQUARE + "f a b \\\n  c d\n"))
    assert len(tris) == 2


# ---------------------------------------------------------------- curved primitives

def test_sphere_area_orientation_and_bounds(tmp_path):
    scene = load(tmp_path, "v c =\n\tp 1 2 3\nsph c 0.5\n", chord_tolerance=0.001)
    tris, normals, shading, areas = geometry(scene)
    # an inscribed tessellation loses area as the square of the angle step: well under 1 % here
    assert areas.sum() == pytest.approx(4 * math.pi * 0.25, rel=0.01)
    assert areas.sum() < 4 * math.pi * 0.25
    outward = tris.mean(axis=1) - [1, 2, 3]
    assert np.all((normals * outward).sum(1) > 0)
    assert np.all((shading * (tris - [1, 2, 3])).sum(2) > 0)
    pts = tris.reshape(-1, 3)
    assert np.allclose(pts.min(0), [0.5, 1.5, 2.5], atol=0.002) and np.allclose(pts.max(0), [1.5, 2.5, 3.5],
                                                                                 atol=0.002)


def test_tessellation_density_follows_the_tolerance(tmp_path):
    coarse = load(tmp_path, "v c =\n\tp 0 0 0\nsph c 1\n", chord_tolerance=0.05)
    fine = load(tmp_path, "v c =\n\tp 0 0 0\nsph c 1\n", chord_tolerance=0.002)
    assert fine.triangle_count > 4 * coarse.triangle_count
    for scene, tol in ((coarse, 0.05), (fine, 0.002)):  # every vertex on the sphere, every chord within tol
        tris, *_ = geometry(scene)
        centroid_radius = np.linalg.norm(tris.mean(axis=1), axis=1)
        assert np.all(1 - centroid_radius < 2 * tol)


def test_inward_sphere(tmp_path):
    tris, normals, shading, _ = geometry(load(tmp_path, "v c =\n\tp 0 0 0\nsph c -1\n"))
    assert np.all((normals * tris.mean(axis=1)).sum(1) < 0)
    assert np.all((shading * tris).sum(2) < 0)


def test_cylinder_lateral_area_and_orientation(tmp_path):
    scene = load(tmp_path, CENTRE + "cyl o 0.5 top\n")
    tris, normals, _, areas = geometry(scene)
    assert areas.sum() == pytest.approx(2 * math.pi * 0.5 * 2, rel=0.005)
    radial = tris.mean(axis=1) * [1, 1, 0]
    assert np.all((normals * radial).sum(1) > 0)
    assert np.allclose(normals[:, 2], 0, atol=1e-9)  # open-ended: no caps
    pts = tris.reshape(-1, 3)
    assert np.allclose(pts[:, 2].min(), 0) and np.allclose(pts[:, 2].max(), 2)
    assert np.allclose(np.linalg.norm(pts[:, :2], axis=1), 0.5)


def test_cone_area_and_normals_tilt_towards_the_narrow_end(tmp_path):
    tris, normals, shading, areas = geometry(load(tmp_path, CENTRE + "cone o 1 top 0.5\n"))
    slant = math.hypot(2, 0.5)
    assert areas.sum() == pytest.approx(math.pi * (1 + 0.5) * slant, rel=0.005)
    assert np.all(normals[:, 2] > 0) and np.all(shading[..., 2] > 0)
    assert np.allclose(shading[..., 2], 0.5 / slant)


def test_cone_to_a_point_and_inward_cone(tmp_path):
    _, _, _, areas = geometry(load(tmp_path, CENTRE + "cone o 1 top 0\n"))
    assert areas.sum() == pytest.approx(math.pi * math.hypot(2, 1), rel=0.005)
    tris, normals, _, _ = geometry(load(tmp_path, CENTRE + "cone o -1 top -0.5\n"))
    assert np.all((normals * (tris.mean(axis=1) * [1, 1, 0])).sum(1) < 0)
    with pytest.raises(MGFError, match="same sign"):
        load(tmp_path, CENTRE + "cone o -1 top 0.5\n")


def test_ring_and_disk(tmp_path):
    tris, normals, _, areas = geometry(load(tmp_path, CENTRE + "ring o 0.5 1\n"))
    assert areas.sum() == pytest.approx(math.pi * (1 - 0.25), rel=0.005)
    assert np.allclose(normals, [0, 0, 1])
    assert np.linalg.norm(tris.reshape(-1, 3), axis=1).min() == pytest.approx(0.5)
    down = CENTRE.replace("n 0 0 1", "n 0 0 -3")
    _, normals, _, areas = geometry(load(tmp_path, down + "ring o 0 2\n"))
    assert areas.sum() == pytest.approx(math.pi * 4, rel=0.005)
    assert np.allclose(normals, [0, 0, -1])


def test_ring_needs_a_normal(tmp_path):
    with pytest.raises(MGFError, match=r"t\.mgf:4: .*no normal"):
        load(tmp_path, "v o =\n\tp 0 0 0\n\nring o 0 1\n")


# ---------------------------------------------------------------- transforms

def test_transform_arguments_apply_left_to_right(tmp_path):
    unit = "v p =\n\tp 1 0 0\nsph p 0.01\n"
    scene = load(tmp_path, "xf -s 2 -rz 90 -t 0 0 5\n" + unit + "xf\n")
    centre = geometry(scene)[0].reshape(-1, 3).mean(0)
    assert np.allclose(centre, [0, 2, 5], atol=1e-3)  # scaled, then rotated, then moved
    scene = load(tmp_path, "xf -t 0 0 5 -rz 90 -s 2\n" + unit + "xf\n")
    assert np.allclose(geometry(scene)[0].reshape(-1, 3).mean(0), [0, 2, 10], atol=1e-3)


def test_nested_transforms_apply_the_inner_first(tmp_path):
    text = "xf -rz 90\nxf -t 1 0 0\nv p =\n\tp 0 0 0\nsph p 0.01\nxf\nxf\n"
    assert np.allclose(geometry(load(tmp_path, text))[0].reshape(-1, 3).mean(0), [0, 1, 0], atol=1e-3)


def test_rotations_are_counter_clockwise_about_each_axis(tmp_path):
    for flag, point, expected in (("-rx", (0, 1, 0), (0, 0, 1)), ("-ry", (0, 0, 1), (1, 0, 0)),
                                  ("-rz", (1, 0, 0), (0, 1, 0))):
        text = f"xf {flag} 90\nv p =\n\tp {point[0]} {point[1]} {point[2]}\nsph p 0.01\nxf\n"
        assert np.allclose(geometry(load(tmp_path, text))[0].reshape(-1, 3).mean(0), expected, atol=1e-3)


def test_scale_scales_areas(tmp_path):
    assert area(load(tmp_path, "xf -s 3\n" + SQUARE + "f a b c d\nxf\n")) == pytest.approx(9.0)


def test_array_makes_copies(tmp_path):
    scene = load(tmp_path, "xf -a 3 -t 2 0 0\n" + SQUARE + "f a b c d\nxf\n")
    tris, *_ = geometry(scene)
    assert scene.primitives["f"] == 3 and area(scene) == pytest.approx(3.0)
    assert sorted(set(np.round(tris[..., 0].min(axis=1)).astype(int))) == [0, 2, 4]


def test_two_dimensional_array(tmp_path):
    # the MGF reference's example: a 3 × 5 grid of spheres
    text = "v vc =\n\tp 0 0 0\nxf -t 1 1 10 -a 3 -t 3 0 0 -a 5 -t 0 3 0\nsph vc .5\nxf\n"
    scene = load(tmp_path, text)
    assert scene.primitives["sph"] == 15
    pts = geometry(scene)[0].reshape(-1, 3)
    assert np.allclose(pts.min(0), [0.5, 0.5, 9.5], atol=0.01) and np.allclose(pts.max(0), [7.5, 13.5, 10.5],
                                                                                 atol=0.01)


def test_repeat_argument(tmp_path):
    text = "xf -i 3 -t 1 0 0\nv p =\n\tp 0 0 0\nsph p 0.01\nxf\n"
    assert np.allclose(geometry(load(tmp_path, text))[0].reshape(-1, 3).mean(0), [3, 0, 0], atol=1e-3)


def test_mirror_keeps_orientation(tmp_path):
    _, normals, _, _ = geometry(load(tmp_path, "xf -mx\n" + SQUARE + "f a b c d\nxf\n"))
    assert np.allclose(normals, [0, 0, 1])
    tris, normals, shading, _ = geometry(load(tmp_path, "xf -mz\nv c =\n\tp 0 0 1\nsph c 0.5\nxf\n"))
    outward = tris.mean(axis=1) - [0, 0, -1]
    assert np.all((normals * outward).sum(1) > 0) and np.all((shading * (tris - [0, 0, -1])).sum(2) > 0)


def test_include_with_transform(tmp_path):
    (tmp_path / "part.mgf").write_text(SQUARE + "f a b c d\n")
    tris, *_ = geometry(load(tmp_path, "i part.mgf -t 0 0 7\n"))
    assert np.allclose(tris[..., 2], 7)


# ---------------------------------------------------------------- materials

def test_neutral_colour_is_grey_with_the_reflectance_as_luminance():
    rgb = xy_to_rgb((1 / 3, 1 / 3), 0.5)
    assert np.allclose(rgb, 0.5)
    red = xy_to_rgb((0.45, 0.33), 0.3)
    assert red[0] > red[1] > 0
    assert 0.265 * red[0] + 0.670 * red[1] + 0.065 * red[2] == pytest.approx(0.3, rel=1e-3)


def test_spectra_and_colour_temperature():
    assert spectrum_xy(np.linspace(380, 780, 41), np.ones(41)) == pytest.approx((1 / 3, 1 / 3), abs=0.003)
    assert blackbody_xy(6500) == pytest.approx((0.3135, 0.3236), abs=0.004)
    assert blackbody_xy(2856) == pytest.approx((0.4476, 0.4074), abs=0.004)  # CIE illuminant A


def material_of(tmp_path, body, geometry_text=SQUARE + "f a b c d\n"):
    scene = load(tmp_path, "m x =\n" + body + geometry_text)
    assert len(scene.materials) == 1
    return scene, scene.materials[0]


def test_diffuse_and_specular(tmp_path):
    _, m = material_of(tmp_path, "\tc\n\t\tcxy 0.4 0.35\n\trd 0.4\n\tc\n\trs 0.05 0.09\n")
    assert m.diffuse[0] > m.diffuse[2]
    assert 0.265 * m.diffuse[0] + 0.67 * m.diffuse[1] + 0.065 * m.diffuse[2] == pytest.approx(0.4, rel=1e-3)
    assert np.allclose(m.specular, 0.05) and m.roughness == pytest.approx(0.3)
    _, plain = material_of(tmp_path, "\tc\n\trd 0.7\n")
    assert np.allclose(plain.specular, 0) and plain.double_sided  # MGF's default: two sides


def test_emission_is_emittance_over_pi_in_radiometric_units(tmp_path):
    scene, m = material_of(tmp_path, "\tc\n\ted 1000\n")
    assert np.allclose(m.emission, 1000 / (math.pi * 179))
    assert not m.double_sided and len(scene.emitters) == 1
    _, both = material_of(tmp_path, "\tc\n\ted 1000\n\tsides 2\n")
    assert both.double_sided
    _, one = material_of(tmp_path, "\tc\n\trd 0.5\n\tsides 1\n")
    assert not one.double_sided


def test_emitters_are_counted_per_object(tmp_path):
    text = "m lamp =\n\ted 500\n" + SQUARE + "o a\nf a b c d\no\no b\nf a b c d\nsph a 1\no\n"
    scene = load(tmp_path, text)
    assert sorted(g.name for g in scene.emitters) == ["a", "b"]


def test_redefined_material_names_keep_both_states(tmp_path):
    text = SQUARE + "m x =\n\trd 0.2\nf a b c d\nm x =\n\trd 0.6\nf a b c d\n"
    scene = load(tmp_path, text)
    assert sorted(float(m.diffuse[0]) for m in scene.materials) == pytest.approx([0.2, 0.6])


def test_material_template_copies(tmp_path):
    text = SQUARE + "m x =\n\trd 0.2\nm y = x\n\trs 0.1 0\nf a b c d\n"
    (m,) = load(tmp_path, text).materials
    assert m.name == "y" and m.diffuse[0] == pytest.approx(0.2) and m.specular[0] == pytest.approx(0.1)


@pytest.mark.parametrize("rs, ts", [(0.0801, 0.8815), (0.0817, 0.9183), (0.04, 0.94), (0.0, 0.9)])
def test_clear_glass_becomes_a_thin_sheet_with_its_reflectance_and_transmittance(tmp_path, rs, ts):
    """The office's window, the soda shop's clear plastic and normal glass, and a pure filter: the sheet's R and T
    at normal incidence, through the USD file and the loader, are the file's rs and ts."""
    from troupe.backend.render.bsdfs import thin_dielectric
    from troupe.backend.scene.usd_loader import load_usd

    with pytest.warns(MGFWarning, match=rf"t\.mgf:\d+: material 'glass' \(rs {rs}, ts {ts}\) is a thin sheet"):
        scene = load(tmp_path, f"m glass =\n\tc\n\trs {rs} 0\n\tc\n\tts {ts} 0\n" + SQUARE + "f a b c d\n")
    assert scene.glass_surfaces == 1 and scene.triangle_count == 2
    out = tmp_path / "t.usda"
    write_usd(scene, out, View((0.5, 0.5, 3), (0, 0, -1), (0, 1, 0), 40, 30))
    data = load_usd(out)
    assert data.thin_walled.all() and data.transmission[0] == 1.0 and data.double_sided.all()
    reflect, transmit = thin_dielectric.reflectance_transmittance(data.transmission_color[0], data.ior[0],
                                                                   np.array([1.0]))
    grey = xy_to_rgb((1 / 3, 1 / 3), 1.0)  # MGF's neutral is Radiance's white: within float32 of 1
    np.testing.assert_allclose(reflect[0], rs * grey, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(transmit[0], ts * grey, rtol=1e-5)


def test_glass_that_reflects_and_transmits_more_than_a_clear_sheet_keeps_its_reflectance(tmp_path):
    with pytest.warns(MGFWarning, match="exceed a clear sheet's"):
        scene = load(tmp_path, "m glass =\n\trs 0.04 0\n\tts 0.99 0\n" + SQUARE + "f a b c d\n")
    ior, tint = scene.materials[0].sheet
    assert tint.tolist() == [1.0, 1.0, 1.0] and 2 * ((ior - 1) / (ior + 1)) ** 2 / (1 + ((ior - 1) / (ior + 1)) ** 2) \
        == pytest.approx(0.04)


def test_a_diffuser_that_transmits_a_little_stays_opaque_with_a_warning(tmp_path):
    with pytest.warns(MGFWarning, match="transmission dropped"):
        scene = load(tmp_path, "m shade =\n\trd 0.5\n\ttd 0.3\n\tts 0.1 0\n" + SQUARE + "f a b c d\n")
    assert scene.triangle_count == 2 and scene.glass_surfaces == 0 and scene.materials[0].sheet is None


# ---------------------------------------------------------------- bad input

def test_unknown_entity_warns_with_its_line(tmp_path):
    with pytest.warns(MGFWarning, match=r"t\.mgf:3: unknown entity 'blob'"):
        scene = load(tmp_path, "# a comment\n\nblob 1 2 3\n" + SQUARE + "f a b c d\n")
    assert scene.triangle_count == 2


def test_malformed_number_is_an_error_with_file_and_line(tmp_path):
    with pytest.raises(MGFError, match=r"t\.mgf:3: malformed number '1\.2\.3'"):
        load(tmp_path, "v a =\n\tp 0 0 0\n\tp 1.2.3 0 0\n")
    with pytest.raises(MGFError, match=r"t\.mgf:1: malformed number 'x'"):
        load(tmp_path, "xf -t x 0 0\n")


def test_undefined_vertex_is_an_error_with_file_and_line(tmp_path):
    with pytest.raises(MGFError, match=r"t\.mgf:10: undefined vertex 'e'"):
        load(tmp_path, SQUARE + "f a b e\n")
    assert issubclass(MGFError, ValueError)


def test_wrong_argument_count_is_an_error(tmp_path):
    with pytest.raises(MGFError, match=r"t\.mgf:2: sph takes"):
        load(tmp_path, "v c =\nsph c\n")


# ---------------------------------------------------------------- views and USD

def test_view_parse_fit_and_frame():
    view = View.parse("rview -vtv -vp 1 2 3 -vd 0 1 0 -vu 0 0 1 -vh 60 -vv 40 -x 10")
    fitted = view.fit(640, 480)
    assert fitted.horizontal == 60
    assert math.tan(math.radians(fitted.vertical) / 2) == pytest.approx(math.tan(math.radians(30)) * 0.75)
    m = view.to_world()
    assert np.allclose(m[:3, 2], [0, -1, 0]) and np.allclose(m[:3, 1], [0, 0, 1]) and np.allclose(m[:3, 3],
                                                                                                  [1, 2, 3])
    with pytest.raises(ValueError, match="perspective"):
        View.parse("-vtl -vp 0 0 0")


def test_usd_round_trip_through_the_loader(tmp_path):
    from troupe.backend.scene.usd_loader import load_usd

    text = "m wall =\n\tc\n\t\tcxy 0.4 0.35\n\trd 0.5\nm lamp =\n\tc\n\ted 800\n" + SQUARE + CENTRE
    text += "m wall\nf a b c d\nm lamp\no bulb\nsph top 0.25\no\n"
    scene = load(tmp_path, text)
    out = tmp_path / "t.usdc"
    view = View((0.5, 0.5, 5), (0, 0, -1), (0, 1, 0), 50, 40)
    write_usd(scene, out, view, meters_per_unit=0.3048, up_axis="Z")
    data = load_usd(out)
    assert len(data.triangles) == scene.triangle_count
    assert data.meters_per_unit == pytest.approx(0.3048) and data.up_axis == "Z"
    assert data.camera.resolution == (640, 480)
    assert data.camera.tan_half_x == pytest.approx(math.tan(math.radians(25)), rel=1e-5)
    assert data.camera.tan_half_y == pytest.approx(math.tan(math.radians(25)) * 0.75, rel=1e-5)
    emissive = data.emission[data.material_ids].max(axis=1) > 0
    assert np.allclose(data.emission[data.material_ids[emissive]], 800 / (math.pi * 179), rtol=1e-5)
    assert not data.double_sided[emissive].any() and data.double_sided[~emissive].all()
    walls = data.base_color[data.material_ids[~emissive]]
    assert np.allclose(walls, scene.materials[0].diffuse, rtol=1e-5)
    assert np.all(np.isfinite(data.triangles)) and np.all(np.isfinite(data.normals))


# ---------------------------------------------------------------- the paper's scenes

@pytest.mark.slow
@pytest.mark.parametrize("name,emitters", [("office", 3), ("soda", 5), ("conference", 24)])
def test_paper_scene_converts(tmp_path, name, emitters):
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes import paper

    out, scene, caught = paper.build(name, out_dir=tmp_path)
    assert len(scene.emitters) == emitters
    assert not any("unknown entity" in w for w in caught)
    data = load_usd(out)
    assert len(data.triangles) == scene.triangle_count > 5000
    assert np.all(np.isfinite(data.triangles)) and np.all(np.isfinite(data.normals))
    assert np.all(np.isfinite(data.emission)) and data.camera.resolution == (640, 480)
    emissive = data.emission[data.material_ids].max(axis=1) > 0
    assert emissive.any()
    if name == "conference":
        assert scene.primitives == {"f": 17479, "sph": 520, "cyl": 761, "cone": 125, "ring": 62}


def test_names_that_usd_cannot_take_are_made_valid(tmp_path):
    text = "m 9-lives.mat =\n\ted 10\n" + SQUARE + "o 1st.lamp\nf a b c d\no\n"
    scene = load(tmp_path, text)
    write_usd(scene, tmp_path / "n.usda", View((0.5, 0.5, 3), (0, 0, -1), (0, 1, 0), 40, 30))
    assert scene.materials[0].name == "n_9_lives_mat" and scene.emitters[0].name == "n_1st_lamp"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["office", "soda", "conference"])
def test_paper_scene_renders_without_nan_or_inf(name):
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings, WorkUnit
    from troupe.scenes.catalog import scene_path

    scene = load_usd(scene_path(name))  # the committed scene, as the benchmarks use it by name
    tracer = PathTracer(scene, RenderSettings(80, 60, 4, 6, 0))
    result = tracer.trace(WorkUnit(0, 0, 0, 0, 80, 60, 0, 4))
    image = result.sums / 4
    assert tracer.nonfinite_paths == 0  # no path produced NaN or Inf (the tracer would have zeroed it)
    assert np.isfinite(image).all() and image.mean() > 0
