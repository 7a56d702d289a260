"""Catmull–Clark subdivision at load (backend/scene/subdivision.py): a mesh whose subdivisionScheme is catmullClark
renders as its limit surface.

The refinement is checked against Blender's Subdivision modifier (OpenSubdiv, bpy 5.0.1) on cages of quads, of
n-gons and triangles, with a boundary (both of USD's boundary rules), sharp, semi-sharp and fractional creases and
a sharp corner: every refined point lies on Blender's limit surface. The loader refines primvars the same way (a
primvar that holds the points themselves reads back as the refined points), keeps GeomSubsets and uniform
primvars on their faces, and a subdivided cage renders as a finely pre-subdivided copy of it does, which its
cage does not.
"""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade  # noqa: E402
from test_environment_render import render  # noqa: E402
from test_usd_loader import add_mesh, load, new_stage  # noqa: E402
from troupe.backend.scene.subdivision import refine  # noqa: E402
from troupe.backend.scene.usd_loader import SUBDIVISION_LEVEL  # noqa: E402

CUBE_POINTS = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=np.float64)
CUBE_FACES = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [1, 3, 7, 5], [3, 2, 6, 7], [2, 0, 4, 6]]
TOP_LOOP = [(4, 5), (5, 7), (7, 6), (6, 4)]


def pentagonal_prism():
    angles = 2 * np.pi * np.arange(5) / 5
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    points = np.concatenate([np.c_[ring, -np.ones(5)], np.c_[ring, np.ones(5)]])
    faces = [[4, 3, 2, 1, 0], [5, 6, 7, 8, 9]] + [[i, (i + 1) % 5, 5 + (i + 1) % 5, 5 + i] for i in range(5)]
    return points, faces


def tetrahedron_on_a_quad():
    """Triangles around an apex above a quad: valence-3 and valence-5 points, triangles beside a quad."""
    points = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [0, 0, 1.5]], dtype=np.float64)
    return points, [[3, 2, 1, 0], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]


def bumped_grid():
    """3 × 3 quads, the middle point raised: its four outer corners have one face each."""
    points = np.array([[x, y, 1.0 if (x, y) == (1, 1) else 0.0] for y in range(4) for x in range(4)], np.float64)
    faces = [[4 * y + x, 4 * y + x + 1, 4 * y + x + 5, 4 * y + x + 4] for y in range(3) for x in range(3)]
    return points, faces


CAGES = {
    "cube": (CUBE_POINTS, CUBE_FACES, {}),
    "open box, edge and corner": (CUBE_POINTS, CUBE_FACES[:1] + CUBE_FACES[2:], {}),
    "grid, edge and corner": (*bumped_grid(), {}),
    "grid, edge only": (*bumped_grid(), {"boundary_corners": False}),
    "n-gons": (*pentagonal_prism(), {}),
    "triangles": (*tetrahedron_on_a_quad(), {}),
    "sharp crease": (CUBE_POINTS, CUBE_FACES, {"creases": (TOP_LOOP, 1.0)}),
    "semi-sharp crease": (CUBE_POINTS, CUBE_FACES, {"creases": (TOP_LOOP, 0.5)}),
    "fractional crease": (CUBE_POINTS, CUBE_FACES, {"creases": (TOP_LOOP, 0.3)}),
    "sharp corner": (CUBE_POINTS, CUBE_FACES, {"corner": (7, 1.0)}),
}


def blender_sharpness(crease: float) -> float:
    """The OpenSubdiv sharpness of a Blender crease (its converter's square law: 1 is infinitely sharp)."""
    return crease * crease * 10.0


def blender_subdivided(points, faces, levels, boundary_corners=True, creases=None, corner=None):
    """Blender's Subdivision modifier at `levels`, its points on the limit surface, for the same cage: its points
    and its faces' counts and indices."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mesh = bpy.data.meshes.new("cage")
    mesh.from_pydata([tuple(p) for p in points], [], [tuple(f) for f in faces])
    mesh.update()
    if creases:
        pairs, crease = creases
        attribute = mesh.attributes.new("crease_edge", "FLOAT", "EDGE")
        for edge in mesh.edges:
            if tuple(sorted(edge.vertices)) in {tuple(sorted(p)) for p in pairs}:
                attribute.data[edge.index].value = crease
    if corner:
        mesh.attributes.new("crease_vert", "FLOAT", "POINT").data[corner[0]].value = corner[1]
    cage = bpy.data.objects.new("cage", mesh)
    bpy.context.scene.collection.objects.link(cage)
    modifier = cage.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = modifier.render_levels = levels
    modifier.boundary_smooth = "PRESERVE_CORNERS" if boundary_corners else "ALL"
    modifier.use_limit_surface, modifier.quality = True, 6
    evaluated = cage.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    return (np.array([v.co[:] for v in evaluated.vertices], dtype=np.float64),
            [len(f.vertices) for f in evaluated.polygons], [i for f in evaluated.polygons for i in f.vertices])


def troupe_refinement(points, faces, levels, boundary_corners=True, creases=None, corner=None):
    counts = np.array([len(f) for f in faces])
    crease_arg = corner_arg = None
    if creases:
        crease_arg = (np.array(creases[0]), np.full(len(creases[0]), blender_sharpness(creases[1])))
    if corner:
        corner_arg = (np.array([corner[0]]), np.array([blender_sharpness(corner[1])]))
    return refine(counts, np.concatenate(faces), len(points), levels, creases=crease_arg, corners=corner_arg,
                  boundary_corners=boundary_corners)


def nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Each point of `a`'s distance to the nearest point of `b`."""
    return np.sqrt(((a[:, None] - b[None]) ** 2).sum(axis=-1)).min(axis=1)


