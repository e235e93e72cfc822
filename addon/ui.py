"""Panels for the WHITTED engine, and the standard Blender panels it borrows."""
import textwrap

import bpy

from . import dependencies

ENGINE = "WHITTED"

# Blender's own panels a Whitted user needs (material surface, world, light, camera, output):
# every panel that serves the generic BLENDER_RENDER engine, plus these EEVEE/Cycles ones.
BORROWED_PANELS = (
    "DATA_PT_camera_dof",
    "DATA_PT_camera_dof_aperture",
    "EEVEE_MATERIAL_PT_context_material",
    "EEVEE_MATERIAL_PT_surface",
    "MATERIAL_PT_preview",
    "EEVEE_WORLD_PT_surface",
)
# Generic panels that make no sense for a Whitted tracer.
SKIPPED_PANELS = {
    "DATA_PT_lightprobe", "DATA_PT_lightprobe_display", "DATA_PT_lightprobe_parallax",
    "DATA_PT_lightprobe_visibility", "DATA_PT_context_lightprobe",
}


class WhittedPanel:
    """Mixin: shown only when the render engine is WHITTED."""
    COMPAT_ENGINES = {ENGINE}
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def split_layout(self):
        """The panel's layout with labels beside the values, as Blender's own render panels draw them."""
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        return layout


class WHITTED_RENDER_PT_settings(WhittedPanel, bpy.types.Panel):
    bl_label = "Whitted"
    bl_context = "render"

    def draw(self, context):
        layout = self.split_layout()
        # Shown as soon as Whitted is chosen, before any render: a numba the tracer cannot use.
        if problem := dependencies.problem():
            box = layout.box()
            box.alert = True
            for line in textwrap.wrap(problem, 60):
                box.label(text=line)
        settings = context.scene.whitted
        column = layout.column()
        column.prop(settings, "samples")
        column.prop(settings, "viewport_samples", text="Viewport")
        column.prop(settings, "max_depth")
        column.prop(settings, "min_contribution")
        column.prop(settings, "roulette")
        column.prop(settings, "fresnel")
        column.prop(settings, "shadows")
        # Whitted against Cycles on this scene (addon/compare.py); the last result's numbers under the button
        layout.operator("whitted.compare_with_cycles", icon="IMAGE_REFERENCE")
        if (comparison := settings.comparison).done:
            flip = f"FLIP {comparison.flip:.4f}, " if comparison.flip_available else ""
            layout.label(text=f"Last: {flip}PSNR {comparison.psnr:.1f} dB, "
                              f"brightness {comparison.brightness_ratio:.3f}")


class WHITTED_RENDER_PT_sampling(WhittedPanel, bpy.types.Panel):
    bl_label = "Sampling"
    bl_context = "render"
    bl_parent_id = "WHITTED_RENDER_PT_settings"

    def draw(self, context):
        layout = self.split_layout()
        settings = context.scene.whitted
        column = layout.column()
        column.prop(settings, "light_samples")
        column.prop(settings, "env_samples")
        column.prop(settings, "glossy_samples")
        column = layout.column(heading="Adaptive")
        column.prop(settings, "adaptive_threshold")
        column.prop(settings, "adaptive_samples")


class WHITTED_RENDER_PT_film(WhittedPanel, bpy.types.Panel):
    bl_label = "Film"
    bl_context = "render"
    bl_parent_id = "WHITTED_RENDER_PT_settings"

    def draw(self, context):
        layout = self.split_layout()
        layout.prop(context.scene.whitted, "filter_width")
        layout.prop(context.scene.render, "film_transparent", text="Transparent")


class WHITTED_RENDER_PT_performance(WhittedPanel, bpy.types.Panel):
    bl_label = "Performance"
    bl_context = "render"
    bl_parent_id = "WHITTED_RENDER_PT_settings"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.split_layout()
        layout.prop(context.scene.whitted, "threads")
        layout.prop(context.scene.whitted, "tile_size")
        # Blender's own flag, as Cycles shows it: keep the exported scene and its BVH between frames
        layout.prop(context.scene.render, "use_persistent_data", text="Persistent Data")


class WHITTED_VIEW_LAYER_PT_passes(WhittedPanel, bpy.types.Panel):
    bl_label = "Passes"
    bl_context = "view_layer"

    def draw(self, context):
        layout = self.split_layout()
        column = layout.column(heading="Include")
        column.prop(context.view_layer, "use_pass_combined")
        column.prop(context.view_layer, "use_pass_z")
        column.prop(context.view_layer, "use_pass_normal")


