"""Sampling › Render as Cycles has it, in bpy 5.0.1 through F12's code path: the Noise Threshold of the panel is
`troupe render --noise-threshold`, a Time Limit ends a render early, and Blender's statistics line shows the samples
done of the total and the time remaining."""
from __future__ import annotations

import re
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import cornell_box  # noqa: E402
from test_blender_render import TROUPE, addon, read_rgb, render_still, troupe_settings  # noqa: E402,F401
from troupe.addon import engine as engine_module  # noqa: E402
from troupe.addon import session, ui  # noqa: E402
from troupe.addon.export import export_depsgraph  # noqa: E402


class Layout:
    """What a panel's draw lays out: each property it shows, with its label."""

    def __init__(self, shown: list):
        self.shown = shown

    def prop(self, data, name, text=None, **_):
        self.shown.append((name, text))

    def column(self, **_):
        return self

    def row(self, **_):
        return self


def drawn(panel, scene) -> list[tuple[str, str | None]]:
    shown: list = []
    panel.draw(SimpleNamespace(layout=Layout(shown)), SimpleNamespace(scene=scene))
    return shown


def test_the_sampling_panel_has_cycles_noise_threshold_min_and_max_samples_time_limit_and_animated_seed():
    scene = cornell_box((8, 8))
    troupe_settings(scene)
    assert drawn(ui.TROUPE_PT_sampling_render, scene) == [
        ("use_adaptive_sampling", ""), ("adaptive_threshold", ""), ("samples", "Samples"), ("time_limit", None)]
    scene.troupe.use_adaptive_sampling = True
    assert drawn(ui.TROUPE_PT_sampling_render, scene) == [
        ("use_adaptive_sampling", ""), ("adaptive_threshold", ""), ("samples", "Max Samples"),
        ("adaptive_min_samples", "Min Samples"), ("time_limit", None)]
    assert drawn(ui.TROUPE_PT_sampling_advanced, scene) == [("sampler", None), ("seed", None),
                                                           ("use_animated_seed", "")]
    assert "depends on time" in scene.troupe.bl_rna.properties["time_limit"].description


def test_the_panels_noise_threshold_is_troupe_render_noise_threshold(tmp_path):
    scene = cornell_box((64, 48))
    troupe_settings(scene, samples=256)
    props = scene.troupe
    props.use_adaptive_sampling, props.adaptive_threshold, props.adaptive_min_samples = True, 0.08, 32
    image = render_still(scene, tmp_path / "blender.exr")
    adaptive = session.session().last_result.adaptive
    assert adaptive is not None and adaptive.samples.min() >= 32 and adaptive.samples.mean() < 256
    usd = tmp_path / "scene.usda"
    stage = export_depsgraph(bpy.context.evaluated_depsgraph_get()).stage  # the stage owns its in-memory layer
    stage.GetRootLayer().Export(str(usd))
    done = subprocess.run([str(TROUPE), "render", str(usd), "-o", str(tmp_path / "troupe.exr"), "--spp", "256",
                           "--resolution", "64x48", "--max-depth", "6", "--seed", "7", "--actors", "1",
                           "--noise-threshold", "0.08", "--min-spp", "32"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert np.array_equal(image, read_rgb(tmp_path / "troupe.exr"))
    props.use_adaptive_sampling = False
    render_still(scene, tmp_path / "uniform.exr")
    assert session.session().last_result.adaptive is None


def test_a_time_limit_stops_the_render_early(tmp_path):
    scene = cornell_box((48, 48))
    troupe_settings(scene, samples=1 << 16)  # minutes of work on two actors
    scene.troupe.time_limit = 2.0
    render_still(scene, tmp_path / "limited.exr")
    result = session.session().last_result
    samples = result.adaptive.samples
    # The limit counts from the first unit's start, as Cycles' leaves out its synchronisation: not the export, not
    # the actors' loading of the scene. The last rounds are cut to the time left, at the rate measured so far, so a
    # machine that slows down mid-round (other work on its cores) runs over by up to a round: far short of the cap.
    assert 0.75 * 2.0 < result.trace_seconds < 2 * 2.0
    # Without a noise threshold the time limit stops every pixel at the same samples.
    assert (samples == samples[0, 0]).all() and 16 < samples[0, 0] < 1 << 16


class _Recorded:
    """The render engine as the session sees it, keeping what it is told of the render's progress."""

    def __init__(self, engine):
        self._engine = engine
        self.stats: list[str] = []
        self.progress: list[float] = []

    def update_stats(self, stats, info):
        self.stats.append(info)
        self._engine.update_stats(stats, info)

    def update_progress(self, value):
        self.progress.append(value)
        self._engine.update_progress(value)

    def __getattr__(self, name):
        return getattr(self._engine, name)


class RecordingEngine(bpy.types.RenderEngine):
    """Troupe, its calls to update_stats and update_progress recorded (RenderEngine's methods cannot be wrapped)."""

    bl_idname = "TROUPE_RECORDING_TEST"
    bl_label = "Troupe (recording test)"
    last = None

    def render(self, depsgraph):
        proxy = RecordingEngine.last = _Recorded(self)
        engine_module._reported(proxy, lambda: session.session().render(proxy, depsgraph))


def test_the_statistics_line_shows_the_samples_done_of_the_total_and_the_time_remaining(tmp_path):
    bpy.utils.register_class(RecordingEngine)
    try:
        scene = cornell_box((64, 64))
        troupe_settings(scene, samples=256)
        scene.render.engine = "TROUPE_RECORDING_TEST"
        bpy.ops.render.render()
    finally:
        bpy.utils.unregister_class(RecordingEngine)
    recorded = RecordingEngine.last
    during = [s for s in recorded.stats[:-1] if "Sample" in s]
    assert during, recorded.stats
    for line in during:
        assert re.fullmatch(r"Troupe \| Sample \d+/256 \| Remaining:\d\d:\d\d\.\d\d \| [\d,]+ rays/s \| 2 actors",
                            line), line
    assert re.fullmatch(r"Troupe \| Sample 256/256 \| 2 actors \| [\d.]+ s", recorded.stats[-1])
    assert recorded.progress == sorted(recorded.progress) and recorded.progress[-1] == 1.0


def test_the_progress_counts_samples_and_the_time_left_within_the_time_limit():
    now = [10.0]
    progress = session.Progress(None, spp=64, pixels=100, actors=3, clock=lambda: now[0])
    assert progress.text() == "Troupe | Sample 0/64 | 3 actors"
    now[0] += 5.0  # the actors load the scene: no part of the rate nor of the time limit
    progress.add(session.TileView(0, 0, None, None, None, paths=800, rays=1600, seconds=0.5))
    now[0] += 1.5
    progress.add(session.TileView(0, 0, None, None, None, paths=800, rays=1600, seconds=0.5))
    assert progress.text() == "Troupe | Sample 16/64 | Remaining:00:06.00 | 1,600 rays/s | 3 actors"
    progress.time_limit = 5.0
    assert "| Remaining:00:03.00 |" in progress.text()
    assert session.timecode(3725.5) == "01:02:05.50" and session.timecode(59.999) == "01:00.00"