@pytest.mark.parametrize("cage", CAGES)
def test_every_refined_point_lies_on_blenders_limit_surface(cage):
    points, faces, options = CAGES[cage]
    levels = 3
    theirs = blender_subdivided(points, faces, levels, **options)[0]
    refinement = troupe_refinement(points, faces, levels, **options)
    ours = refinement(points)
    used = np.unique(refinement.indices)
    assert len(used) == len(theirs)
    assert len(refinement.parent_face) == sum(len(f) for f in faces) * 4 ** (levels - 1)
    # Both ways: the same set of points (OpenSubdiv numbers them otherwise). Most agree to float precision; the
    # patches Blender evaluates the limit with approximate it at an irregular boundary point (a grid's corner
    # under "edgeOnly") to 6e-5 of the cage's size of 3.
    assert nearest(ours[used], theirs).max() < 1e-4
    assert nearest(theirs, ours[used]).max() < 1e-4
    if options:  # the control of each rule: the cage refined without it is off Blender's surface
        assert nearest(troupe_refinement(points, faces, levels)(points)[used], theirs).max() > 1e-3
    # The control of the limit: the points one level short of the limit are not on it.
    short = troupe_refinement(points, faces, levels, **options)
    short.steps = short.steps[:-1]
    assert nearest(short(points)[used], theirs).max() > 1e-3


# --- the loader ---------------------------------------------------------------------------------------------------
def subdivided_cube(stage, path="/W/Cube", level=None, **attrs):
    mesh = add_mesh(stage, path, CUBE_POINTS, [4] * 6, np.concatenate(CUBE_FACES).tolist(), **attrs)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.catmullClark)
    if level is not None:
        mesh.GetPrim().CreateAttribute("troupe:subdivisionLevel", Sdf.ValueTypeNames.Int).Set(level)
    return mesh


def reading(stage, path, varname):
    from test_primvar_readers import reading_material

    return reading_material(stage, path, varname=varname)


@pytest.mark.parametrize("interpolation", ["vertex", "faceVarying"])
def test_a_primvar_is_refined_with_the_points(tmp_path, interpolation):
    """A primvar that holds the cage's points (mapped into [0, 1]) reads back, at every refined triangle's corners,
    as those corners' points: vertex primvars with the points, faceVarying ones (indexed as the points are, so one
    UV island) on their own topology by the same rules."""
    from test_textures_render import bind

    stage = new_stage(tmp_path)
    mesh = subdivided_cube(stage)
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("where", Sdf.ValueTypeNames.Color3fArray,
                                                      getattr(UsdGeom.Tokens, interpolation))
    primvar.Set([Gf.Vec3f(*((p + 1) / 2)) for p in CUBE_POINTS])
    if interpolation == "faceVarying":
        primvar.SetIndices(np.concatenate(CUBE_FACES).tolist())
    bind(stage, "/W/Cube", reading(stage, "/W/Looks/Where", "where"))
    scene = load(stage)
    assert len(scene.triangles) == 6 * 4 ** SUBDIVISION_LEVEL * 2
    assert np.abs(scene.corner_values - (scene.triangles + 1) / 2).max() < 1e-6
    # The control: the cage's own corners are not where the refined ones are.
    assert np.abs(scene.triangles).max() < 0.9


