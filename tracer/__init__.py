"""Whitted: a wavefront Whitted ray tracer: numba-compiled kernels between Embree (embreex) queries, numpy for
set-up. No bpy, no mathutils.

    from tracer import Scene, Settings, render
    result = render(Scene.load("scene.npz"))      # result.combined: (H, W, 4) float32, rows bottom-up
"""
from .scene import (Camera, Lights, Materials, Mesh, Scene, SceneError, Settings, Textures, World,
                    checker_texture, dispersive_ior, image_texture, light_row, material_row)
from .integrator import RenderCancelled, RenderResult, render
from .warmup import kernels_ready, warm_up

__all__ = ["Camera", "Lights", "Materials", "Mesh", "Scene", "SceneError", "Settings", "Textures", "World",
           "checker_texture", "dispersive_ior", "image_texture", "light_row", "material_row",
           "RenderCancelled", "RenderResult", "render", "kernels_ready", "warm_up"]
