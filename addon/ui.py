"""Troupe's panels in the Render Properties, shown only while Troupe is the render engine.

Materials, lights, the world, the camera and the output settings keep Blender's own panels: Troupe reads the same
data Cycles does, so `register` adds Troupe to the engines of the built-in panels that draw it.
"""
from __future__ import annotations

import bpy

ENGINE = "TROUPE"

# Built-in panels (by module) whose settings Troupe reads; EEVEE's material, light and world panels draw the
# standard shader nodes and light settings that the export understands.
_BORROWED_MODULES = (
    "properties_data_camera", "properties_data_light", "properties_material", "properties_world",
    "properties_output", "properties_render", "properties_view_layer", "properties_data_mesh",
    "properties_object",
)
# Panels of other engines' settings that Troupe ignores (or passes it does not write).
_NOT_BORROWED_PREFIXES = (
    "RENDER_PT_eevee", "RENDER_PT_workbench", "RENDER_PT_simplify", "RENDER_PT_hydra", "RENDER_PT_gpencil",
    "RENDER_PT_grease_pencil", "RENDER_PT_freestyle", "RENDER_PT_motion_blur", "RENDER_PT_film", "RENDER_PT_bake",
    "RENDER_PT_opengl", "RENDER_PT_lineart", "RENDER_PT_light_probes", "VIEWLAYER_PT_eevee", "VIEWLAYER_PT_workbench",
    "VIEWLAYER_PT_layer_passes", "DATA_PT_EEVEE_shadow", "DATA_PT_EEVEE_light_influence", "DATA_PT_EEVEE_light_shadow",
    "DATA_PT_EEVEE_light_distance", "DATA_PT_light_probe", "DATA_PT_falloff_curve", "EEVEE_WORLD_PT_volume",
    "EEVEE_WORLD_PT_settings", "EEVEE_WORLD_PT_lightprobe", "EEVEE_WORLD_PT_sun", "EEVEE_WORLD_PT_mist",
    "EEVEE_MATERIAL_PT_settings", "EEVEE_MATERIAL_PT_volume", "EEVEE_MATERIAL_PT_viewport",
    "EEVEE_MATERIAL_PT_thickness", "EEVEE_MATERIAL_PT_displacement", "EEVEE_NEXT_MATERIAL_PT_settings",
    "OBJECT_PT_shadow_terminator",
)
_OTHER_ENGINES = {"BLENDER_EEVEE", "BLENDER_EEVEE_NEXT", "BLENDER_RENDER", "CYCLES"}


def split(layout):
    """`layout` with labels beside their fields and no animation dots, as Cycles' panels draw."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


def draw_sampling(layout, settings, prefix: str) -> None:
    """Cycles' Noise Threshold, Max (or plain) Samples, Min Samples and Time Limit rows, of the render's settings
    (`prefix` "") or the viewport's ("preview_")."""
    use = f"use_{prefix}adaptive_sampling"
    row = layout.column(align=True, heading="Noise Threshold").row(align=True)
    row.prop(settings, use, text="")
    threshold = row.row()
    threshold.active = getattr(settings, use)
    threshold.prop(settings, f"{prefix}adaptive_threshold", text="")
    column = layout.column(align=True)
    if getattr(settings, use):
        column.prop(settings, f"{prefix}samples", text="Max Samples")
        column.prop(settings, f"{prefix}adaptive_min_samples", text="Min Samples")
    else:
        column.prop(settings, f"{prefix}samples", text="Samples")
    column.prop(settings, f"{prefix}time_limit")


class TroupeButtonsPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    COMPAT_ENGINES = {ENGINE}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class TROUPE_PT_sampling(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Sampling"

    def draw(self, context):
        pass  # Blender requires a draw; the settings are in the subpanels, as Cycles' are


class TROUPE_PT_sampling_viewport(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Viewport"
    bl_parent_id = "TROUPE_PT_sampling"

    def draw(self, context):
        draw_sampling(split(self.layout), context.scene.troupe, "preview_")


class TROUPE_PT_sampling_viewport_denoise(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Denoise"
    bl_parent_id = "TROUPE_PT_sampling_viewport"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(context.scene.troupe, "use_preview_denoising", text="")

    def draw(self, context):
        layout = split(self.layout)
        layout.active = context.scene.troupe.use_preview_denoising
        layout.label(text="Denoiser: Open Image Denoise, at the end of each pass")


class TROUPE_PT_sampling_render(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Render"
    bl_parent_id = "TROUPE_PT_sampling"

    def draw(self, context):
        draw_sampling(split(self.layout), context.scene.troupe, "")


class TROUPE_PT_sampling_render_denoise(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Denoise"
    bl_parent_id = "TROUPE_PT_sampling_render"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(context.scene.troupe, "use_denoising", text="")

    def draw(self, context):
        layout = split(self.layout)
        layout.active = context.scene.troupe.use_denoising
        # Troupe has one denoiser and one set of inputs, where Cycles offers a choice of each.
        column = layout.column(align=True)
        column.label(text="Denoiser: Open Image Denoise")
        column.label(text="Passes: Albedo and Normal")


class TROUPE_PT_sampling_advanced(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Advanced"
    bl_parent_id = "TROUPE_PT_sampling"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = split(self.layout)
        settings = context.scene.troupe
        layout.prop(settings, "sampler")
        row = layout.row(align=True)
        row.prop(settings, "seed")
        row.prop(settings, "use_animated_seed", text="", icon="TIME")


class TROUPE_PT_light_paths(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Light Paths"

    def draw(self, context):
        pass  # the settings are in the subpanels, as Cycles' are


class TROUPE_PT_light_paths_max_bounces(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Max Bounces"
    bl_parent_id = "TROUPE_PT_light_paths"

    def draw(self, context):
        layout = split(self.layout)
        settings = context.scene.troupe
        layout.prop(settings, "max_bounces", text="Total")
        column = layout.column(align=True)
        for name in ("diffuse_bounces", "glossy_bounces", "transmission_bounces"):
            column.prop(settings, name)
        layout.prop(settings, "transparent_max_bounces", text="Transparent")


class TROUPE_PT_light_paths_clamping(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Clamping"
    bl_parent_id = "TROUPE_PT_light_paths"

    def draw(self, context):
        layout = split(self.layout)
        column = layout.column(align=True)
        column.prop(context.scene.troupe, "sample_clamp_direct")
        column.prop(context.scene.troupe, "sample_clamp_indirect")


class TROUPE_PT_film(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Film"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = split(self.layout)
        # Blender's own setting, which Cycles reads too: the world seen by the camera is alpha 0.
        layout.prop(context.scene.render, "film_transparent", text="Transparent")


class TROUPE_PT_performance(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Performance"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = split(self.layout)
        settings = context.scene.troupe
        layout.prop(settings, "backend")
        if settings.backend == "REMOTE":
            layout.prop(settings, "backend_address")
        layout.prop(settings, "actors")
        layout.prop(settings, "use_load_balancing")
        column = layout.column(align=True, heading="Viewport")
        column.prop(settings, "preview_start_resolution")
        column.prop(context.scene.render, "preview_pixel_size", text="Pixel Size")


class TROUPE_WORLD_PT_preview(TroupeButtonsPanel, bpy.types.Panel):
    """The world's preview, as Cycles draws it (Blender's own world panels have none; the material's and the
    light's Preview panels are borrowed)."""

    bl_label = "Preview"
    bl_context = "world"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.world is not None

    def draw(self, context):
        self.layout.template_preview(context.world)


class TROUPE_PT_passes(TroupeButtonsPanel, bpy.types.Panel):
    bl_label = "Passes"
    bl_context = "view_layer"

    def draw(self, context):
        layout = split(self.layout)
        layout.prop(context.view_layer.troupe, "denoising_store_passes")


classes = (TROUPE_PT_sampling, TROUPE_PT_sampling_viewport, TROUPE_PT_sampling_viewport_denoise,
           TROUPE_PT_sampling_render,
           TROUPE_PT_sampling_render_denoise, TROUPE_PT_sampling_advanced,
           TROUPE_PT_light_paths, TROUPE_PT_light_paths_max_bounces, TROUPE_PT_light_paths_clamping, TROUPE_PT_film,
           TROUPE_PT_performance, TROUPE_WORLD_PT_preview, TROUPE_PT_passes)


def borrowed_panels():
    """Built-in panels that draw data Troupe renders, whatever engines they were written for."""
    for module_name in _BORROWED_MODULES:
        module = getattr(__import__("bl_ui", fromlist=[module_name]), module_name, None)
        for panel in vars(module).values() if module else ():
            engines = getattr(panel, "COMPAT_ENGINES", None)
            if (isinstance(panel, type) and issubclass(panel, bpy.types.Panel) and isinstance(engines, set)
                    and engines & _OTHER_ENGINES and not panel.__name__.startswith(_NOT_BORROWED_PREFIXES)):
                yield panel


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    for panel in borrowed_panels():
        panel.COMPAT_ENGINES.add(ENGINE)


def unregister():
    for panel in borrowed_panels():
        panel.COMPAT_ENGINES.discard(ENGINE)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
