"""The WHITTED engine inside Blender, through the installed extension zip."""
import bpy


def test_engine_is_listed(whitted, fresh_file):
    assert "WHITTED" in {getattr(engine, "bl_idname", None) for engine in bpy.types.RenderEngine.__subclasses__()}
    assert fresh_file.render.engine == "WHITTED"
