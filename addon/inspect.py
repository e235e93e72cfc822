"""Inspect Pixel: the ray tree of one pixel of the render (tracer.raytree), drawn over the scene.

bpy.ops.whitted.trace_pixel(x=..., y=...) exports the scene as the Whitted export does, traces one camera
sample of the pixel and builds a poly-line curve per ray in the collection "Whitted Ray Tree" (a material per
kind of ray, the tube's thickness by the ray's throughput) and the text block "Whitted Ray Tree" (the tree and
a table of every ray). Every datablock it makes carries the custom property TAG; running it again, or
whitted.clear_ray_tree, removes those and nothing else. The Image Editor's sidebar (tab Whitted) has the panel.
"""
import math
import sys
import traceback

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, IntProperty, PointerProperty

from . import compat, dependencies, properties

COLLECTION = "Whitted Ray Tree"
TEXT = "Whitted Ray Tree"
# the custom property on every datablock the inspector makes: what a rerun or Clear removes
TAG = "whitted_ray_tree"
# one colour per kind of ray (linear RGB): the paths the tree follows, then its leaves
KIND_COLORS = {
    "camera": (1.0, 1.0, 1.0), "reflection": (0.05, 0.8, 1.0), "glossy": (0.35, 0.45, 1.0),
    "refraction": (1.0, 0.45, 0.02), "transparent": (0.6, 0.6, 0.6), "shadow": (1.0, 0.85, 0.05),
    "emitter": (1.0, 0.2, 0.8), "world": (0.3, 0.6, 1.0), "probe": (0.2, 0.9, 0.2),
}
# which leaves are drawn: shadow rays to lamps and emitters by default; world rays and probes on request
SHADOW_KINDS = ("shadow", "emitter")
SAMPLING_KINDS = ("world", "probe")


class WhittedInspectSettings(bpy.types.PropertyGroup):
    """The Inspect Pixel panel's fields (on the window manager: not saved in the file)."""
    x: IntProperty(name="X", min=0, description="Pixel column, from the left of the render")
    y: IntProperty(name="Y", min=0, description="Pixel row, from the top of the render (as an image viewer counts; "
                                                "Blender's Sample tool counts from the bottom)")
    sample: IntProperty(name="Sample", min=-1, default=-1,
                        description="Which of the pixel's Samples x Samples stratified camera samples; -1: a ray "
                                    "through the pixel's centre")
    show_shadow_rays: BoolProperty(name="Shadow Rays", default=True,
                                   description="Draw the shadow rays to lamps and emissive surfaces")
    show_world_rays: BoolProperty(name="World Rays", default=False,
                                  description="Draw the world-light rays and emitter probes of diffuse hits (many)")
    show_in_render: BoolProperty(name="Show in Renders", default=False,
                                 description="Let the ray curves appear in renders (they stay out of them otherwise)")
    thickness: FloatProperty(name="Thickness", default=1.0, min=0.01, soft_max=10.0,
                             description="Scale of the tubes' radius (1: a ray of throughput 1 is 0.3 % of the "
                                         "scene's size across)")


def _is_ours(datablock):
    return datablock.get(TAG) is not None


def remove_tree():
    """Remove every datablock an earlier trace made; returns how many."""
    removed = 0
    for collection in (bpy.data.objects, bpy.data.curves, bpy.data.materials, bpy.data.collections, bpy.data.texts):
        for datablock in [datablock for datablock in collection if _is_ours(datablock)]:
            collection.remove(datablock)
            removed += 1
    return removed


def pixel_from_view(u, v, width, height):
    """The pixel (x from the left, y from the top) at image coordinates u, v in [0, 1) (bottom-up), or None."""
    if not (0.0 <= u < 1.0 and 0.0 <= v < 1.0):
        return None
    return min(int(u * width), width - 1), height - 1 - min(int(v * height), height - 1)


def _light_names(depsgraph):
    """The lamps' names in the order export.export_lights makes their rows."""
    from .. import tracer
    return [instance.object.name for instance in depsgraph.object_instances
            if instance.object.type == "LIGHT" and instance.show_self
            and instance.object.data.type in tracer.scene.LIGHT_KINDS]


