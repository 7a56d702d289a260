"""Troupe's settings, stored in the .blend file: one PropertyGroup per Blender data type that has any."""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

enum_samplers = (
    ("SOBOL", "Sobol", "Scrambled Sobol points, stratified across each pixel's samples: less noise per sample"),
    ("INDEPENDENT", "Independent", "Independent random numbers: the error falls exactly as 1 / samples"),
)

enum_backends = (
    ("LOCAL", "This Computer", "Rendering actors run as processes on this computer"),
    ("REMOTE", "Remote", "Rendering actors run on the hosts of a cluster, reached at the backend address"),
)


def _update_render_passes(settings, context):
    # The compositor's Render Layers node shows a pass's socket only once the engine has registered it again.
    context.view_layer.update_render_passes()


class TroupeRenderSettings(bpy.types.PropertyGroup):
    samples: IntProperty(
        name="Samples",
        description="Number of samples per pixel; with a noise threshold, the most that any pixel gets",
        min=1, max=1 << 24, default=64,
    )
    use_adaptive_sampling: BoolProperty(
        name="Noise Threshold",
        description="Sample adaptively: after Min Samples, only the tiles whose estimated noise is still high get "
                    "more samples, until the image reaches the noise threshold (as troupe render "
                    "--noise-threshold)",
        default=False,
    )
    adaptive_threshold: FloatProperty(
        name="Noise Threshold",
        description="The estimated relative RMS error of the whole image at which sampling stops (0.03: a "
                    "relative MSE of about 1e-3); lower values take more samples. 0 stops no tile early",
        min=0.0, max=1.0, soft_min=0.001, default=0.03, precision=4, step=0.1,
    )
    adaptive_min_samples: IntProperty(
        name="Min Samples",
        description="Samples every tile gets before the noise threshold is checked (rounded up to 16)",
        min=1, max=1 << 24, default=16,
    )
    time_limit: FloatProperty(
        name="Time Limit",
        description="Stop sampling after this long, counted from when the actors begin to trace (0: no limit). "
                    "The image then depends on time (how fast the computer renders), not only on the scene and "
                    "the settings; every pixel still gets its first round of samples",
        min=0.0, default=0.0, step=100, unit="TIME_ABSOLUTE",
    )
    use_denoising: BoolProperty(
        name="Denoise",
        description="Denoise the final render (F12, blender -b) with Open Image Denoise on its albedo and normal, "
                    "as Cycles' Denoise: Combined is the denoised image, the Noisy Image pass the image as rendered",
        default=False, update=_update_render_passes,
    )
    preview_samples: IntProperty(
        name="Viewport Samples",
        description="Number of samples per pixel in the 3D viewport's Rendered shading",
        min=1, max=1 << 24, default=32,
    )
    use_preview_adaptive_sampling: BoolProperty(
        name="Noise Threshold",
        description="In the viewport, stop giving a tile more passes once its estimated relative noise is below "
                    "the threshold, after Min Samples",
        default=False,
    )
    preview_adaptive_threshold: FloatProperty(
        name="Noise Threshold",
        description="The estimated relative RMS error of a tile at which the viewport stops sampling it",
        min=0.0, max=1.0, soft_min=0.001, default=0.1, precision=4, step=0.1,
    )
    preview_adaptive_min_samples: IntProperty(
        name="Min Samples",
        description="Samples every pixel of the viewport gets before the noise threshold is checked",
        min=1, max=1 << 24, default=4,
    )
    preview_time_limit: FloatProperty(
        name="Time Limit",
        description="Stop the viewport's passes after this long at full resolution (0: no limit). The image then "
                    "depends on time, not only on the scene and the settings",
        min=0.0, default=0.0, step=100, unit="TIME_ABSOLUTE",
    )
    use_preview_denoising: BoolProperty(
        name="Denoise",
        description="Denoise the viewport with Open Image Denoise on its albedo and normal at the end of each pass "
                    "at full resolution",
        default=False,
    )
    preview_start_resolution: IntProperty(
        name="Start Pixels",
        description="Resolution (of the viewport's larger side) at which the viewport starts rendering after a "
                    "change, before the full resolution: 0 starts at full resolution",
        min=0, max=1 << 14, default=64, subtype="PIXEL",
    )
    max_bounces: IntProperty(
        name="Max Bounces",
        description="Total maximum number of bounces, as in Cycles: 0 renders direct lighting only",
        min=0, max=1024, default=4,
    )
    # Cycles' bounce limits by type and clamps, with its names and defaults (Cycles' Total is 12, Troupe's 4).
    diffuse_bounces: IntProperty(
        name="Diffuse", description="Maximum number of diffuse reflection bounces, bounded by the total maximum",
        min=0, max=1024, default=4,
    )
    glossy_bounces: IntProperty(
        name="Glossy", description="Maximum number of glossy reflection bounces, bounded by the total maximum",
        min=0, max=1024, default=4,
    )
    transmission_bounces: IntProperty(
        name="Transmission",
        description="Maximum number of transmission (refraction) bounces, bounded by the total maximum",
        min=0, max=1024, default=12,
    )
    transparent_max_bounces: IntProperty(
        name="Transparent",
        description="Maximum number of transparent bounces: thin glass sheets crossed and the cut-away parts of "
                    "cut-outs passed, which the total maximum does not count",
        min=0, max=1024, default=8,
    )
    sample_clamp_direct: FloatProperty(
        name="Direct Light",
        description="If non-zero, the maximum value of a direct light sample (the mean of its channels, as "
                    "Cycles): less noise from bright lights seen by the first surface, at the cost of accuracy",
        min=0.0, max=1e8, default=0.0,
    )
    sample_clamp_indirect: FloatProperty(
        name="Indirect Light",
        description="If non-zero, the maximum value of an indirect light sample (the mean of its channels, as "
                    "Cycles): fewer fireflies, at the cost of accuracy. Cycles' default is 10; Troupe's is off, so "
                    "that images stay unbiased unless asked",
        min=0.0, max=1e8, default=0.0,
    )
    seed: IntProperty(
        name="Seed",
        description="Seed of the random numbers: the image is a pure function of seed, pixel and sample (and, "
                    "with an animated seed, frame)",
        min=0, max=(1 << 31) - 1, default=0,
    )
    use_animated_seed: BoolProperty(
        name="Use Animated Seed",
        description="Use a different noise pattern for each frame (as Cycles' animated seed): off, every frame "
                    "has the same one",
        default=False,
    )
    sampler: EnumProperty(
        name="Pattern",
        description="How the random numbers of the paths are drawn",
        items=enum_samplers, default="SOBOL",
    )
    actors: IntProperty(
        name="Actors",
        description="Number of rendering actors; 0 uses one per CPU core (of this computer, or of the cluster)",
        min=0, max=1024, default=0,
    )
    backend: EnumProperty(
        name="Backend",
        description="Where the rendering actors run",
        items=enum_backends, default="LOCAL",
    )
    backend_address: StringProperty(
        name="Address",
        description="The Ray cluster to render on: ray://HOST:PORT (its client server) or HOST:PORT (its head)",
        default="ray://127.0.0.1:10001",
    )
    use_load_balancing: BoolProperty(
        name="Load Balancing",
        description="Actors that run out of work steal it from their neighbours (off: each keeps its first share)",
        default=True,
    )

    @classmethod
    def register(cls):
        bpy.types.Scene.troupe = PointerProperty(name="Troupe Render Settings", type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.troupe


class TroupeViewLayerSettings(bpy.types.PropertyGroup):
    denoising_store_passes: BoolProperty(
        name="Denoising Data",
        description="Store the Denoising Albedo and Denoising Normal passes, as Cycles does, so that the "
                    "compositor's Denoise node can use them",
        default=False, update=_update_render_passes,
    )

    @classmethod
    def register(cls):
        bpy.types.ViewLayer.troupe = PointerProperty(name="Troupe View Layer Settings", type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.ViewLayer.troupe


classes = (TroupeRenderSettings, TroupeViewLayerSettings)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
