"""Whitted: a Blender render engine backed by a numpy/Embree Whitted ray tracer (see README.md)."""


def register():
    from .addon import register as register_addon
    register_addon()


def unregister():
    from .addon import unregister as unregister_addon
    unregister_addon()