def _name_objects(tree, scene, depsgraph):
    """Fill tree.object_names: the exported scene keeps material names only, so the object each ray meets is
    found by casting the same ray in Blender (the depsgraph the export read)."""
    def cast(origin, direction, distance):
        hit, _, _, _, obj, _ = scene.ray_cast(depsgraph, tuple(map(float, origin)), tuple(map(float, direction)),
                                              distance=float(distance) * 1.001 + 1e-6)
        return obj.name if hit and obj is not None else None

    for node in tree.nodes:
        if node["triangle"] is not None and node["distance"] is not None and node["triangle"] not in tree.object_names:
            name = cast(node["origin"], node["direction"], node["distance"])
            if name:
                tree.object_names[node["triangle"]] = name
        blocker = node.get("blocker")
        if blocker is not None and blocker["triangle"] not in tree.object_names:
            name = cast(node["origin"], node["direction"], blocker["distance"])
            if name:
                tree.object_names[blocker["triangle"]] = name


def _segment(node, stub):
    """(start, end) of the curve drawn for a node: to its hit (a blocked shadow ray: to what blocks it); rays
    that escape, and world rays, a stub of length stub."""
    origin, direction = np.asarray(node["origin"]), np.asarray(node["direction"])
    blocker = node.get("blocker")
    if node["kind"] in ("shadow", "emitter", "world") and blocker is not None and node["blocked"] > 0:
        return origin, origin + direction * blocker["distance"]
    if node["hit"] is not None:
        return origin, np.asarray(node["hit"])
    return origin, origin + direction * stub


def _material(kind):
    """The material of one kind of ray: its colour in the viewport (Solid) and as Principled Base Color in renders."""
    color = KIND_COLORS[kind]
    material = bpy.data.materials.new(f"{COLLECTION}: {kind}")
    material[TAG] = kind
    material.diffuse_color = (*color, 1.0)
    principled = next((node for node in compat.give_nodes(material).nodes if node.type == "BSDF_PRINCIPLED"), None)
    if principled is not None:
        principled.inputs["Base Color"].default_value = (*color, 1.0)
        principled.inputs["Roughness"].default_value = 0.6
    return material


def build_tree(tree, scene, drawn_kinds, show_in_render, size, thickness=1.0):
    """The collection of curves for tree's nodes of drawn_kinds and the text block; size: the scene's extent
    (the tubes' radius, times thickness, and the stub of escaping rays scale with it). Returns the collection
    and the text."""
    collection = bpy.data.collections.new(COLLECTION)
    collection[TAG] = True
    collection.hide_render = not show_in_render
    scene.collection.children.link(collection)
    materials = {}
    base = 0.0015 * size * thickness
    for node in tree.nodes:
        kind = node["kind"]
        if kind not in drawn_kinds:
            continue
        start, end = _segment(node, 0.25 * size)
        name = f"{node['id']:03d} {kind}"
        curve = bpy.data.curves.new(name, "CURVE")
        curve[TAG] = True
        curve.dimensions = "3D"
        # thickness by throughput: a ray that carries a thousandth of the pixel is still a thin line
        strength = float(np.max(node["throughput"]))
        curve.bevel_depth = base * max(math.sqrt(max(strength, 0.0)), 0.15) * (0.6 if kind in SHADOW_KINDS else 1.0)
        curve.bevel_resolution = 2
        spline = curve.splines.new("POLY")
        spline.points.add(1)
        spline.points[0].co = (*start, 1.0)
        spline.points[1].co = (*end, 1.0)
        obj = bpy.data.objects.new(name, curve)
        obj[TAG] = node["id"]
        obj["kind"], obj["depth"] = kind, node["depth"]
        obj["throughput"] = [float(c) for c in node["throughput"]]
        obj["radiance"] = [float(c) for c in node["radiance"]]
        obj["cut"] = node.get("cut", "none")
        if kind not in materials:
            materials[kind] = _material(kind)
        curve.materials.append(materials[kind])
        obj.hide_render = not show_in_render
        collection.objects.link(obj)
    text = bpy.data.texts.new(TEXT)
    text[TAG] = True
    text.from_string(tree.text() + "\n" + tree.table())
    return collection, text


