"""Ray visibility (`troupe:visibility:<kind>` on a prim, Blender's Object > Visibility > Ray Visibility) through the
loader and the compiled tracer: a kind of ray that does not see a triangle or a light passes through it, every
other kind sees it as before.

The scene: a camera at +Z looking down at a white floor (z = 0), a red card between them (z = 0.5) and a
sphere light (z = 2) towards a corner of the camera's view. Random numbers are a function of the
pixel, the sample and the dimension only, so where a change cannot alter a path the images are bitwise equal.
"""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux

from test_environment_render import render
from test_textures_render import add_plane, bind
from test_usd_loader import load, new_stage, preview_material
from troupe.backend.scene.scene_data import SEEN_BY_ALL, SEEN_BY_CAMERA, SEEN_BY_DIFFUSE, SEEN_BY_SHADOW

SIZE = 32
CARD = (slice(13, 19), slice(13, 19))  # pixels that see the card (its centre), the light just beyond it
LIGHT = (slice(3, 6), slice(3, 6))  # pixels that see the sphere light, towards one corner


def scene_stage(tmp_path, name, card=True, hidden=(), light_hidden=(), standing=False):
    """`standing`: the card stood up as a wall at y = 0.8, its face towards the light."""
    stage = new_stage(tmp_path, f"{name}.usda")
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, 6))
    camera.CreateHorizontalApertureAttr(20.0)
    camera.CreateVerticalApertureAttr(20.0)
    camera.CreateFocalLengthAttr(25.0)
    add_plane(stage, "/W/Floor", 0.0, size=3.0)
    bind(stage, "/W/Floor", preview_material(stage, "/W/Looks/White", diffuseColor=(0.8, 0.8, 0.8), roughness=1.0,
                                             specularColor=(0.0, 0.0, 0.0), useSpecularWorkflow=1))
    if card:
        wall = add_plane(stage, "/W/Card", 0.0 if standing else 0.5, size=0.5)
        if standing:
            wall.AddTranslateOp().Set(Gf.Vec3d(0, 0.8, 0.5))
            wall.AddRotateXOp().Set(90.0)
        bind(stage, "/W/Card", preview_material(stage, "/W/Looks/Red", diffuseColor=(0.8, 0.1, 0.1), roughness=1.0,
                                                specularColor=(0.0, 0.0, 0.0), useSpecularWorkflow=1))
        for kind in hidden:
            hide(stage, "/W/Card", kind)
    light = UsdLux.SphereLight.Define(stage, "/W/Lamp")  # seen from every side: by the camera and the floor
    light.CreateIntensityAttr(40.0)
    light.CreateRadiusAttr(0.3)
    light.AddTranslateOp().Set(Gf.Vec3d(-1.2, 1.2, 2.0))
    for kind in light_hidden:
        hide(stage, "/W/Lamp", kind)
    return stage


def hide(stage, path, kind):
    stage.GetPrimAtPath(path).CreateAttribute(f"troupe:visibility:{kind}", Sdf.ValueTypeNames.Bool).Set(False)


def image(stage, max_depth=2, spp=32):
    return render(load(stage), width=SIZE, height=SIZE, spp=spp, max_depth=max_depth)


def test_the_loader_reads_the_bits_and_an_ancestor_hides_its_subtree(tmp_path):
    stage = scene_stage(tmp_path, "bits", hidden=("camera", "shadow"), light_hidden=("camera",))
    hide(stage, "/W", "diffuse")  # the whole world, the floor included
    scene = load(stage)
    card = scene.material_ids == scene.material_names.index("/W/Looks/Red")
    assert set(scene.ray_visibility[card]) == {SEEN_BY_ALL & ~(SEEN_BY_CAMERA | SEEN_BY_SHADOW | SEEN_BY_DIFFUSE)}
    assert set(scene.ray_visibility[~card]) == {SEEN_BY_ALL & ~SEEN_BY_DIFFUSE}
    assert list(scene.light_visibility) == [SEEN_BY_ALL & ~SEEN_BY_CAMERA]  # only camera is applied to a light
    assert any("/W/Lamp: a light hidden from diffuse rays is not supported" in w for w in scene.warnings)
    plain = load(scene_stage(tmp_path, "plain"))
    assert plain.ray_visibility is None and plain.light_visibility is None


