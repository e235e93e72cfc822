"""Whitted: a Blender render engine backed by a Whitted ray tracer in Python (numpy, numba kernels, Embree) (see README.md)."""


def register():
    from .addon import register as register_addon
    register_addon()


def unregister():
    from .addon import unregister as unregister_addon
    unregister_addon()