class WHITTED_MATERIAL_PT_settings(WhittedPanel, bpy.types.Panel):
    bl_label = "Whitted"
    bl_context = "material"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.material is not None

    def draw(self, context):
        layout = self.split_layout()
        layout.prop(context.material.whitted, "abbe_number")


class WorldPanel(WhittedPanel):
    """Mixin: a closed panel of World Properties drawing Cycles' settings of the world, `source` (an attribute of
    the world the Cycles add-on registers), which Whitted reads; without the add-on, `missing` says what
    Whitted does instead."""
    bl_context = "world"
    bl_options = {"DEFAULT_CLOSED"}
    source = missing = ""

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.world is not None

    def draw(self, context):
        layout = self.split_layout()
        settings = getattr(context.world, self.source, None)
        if settings is None:
            layout.label(text=self.missing + " (enable Cycles to set it)")
            return
        self.draw_settings(layout.column(), settings)


class WHITTED_WORLD_PT_settings(WorldPanel, bpy.types.Panel):
    """Cycles' world importance-map settings (addon/export.py world_map_resolution)."""
    bl_label = "Settings"
    source, missing = "cycles", "Importance map: a cell per texel"

    def draw_settings(self, column, settings):
        column.prop(settings, "sampling_method", text="Sampling Method")
        row = column.row()
        row.active = settings.sampling_method == "MANUAL"
        row.prop(settings, "sample_map_resolution", text="Map Resolution")


class WHITTED_WORLD_PT_ray_visibility(WorldPanel, bpy.types.Panel):
    """Cycles' world Ray Visibility (addon/export.py world_visibility)."""
    bl_label = "Ray Visibility"
    source, missing = "cycles_visibility", "Seen by every ray"

    def draw_settings(self, column, settings):
        for name in ("camera", "diffuse", "glossy", "transmission"):
            column.prop(settings, name)


def borrowed_panels():
    """The standard panel classes that get WHITTED added to their COMPAT_ENGINES."""
    panels = []
    for panel in bpy.types.Panel.__subclasses__():
        engines = getattr(panel, "COMPAT_ENGINES", None)
        if not engines or panel.__name__ in SKIPPED_PANELS:
            continue
        if "BLENDER_RENDER" in engines or panel.__name__ in BORROWED_PANELS:
            panels.append(panel)
    return panels


def _rendered_view(context):
    space = context.space_data
    return (context.engine == ENGINE and space is not None and space.type == "VIEW_3D"
            and space.shading.type == "RENDERED")


def draw_view_header(self, context):
    """The 3D view's header in Rendered mode: Pause Preview (as Cycles), and the viewport's error if it has one."""
    if not _rendered_view(context):
        return
    layout = self.layout
    paused = context.scene.whitted.preview_pause
    layout.prop(context.scene.whitted, "preview_pause", icon="PLAY" if paused else "PAUSE", text="")
    if viewport_error():
        row = layout.row()
        row.alert = True
        row.label(text=viewport_error(), icon="ERROR")


def draw_status_bar(self, context):
    """The status bar: the viewport's error, while there is one."""
    if viewport_error():
        row = self.layout.row()
        row.alert = True
        row.label(text=viewport_error(), icon="ERROR")


def viewport_error():
    from . import engine
    return engine.viewport_error


def register():
    for panel in borrowed_panels():
        panel.COMPAT_ENGINES.add(ENGINE)
    bpy.types.VIEW3D_HT_header.append(draw_view_header)
    bpy.types.STATUSBAR_HT_header.append(draw_status_bar)


def unregister():
    bpy.types.STATUSBAR_HT_header.remove(draw_status_bar)
    bpy.types.VIEW3D_HT_header.remove(draw_view_header)
    for panel in borrowed_panels():
        panel.COMPAT_ENGINES.discard(ENGINE)


classes = (WHITTED_RENDER_PT_settings, WHITTED_RENDER_PT_sampling, WHITTED_RENDER_PT_film, WHITTED_RENDER_PT_performance,
           WHITTED_VIEW_LAYER_PT_passes, WHITTED_MATERIAL_PT_settings, WHITTED_WORLD_PT_settings,
           WHITTED_WORLD_PT_ray_visibility)