def _scene_size(mesh, camera):
    points = mesh.vertices[np.all(np.isfinite(mesh.vertices), axis=1)]
    points = np.concatenate([points, camera.matrix[None, :3, 3]])
    return max(float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))), 1e-3)


class WHITTED_OT_trace_pixel(bpy.types.Operator):
    """Trace one pixel of the render and show its ray tree as curves in the collection "Whitted Ray Tree" and as
    the text "Whitted Ray Tree" (the previous tree is replaced)"""
    bl_idname = "whitted.trace_pixel"
    bl_label = "Trace Pixel"
    bl_options = {"REGISTER", "UNDO"}

    x: IntProperty(name="X", min=0, description="Pixel column, from the left of the render")
    y: IntProperty(name="Y", min=0, description="Pixel row, from the top of the render")
    sample: IntProperty(name="Sample", min=-1, default=-1,
                        description="Stratified camera sample of the pixel; -1: a ray through its centre")
    show_shadow_rays: BoolProperty(name="Shadow Rays", default=True)
    show_world_rays: BoolProperty(name="World Rays", default=False)
    show_in_render: BoolProperty(name="Show in Renders", default=False)
    thickness: FloatProperty(name="Thickness", default=1.0, min=0.01, soft_max=10.0)

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def execute(self, context):
        try:
            return self._execute(context)
        except Exception as error:  # noqa: BLE001 - a bug in our code is reported, never crashes Blender
            traceback.print_exc(file=sys.stderr)
            self.report({"ERROR"}, f"Whitted: internal error: {type(error).__name__}: {error}")
            return {"CANCELLED"}

    def _execute(self, context):
        if problem := dependencies.problem():
            self.report({"ERROR"}, problem)
            return {"CANCELLED"}
        from .. import tracer
        from ..tracer import raytree
        from . import engine, export

        # the previous tree goes first, so that its curves are not exported into this one
        remove_tree()
        scene = context.scene
        depsgraph = context.evaluated_depsgraph_get()
        try:
            tracer_scene = export.export_scene(depsgraph, lambda level, message: self.report({level}, message))
            settings = properties.settings_from_scene(scene, context.view_layer)
            x, y = self._frame_pixel(scene, tracer_scene.camera, engine)
            if not tracer.kernels_ready():
                self.report({"INFO"}, "Whitted: compiling its ray tracing kernels, once after installing")
                tracer.warm_up()
            tree = raytree.PixelTracer(tracer_scene, settings).trace(x, y, None if self.sample < 0 else self.sample)
        except (export.ExportError, tracer.SceneError) as error:
            self.report({"ERROR"}, f"Whitted: {error}")
            return {"CANCELLED"}
        _name_objects(tree, scene, depsgraph)
        tree.light_names.update(enumerate(_light_names(depsgraph)))
        drawn = set(tracer.raytree.RAY_KINDS)
        if self.show_shadow_rays:
            drawn |= set(SHADOW_KINDS)
        if self.show_world_rays:
            drawn |= set(SAMPLING_KINDS)
        collection, text = build_tree(tree, scene, drawn, self.show_in_render,
                                      _scene_size(tracer_scene.mesh, tracer_scene.camera), self.thickness)
        value = " ".join(f"{c:.4g}" for c in tree.value)
        self.report({"INFO"}, f"Whitted: pixel ({self.x}, {self.y}): {len(tree.nodes)} rays, {len(collection.objects)} "
                              f"drawn in '{collection.name}'; value {value}; the tree is in the text '{text.name}'")
        return {"FINISHED"}

    def _frame_pixel(self, scene, camera, engine):
        """The full-frame pixel (x from the left, y from the top) of the render result's pixel (self.x, self.y):
        with Crop to Render Region the result holds the border's pixels only."""
        from .. import tracer
        x0, y0, x1, y1 = 0, 0, camera.width, camera.height
        if scene.render.use_border and scene.render.use_crop_to_border:
            x0, y0, x1, y1 = engine.render_region(camera.width, camera.height, scene.render)
        if not (self.x < x1 - x0 and self.y < y1 - y0):
            raise tracer.SceneError(f"pixel ({self.x}, {self.y}) lies outside the {x1 - x0} x {y1 - y0} render")
        # the result's top row is the frame's row y1 - 1 counted from the bottom
        return x0 + self.x, camera.height - y1 + self.y