def test_faces_keep_their_materials_and_uniform_primvars(tmp_path):
    from test_textures_render import bind
    from test_usd_loader import preview_material

    stage = new_stage(tmp_path)
    mesh = subdivided_cube(stage, level=2)
    normals = np.array([np.cross(CUBE_POINTS[f[1]] - CUBE_POINTS[f[0]], CUBE_POINTS[f[2]] - CUBE_POINTS[f[0]])
                        for f in CUBE_FACES]) / 4
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("facing", Sdf.ValueTypeNames.Color3fArray,
                                                      UsdGeom.Tokens.uniform)
    primvar.Set([Gf.Vec3f(*((n + 1) / 2)) for n in normals])
    bind(stage, "/W/Cube", reading(stage, "/W/Looks/Facing", "facing"))
    top = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).CreateMaterialBindSubset("top", [1])
    bind(stage, str(top.GetPath()), preview_material(stage, "/W/Looks/Top", diffuseColor=(0.1, 0.9, 0.1)))
    scene = load(stage)
    facing = scene.corner_values[:, 0] * 2 - 1  # the face's outward axis, on the triangles of the five others
    centres = scene.triangles.mean(axis=1)
    on_top = scene.material_ids == scene.material_names.index("/W/Looks/Top")
    assert on_top.sum() == 4 ** 2 * 2 and (centres[on_top, 2] > 0.5).all()
    others = ~on_top
    assert (np.einsum("ij,ij->i", facing[others], centres[others]) > 0.3).all()
    assert len(np.unique(facing[others].round(3), axis=0)) == 5


def test_the_subdivision_level_is_the_meshes_own_and_bounded(tmp_path):
    stage = new_stage(tmp_path)
    subdivided_cube(stage, "/W/Coarse", level=1)
    subdivided_cube(stage, "/W/Cage", level=0)
    plain = add_mesh(stage, "/W/Plain", CUBE_POINTS, [4] * 6, np.concatenate(CUBE_FACES).tolist())
    plain.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    scene = load(stage)
    assert len(scene.triangles) == 6 * 4 * 2 + 6 * 2 + 6 * 2
    assert not [w for w in scene.warnings if "subdivi" in w.lower()], scene.warnings


# --- rendered -----------------------------------------------------------------------------------------------------
def blob_scene(tmp_path, name, shape):
    """A cube cage (with a sharp crease round its top) on a floor, under a sphere light and a dim sky, seen from
    above and in front; `shape` adds the cube as it is to be compared."""
    stage = new_stage(tmp_path, name)
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, -5.5, 3.0))
    camera.AddRotateXOp().Set(62.0)
    camera.CreateHorizontalApertureAttr(24.0)
    camera.CreateVerticalApertureAttr(18.0)
    camera.CreateFocalLengthAttr(35.0)
    add_mesh(stage, "/W/Floor", [(-4, -4, -1), (4, -4, -1), (4, 4, -1), (-4, 4, -1)], [4], [0, 1, 2, 3])
    light = UsdLux.SphereLight.Define(stage, "/W/Lamp")
    light.AddTranslateOp().Set(Gf.Vec3d(2.0, -1.5, 3.5))
    light.CreateRadiusAttr(0.4)
    light.CreateIntensityAttr(60.0)
    UsdLux.DomeLight.Define(stage, "/W/Sky").CreateIntensityAttr(0.15)
    shape(stage)
    return load(stage)


def crease_attrs(mesh):
    mesh.CreateCreaseIndicesAttr([i for pair in TOP_LOOP for i in pair])
    mesh.CreateCreaseLengthsAttr([2] * len(TOP_LOOP))
    mesh.CreateCreaseSharpnessesAttr([10.0] * len(TOP_LOOP))


def test_a_subdivided_cage_renders_as_a_finely_subdivided_copy(tmp_path):
    from test_blender_textures import worst_region

    def subdivided(stage):
        crease_attrs(subdivided_cube(stage))

    def once(stage):
        crease_attrs(subdivided_cube(stage, level=1))

    def cage(stage):
        add_mesh(stage, "/W/Cube", CUBE_POINTS, [4] * 6, np.concatenate(CUBE_FACES).tolist())

    def fine(stage):  # Blender's level 6, its points on the limit surface: 24 576 quads with flat normals
        points, counts, indices = blender_subdivided(CUBE_POINTS, CUBE_FACES, 6, creases=(TOP_LOOP, 1.0))
        add_mesh(stage, "/W/Cube", points, counts, indices).CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)

    images = {name: render(blob_scene(tmp_path, f"{name}.usda", shape), 64, 48, spp=64, max_depth=3)
              for name, shape in (("subdivided", subdivided), ("once", once), ("cage", cage), ("fine", fine))}
    assert np.isfinite(images["subdivided"]).all()
    # Measured: the default level 0.6 % from the fine copy in the worst region; refined once 13 %, the cage 52 %.
    assert worst_region(images["subdivided"], images["fine"]) < 0.02
    assert worst_region(images["once"], images["fine"]) > 0.04
    assert worst_region(images["cage"], images["fine"]) > 0.04
