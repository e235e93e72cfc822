"""The Blender side of Whitted: the only package that imports bpy."""
import bpy

from . import compare, engine, inspect, operators, properties, ui

_modules = (properties, operators, compare, ui, engine, inspect)


def register():
    for module in _modules:
        for cls in module.classes:
            bpy.utils.register_class(cls)
        if hasattr(module, "register"):
            module.register()


def unregister():
    for module in reversed(_modules):
        if hasattr(module, "unregister"):
            module.unregister()
        for cls in reversed(module.classes):
            bpy.utils.unregister_class(cls)
