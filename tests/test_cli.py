"""`troupe render` end to end, and its handling of bad input."""
from __future__ import annotations

import numpy as np

from troupe.backend.cli import main
from troupe.backend.frame.image_io import read_exr


def test_render_writes_an_exr_with_metadata_and_a_png(tmp_path, capsys):
    exr, png = tmp_path / "out.exr", tmp_path / "out.png"
    code = main(["render", "cornell", "-o", str(exr), "--png", str(png), "--spp", "4", "--resolution", "40x24",
                 "--actors", "2", "--seed", "5", "--max-depth", "3", "--stats", "--tile", "16"])
    assert code == 0
    image, meta = read_exr(exr)
    assert image.shape == (24, 40, 3) and np.isfinite(image).all() and image.mean() > 0
    assert meta["samples"] == 4 and meta["actors"] == 2 and meta["seed"] == 5 and meta["maxDepth"] == 3
    assert meta["renderSeconds"] > 0 and meta["troupeVersion"] and meta["loadBalancing"] == "steal"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "actor-0" in out and "actor-1" in out and "runtime overhead" in out


def test_sampler_flag_picks_the_sampler_and_is_recorded(tmp_path):
    images = {}
    for sampler in ("sobol", "independent"):
        exr = tmp_path / f"{sampler}.exr"
        assert main(["render", "cornell", "-o", str(exr), "--spp", "8", "--resolution", "32x32", "--actors", "1",
                     "--sampler", sampler]) == 0
        images[sampler], meta = read_exr(exr)
        assert meta["sampler"] == sampler
    assert not np.array_equal(images["sobol"], images["independent"])
    np.testing.assert_allclose(images["sobol"].mean(), images["independent"].mean(), rtol=0.1)


