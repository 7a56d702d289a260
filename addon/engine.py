"""The render engine Blender sees: each method hands its work to the session in one line.

Every entry point reports a failure in Blender's interface (and on the console of `blender -b`) and frees the
session, so that a failed render never leaves actor processes behind and the next one starts clean.
"""
from __future__ import annotations

import bpy

from . import preview, session, viewport


def _reported(engine, call) -> None:
    """Run `call()`; a failure becomes an error report on `engine` and frees the session."""
    try:
        call()
    except Exception as err:  # noqa: BLE001 - Blender must get a message, never an exception
        engine.report({"ERROR"}, f"Troupe: {session.failure_message(err)}")
        session.free()


class TroupeRenderEngine(bpy.types.RenderEngine):
    bl_idname = "TROUPE"
    bl_label = "Troupe"
    bl_use_postprocess = True
    # Material, world and light previews and thumbnails, from one warm engine (addon/preview.py).
    bl_use_preview = True
    # Materials and lights are Blender's standard shader nodes, which the export reads.
    bl_use_shading_nodes_custom = False

    # Blender checks the number of arguments of each method, so they cannot be wrapped by a decorator.
    def render(self, depsgraph):
        if self.is_preview:
            preview.render(self, depsgraph)  # a preview never reports: a thumbnail's failure is said on the console
            return
        _reported(self, lambda: session.session().render(self, depsgraph))

    # Rendered shading in the 3D viewport: a session of actors per engine instance (addon/viewport.py).
    def view_update(self, context, depsgraph):
        viewport.view_update(self, context, depsgraph)

    def view_draw(self, context, depsgraph):
        viewport.view_draw(self, context, depsgraph)

    def __del__(self):
        # Blender frees the instance when its viewport leaves Rendered shading or closes: its actors go with it.
        viewport.free(self)

    def update_render_passes(self, scene=None, renderlayer=None):
        # The passes a render of this view layer writes (and the compositor's Render Layers node offers).
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        if renderlayer.troupe.denoising_store_passes:
            for name, channels, chan_id, kind in session.DENOISING_PASSES:
                self.register_pass(scene, renderlayer, name, channels, chan_id, kind)
        if scene.troupe.use_denoising:
            self.register_pass(scene, renderlayer, *session.NOISY_PASS)


classes = (TroupeRenderEngine,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    viewport.register()
    preview.register()


def unregister():
    viewport.unregister()
    preview.free()
    session.free()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
