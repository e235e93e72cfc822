"""Render a bpy scene with Cycles (set to Whitted's light paths, or its defaults) or WHITTED into a float EXR.

Both engines write scene-linear OpenEXR; the comparison sRGB-encodes both the same way (metrics.py, the add-on's
own), so Blender's view transform never takes part.
"""
import pathlib
import time

import numpy as np
import OpenEXR

import addon_source
import blender_env

cycles_paths = addon_source.load("cycles_paths")

# How many bounces the references follow: twice Whitted's default Max Depth (64), so that they are converged in
# depth (on every glass tested, doubling Whitted's depth from 64 changes no pixel) and a Whitted render that
# stopped short would show it; chains end by themselves long before, so the extra depth costs Cycles little.
REFERENCE_DEPTH = 128

# The Cycles settings that compute exactly Whitted's light paths, as the Compare with Cycles operator sets them
# (addon/cycles_paths.py), at REFERENCE_DEPTH bounces and Filter Width 1.5, which the scenes use.
WHITTED_PATHS = cycles_paths.whitted_paths(max_depth=REFERENCE_DEPTH)

# Cycles as a user gets it (caustics, diffuse bounces, clamping), only with a fixed sample count and no
# denoiser: the reference for what Whitted cannot do.
FULL_PATHS = {
    "device": "CPU",
    "use_adaptive_sampling": False,
    "use_denoising": False,
}


def use_cycles(scene, samples, seed=0, paths=WHITTED_PATHS):
    """Switch scene to Cycles with samples per pixel and the given light-path settings (the operator's code)."""
    return cycles_paths.use_cycles(scene, samples, seed=seed, paths=paths)


def use_whitted(scene):
    """Switch scene to WHITTED; its own settings (scene.whitted) stay at whatever the scene has (the defaults)."""
    scene.render.engine = "WHITTED"
    return scene


def render_exr(bpy, scene, path):
    """Render the scene's camera into a float RGBA OpenEXR at path; returns the wall-clock seconds."""
    settings = scene.render.image_settings
    blender_env.openexr_output(settings)
    settings.color_mode = "RGBA"
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene.render.filepath = str(path)
    scene.render.use_file_extension = False
    started = time.perf_counter()
    result = bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - started
    if result != {"FINISHED"} or not path.is_file():
        raise RuntimeError(f"{scene.render.engine} did not write {path} ({result})")
    return seconds


def read_exr(path):
    """(h, w, 3) float32 scene-linear RGB, top row first, from a single-part OpenEXR."""
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        channels = exr.parts[0].channels
        return np.stack([channels[c].pixels for c in "RGB"], axis=-1).astype(np.float32)