def test_a_missing_scene_is_one_line_and_exit_code_2(tmp_path, capsys):
    assert main(["render", str(tmp_path / "nope.usda"), "-o", str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nope.usda" in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x.exr").exists()


def test_an_invalid_scene_is_one_line_and_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Xform \"World\" {\n")
    assert main(["render", str(bad), "-o", str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err.strip()
    assert "bad.usda" in err and "\n" not in err and "Traceback" not in err


def test_bad_arguments_exit_with_2(tmp_path, capsys):
    for argv in (["render", "cornell", "-o", "x.exr", "--resolution", "big"],
                 ["render", "cornell", "-o", "x.exr", "--sampler", "halton"],
                 ["render", "cornell", "-o", "x.exr", "--actors", "0"]):
        try:
            main(argv)
        except SystemExit as stop:
            assert stop.code == 2
        else:
            raise AssertionError(f"{argv} was accepted")
    assert "resolution must be WIDTHxHEIGHT" in capsys.readouterr().err


def test_passes_adds_albedo_and_normal_layers_and_leaves_the_image_as_it_was(tmp_path):
    import OpenEXR

    common = ["--spp", "2", "--resolution", "24x16", "--actors", "1", "--max-depth", "3"]
    assert main(["render", "cornell", "-o", str(tmp_path / "plain.exr"), *common]) == 0
    assert main(["render", "cornell", "-o", str(tmp_path / "passes.exr"), "--passes", *common]) == 0
    with OpenEXR.File(str(tmp_path / "passes.exr"), separate_channels=True) as exr:
        channels = {name: np.array(c.pixels) for name, c in exr.channels().items()}
    assert {"albedo.R", "albedo.G", "albedo.B", "normal.X", "normal.Y", "normal.Z"} <= set(channels)
    albedo = np.stack([channels[f"albedo.{c}"] for c in "RGB"], axis=-1)
    normal = np.stack([channels[f"normal.{c}"] for c in "XYZ"], axis=-1)
    assert albedo.shape == (16, 24, 3) and 0 <= albedo.min() and albedo.max() <= 1 and albedo.mean() > 0.1
    assert (np.linalg.norm(normal, axis=-1) <= 1 + 1e-6).all() and np.abs(normal).sum(axis=-1).mean() > 0.5
    assert np.array_equal(read_exr(tmp_path / "passes.exr")[0], read_exr(tmp_path / "plain.exr")[0])


def test_output_folders_are_made_and_unwritable_places_are_refused(tmp_path):
    from troupe.backend.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["render", "rect_plane", "-o", str(blocker / "out.exr"), "--spp", "1", "--actors", "1"]) == 2
    out = tmp_path / "new" / "deeper" / "out.exr"
    assert main(["render", "rect_plane", "-o", str(out), "--spp", "1", "--actors", "1",
                 "--resolution", "16x16"]) == 0
    assert out.is_file()


def test_a_region_traces_only_its_pixels_bitwise_the_whole_frames_there_and_crop_cuts_it_out(tmp_path):
    args = ["--spp", "8", "--resolution", "48x40", "--actors", "2", "--tile", "16"]
    assert main(["render", "cornell", "-o", str(tmp_path / "whole.exr"), *args]) == 0
    assert main(["render", "cornell", "-o", str(tmp_path / "region.exr"), *args, "--region", "5,9,37,30"]) == 0
    assert main(["render", "cornell", "-o", str(tmp_path / "crop.exr"), *args, "--region", "5,9,37,30",
                 "--crop"]) == 0
    whole, _ = read_exr(tmp_path / "whole.exr")
    region, meta = read_exr(tmp_path / "region.exr")
    crop, _ = read_exr(tmp_path / "crop.exr")
    assert meta["region"] == "5,9,37,30" and region.shape == whole.shape and crop.shape == (21, 32, 3)
    assert np.array_equal(region[9:30, 5:37], whole[9:30, 5:37]) and np.array_equal(crop, whole[9:30, 5:37])
    outside = np.ones(whole.shape[:2], bool)
    outside[9:30, 5:37] = False
    assert not region[outside].any() and whole[outside].mean() > 0.01


def test_rasterizer_owners_take_in_the_tiles_and_the_image_keeps_its_bits(tmp_path, capsys):
    args = ["--spp", "8", "--resolution", "48x40", "--actors", "2", "--tile", "8"]
    assert main(["render", "cornell", "-o", str(tmp_path / "master.exr"), *args]) == 0
    assert main(["render", "cornell", "-o", str(tmp_path / "owners.exr"), *args, "--owners", "2", "--stats"]) == 0
    by_master, _ = read_exr(tmp_path / "master.exr")
    by_owners, meta = read_exr(tmp_path / "owners.exr")
    assert meta["owners"] == 2 and by_master.mean() > 0 and np.array_equal(by_owners, by_master)
    capsys.readouterr()
    assert main(["render", "cornell", "-o", str(tmp_path / "x.exr"), *args, "--owners", "2",
                 "--noise-threshold", "0.01"]) == 2
    assert "--owners needs uniform sampling" in capsys.readouterr().err


def test_a_region_outside_the_frame_or_a_crop_without_one_is_refused(tmp_path, capsys):
    out = str(tmp_path / "x.exr")
    assert main(["render", "cornell", "-o", out, "--resolution", "32x32", "--region", "0,0,40,8"]) == 2
    assert "outside the 32×32 frame" in capsys.readouterr().err
    assert main(["render", "cornell", "-o", out, "--resolution", "32x32", "--crop"]) == 2
    assert "--crop needs a --region" in capsys.readouterr().err


def test_a_time_limit_stops_sampling_after_the_first_round(tmp_path):
    exr = tmp_path / "limited.exr"
    assert main(["render", "cornell", "-o", str(exr), "--spp", "4096", "--resolution", "32x32", "--actors", "2",
                 "--time-limit", "0.2"]) == 0
    image, meta = read_exr(exr)
    assert meta["timeLimit"] == np.float32(0.2) and 16 <= meta["meanSamples"] < 4096  # every pixel has its first round
    assert np.isfinite(image).all() and image.mean() > 0.01


def _missing_texture_scene(tmp_path, flag=None):
    """A plane whose diffuseColor reads a file that does not exist, under a white sky; `flag`, if given, is the
    stage's own troupe:missingTextures."""
    from pxr import Sdf
    from test_environment_render import dome
    from test_textures_render import bind, plane_stage, textured

    stage = plane_stage(tmp_path, f"missing_{flag}.usda")
    bind(stage, "/W/Plane", textured(stage, "/W/Lost", {"diffuseColor": dict(file=tmp_path / "gone.png")},
                                     roughness=1.0, useSpecularWorkflow=1, specularColor=(0.0, 0.0, 0.0)))
    dome(stage)
    if flag is not None:
        stage.SetDefaultPrim(stage.GetPrimAtPath("/W"))
        stage.GetPrimAtPath("/W").CreateAttribute("troupe:missingTextures", Sdf.ValueTypeNames.Token).Set(flag)
    stage.GetRootLayer().Save()
    return stage.GetRootLayer().realPath


def test_a_missing_texture_fails_naming_the_file_and_prim_unless_missing_textures_is_magenta(tmp_path, capsys,
                                                                                              caplog):
    scene, exr = _missing_texture_scene(tmp_path), tmp_path / "out.exr"
    render = ["render", scene, "-o", str(exr), "--spp", "16", "--resolution", "16x16", "--actors", "1"]
    assert main(render) == 2 and main([*render, "--missing-textures", "error"]) == 2
    err = capsys.readouterr().err.strip()
    assert "gone.png" in err and "/W/Lost" in err and "does not exist" in err and "Traceback" not in err
    assert not exr.exists()
    assert main([*render, "--missing-textures", "magenta"]) == 0
    warned = [r.getMessage() for r in caplog.records if "gone.png" in r.getMessage()]
    assert len(warned) == 1 and "/W/Lost" in warned[0] and "magenta" in warned[0]
    image, _ = read_exr(exr)
    # A white Lambertian plane under a sky of radiance 1 shows its albedo: here Cycles' magenta (1, 0, 1).
    np.testing.assert_allclose(image.mean(axis=(0, 1)), [1.0, 0.0, 1.0], atol=0.03)


def test_a_stage_that_asks_for_magenta_renders_it_and_error_overrides_it(tmp_path, capsys):
    scene, exr = _missing_texture_scene(tmp_path, flag="magenta"), tmp_path / "out.exr"
    render = ["render", scene, "-o", str(exr), "--spp", "4", "--resolution", "8x8", "--actors", "1"]
    assert main(render) == 0
    assert read_exr(exr)[0].mean(axis=(0, 1))[1] < 0.01  # no green: magenta
    assert main([*render, "--missing-textures", "error"]) == 2
    assert "gone.png" in capsys.readouterr().err