class WHITTED_OT_clear_ray_tree(bpy.types.Operator):
    """Remove the ray tree's curves, materials, collection and text"""
    bl_idname = "whitted.clear_ray_tree"
    bl_label = "Clear Ray Tree"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        removed = remove_tree()
        self.report({"INFO"}, f"Whitted: removed the ray tree ({removed} datablocks)")
        return {"FINISHED"}


class WHITTED_OT_pick_pixel(bpy.types.Operator):
    """Click a pixel of the render to trace its ray tree (Esc or right-click to stop)"""
    bl_idname = "whitted.pick_pixel"
    bl_label = "Pick Pixel"

    @classmethod
    def poll(cls, context):
        return _render_result(context) is not None

    def invoke(self, context, event):
        context.window_manager.modal_handler_add(self)
        context.workspace.status_text_set("Click a pixel of the render to trace it; Esc or right-click: stop")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type in {"ESC", "RIGHTMOUSE"}:
            context.workspace.status_text_set(None)
            return {"CANCELLED"}
        if event.type == "LEFTMOUSE" and event.value == "PRESS":
            image = _render_result(context)
            width, height = image.size[:2] if image is not None and image.size[0] else (0, 0)
            u, v = context.region.view2d.region_to_view(event.mouse_region_x, event.mouse_region_y)
            pixel = pixel_from_view(u, v, width, height) if width else None
            if pixel is None:
                return {"RUNNING_MODAL"}
            settings = context.window_manager.whitted_inspect
            settings.x, settings.y = pixel
            context.workspace.status_text_set(None)
            bpy.ops.whitted.trace_pixel(x=settings.x, y=settings.y, sample=settings.sample,
                                        show_shadow_rays=settings.show_shadow_rays,
                                        show_world_rays=settings.show_world_rays,
                                        show_in_render=settings.show_in_render, thickness=settings.thickness)
            return {"FINISHED"}
        return {"PASS_THROUGH"}


def _render_result(context):
    space = context.space_data
    image = getattr(space, "image", None)
    return image if image is not None and image.type == "RENDER_RESULT" else None


class WHITTED_IMAGE_PT_inspect_pixel(bpy.types.Panel):
    """The Image Editor's sidebar, on the render result of a Whitted scene."""
    bl_label = "Inspect Pixel"
    bl_space_type = "IMAGE_EDITOR"
    bl_region_type = "UI"
    bl_category = "Whitted"

    @classmethod
    def poll(cls, context):
        return context.engine == "WHITTED" and _render_result(context) is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.window_manager.whitted_inspect
        column = layout.column(align=True)
        column.prop(settings, "x")
        column.prop(settings, "y")
        layout.prop(settings, "sample")
        column = layout.column(heading="Draw")
        column.prop(settings, "show_shadow_rays")
        column.prop(settings, "show_world_rays")
        column.prop(settings, "show_in_render")
        layout.prop(settings, "thickness")
        row = layout.row(align=True)
        row.operator(WHITTED_OT_pick_pixel.bl_idname, icon="EYEDROPPER")
        trace = row.operator(WHITTED_OT_trace_pixel.bl_idname, icon="LIGHT_HEMI")
        trace.x, trace.y, trace.sample = settings.x, settings.y, settings.sample
        trace.show_shadow_rays, trace.show_world_rays = settings.show_shadow_rays, settings.show_world_rays
        trace.show_in_render, trace.thickness = settings.show_in_render, settings.thickness
        layout.operator(WHITTED_OT_clear_ray_tree.bl_idname, icon="X")


def register():
    bpy.types.WindowManager.whitted_inspect = PointerProperty(type=WhittedInspectSettings)


def unregister():
    del bpy.types.WindowManager.whitted_inspect


classes = (WhittedInspectSettings, WHITTED_OT_trace_pixel, WHITTED_OT_clear_ray_tree, WHITTED_OT_pick_pixel,
           WHITTED_IMAGE_PT_inspect_pixel)