def test_an_object_hidden_from_the_camera_is_not_seen_but_still_casts_its_shadow(tmp_path):
    seen = image(scene_stage(tmp_path, "seen"))
    hidden = image(scene_stage(tmp_path, "hidden", hidden=("camera",)))
    removed = image(scene_stage(tmp_path, "removed", card=False))
    # Direct light only: the white floor is exactly grey, so any pixel with more red than green sees the card.
    red = seen[..., 0] != seen[..., 1]
    assert red[CARD].all() and (seen[CARD][..., 0] > 3 * seen[CARD][..., 1]).all()
    assert (hidden[..., 0] == hidden[..., 1]).all()  # the card is seen nowhere: the floor instead
    # Every other pixel sees the floor as before, lit past the card, in its shadow and with its reflected light.
    assert np.array_equal(hidden[~red], seen[~red])
    # The card's shadow, which a removed card does not cast: floor there in umbra, under half as bright.
    assert (hidden.mean(axis=2) < 0.5 * removed.mean(axis=2)).sum() >= 9


def test_an_object_hidden_from_shadow_rays_is_seen_but_casts_no_shadow(tmp_path):
    seen = image(scene_stage(tmp_path, "seen"))
    unshadowed = image(scene_stage(tmp_path, "unshadowed", hidden=("shadow",)))
    removed = image(scene_stage(tmp_path, "removed", card=False))
    floor = seen[..., 0] == seen[..., 1]  # direct light only: the pixels that do not see the red card
    assert np.array_equal(unshadowed[CARD], seen[CARD])  # the card itself, as before
    umbra = (seen.mean(axis=2) < 0.5 * removed.mean(axis=2)) & floor
    assert umbra.sum() >= 9  # with shadows, the card darkens floor beside it
    # Hidden from shadow rays, it darkens it no more: the light samples pass it (only the few light paths that
    # BSDF sampling finds, which a diffuse ray's sight of the card still blocks, are missing there).
    assert (unshadowed[umbra].mean(axis=1) > 0.8 * removed[umbra].mean(axis=1)).all()


def test_an_object_hidden_from_diffuse_rays_reflects_no_light_onto_the_floor(tmp_path):
    # The red wall hidden from the camera, so that every pixel sees the white floor under a white light: grey,
    # but for the light the wall sends it after one diffuse bounce, which tints it red. Hidden from diffuse rays
    # too, the wall sends none (its shadow, cast by shadow rays, is still there) and the floor is exactly grey.
    tinted = image(scene_stage(tmp_path, "tinted", hidden=("camera",), standing=True), max_depth=3, spp=128)
    grey = image(scene_stage(tmp_path, "grey", hidden=("camera", "diffuse"), standing=True), max_depth=3, spp=128)
    assert (tinted[..., 0] - tinted[..., 1]).max() > 0.01
    assert np.array_equal(grey[..., 0], grey[..., 1])


def test_a_light_hidden_from_the_camera_is_not_seen_and_lights_the_floor_exactly_as_before(tmp_path):
    seen = image(scene_stage(tmp_path, "seen"))
    hidden = image(scene_stage(tmp_path, "hidden", light_hidden=("camera",)))
    assert seen[LIGHT].min() > 10.0  # the light's face, seen by the camera
    assert hidden.max() < 2.0  # seen nowhere: the lit floor behind it instead
    # Only the pixels that see the light differ: everything it lights is bitwise the same.
    differs = (seen != hidden).any(axis=2)
    assert differs[LIGHT].all() and differs[8:].sum() == 0 and differs[:, 8:].sum() == 0


def test_a_world_hidden_from_the_camera_is_black_behind_everything_and_still_lights_the_floor(tmp_path):
    images = {}
    for name, hidden in (("seen", ()), ("hidden", ("camera",))):
        stage = scene_stage(tmp_path, name, card=False)
        UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam")).AddRotateXOp().Set(70.0)  # the horizon in view
        sky = UsdLux.DomeLight.Define(stage, "/W/Sky")
        sky.CreateColorAttr(Gf.Vec3f(0.2, 0.3, 0.5))
        for kind in hidden:
            hide(stage, "/W/Sky", kind)
        images[name] = image(stage)
    seen, hidden = images["seen"], images["hidden"]
    sky = np.isclose(seen, [0.2, 0.3, 0.5], rtol=1e-6, atol=0.0).all(axis=2)  # the pixels that see only the sky
    assert sky.sum() >= 32 and (hidden[sky] == 0.0).all()
    assert np.array_equal(hidden[~sky & (hidden.max(axis=2) > 0)], seen[~sky & (hidden.max(axis=2) > 0)])
