"""User actions: export the scene the engine would render to the tracer's .npz."""
import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from . import properties


class WHITTED_OT_export_scene(bpy.types.Operator, ExportHelper):
    """Write the scene as Whitted renders it (.npz), for `python -m tracer render scene.npz`"""
    bl_idname = "whitted.export_scene"
    bl_label = "Export Whitted Scene"
    bl_options = {"REGISTER"}

    filename_ext = ".npz"
    filter_glob: StringProperty(default="*.npz", options={"HIDDEN"})

    def execute(self, context):
        from .. import tracer
        from . import export

        depsgraph = context.evaluated_depsgraph_get()
        try:
            scene = export.export_scene(depsgraph, lambda level, message: self.report({level}, message))
            scene.settings = properties.settings_from_scene(context.scene, context.view_layer)
            scene.save(self.filepath)
        except (export.ExportError, tracer.SceneError, OSError) as error:
            self.report({"ERROR"}, f"Whitted: {error}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Whitted: exported {scene.mesh.triangle_count} triangles to {self.filepath}")
        return {"FINISHED"}


def menu_export(self, context):
    self.layout.operator(WHITTED_OT_export_scene.bl_idname, text="Whitted Scene (.npz)")


def register():
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)


classes = (WHITTED_OT_export_scene,)
