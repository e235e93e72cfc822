"""The Blender-version differences the add-on tests meet (4.2 LTS to the newest), in one place.

The add-on's own are in addon/compat.py; the scripts' (scene builders, the user preferences in a fresh process)
in scripts/compare/blender_env.py. Differences are keyed on the version, not on whether an attribute exists, so
that a Blender which should have a feature and lacks it fails instead of skipping.
"""
import pathlib
import sys

import bpy
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "scripts" / "compare"))
import blender_env  # noqa: E402

VERSION = bpy.app.version

# Light.exposure, Light.use_temperature / temperature and Light.normalize came with Blender 4.5.
LIGHT_EXPOSURE_AND_TEMPERATURE = VERSION >= (4, 5, 0)
LIGHT_NORMALIZE = VERSION >= (4, 5, 0)
needs_light_exposure_and_temperature = pytest.mark.skipif(
    not LIGHT_EXPOSURE_AND_TEMPERATURE, reason="Light exposure and temperature are Blender 4.5+")
needs_light_normalize = pytest.mark.skipif(not LIGHT_NORMALIZE, reason="Light.normalize is Blender 4.5+")

# Vector Math's Power and Sign operations: not in 4.2 (its enum lacks them), in 5.0.
VECTOR_MATH_POWER_SIGN = VERSION >= (4, 3, 0)
# The Bump node's Filter Width input came with 4.3; 4.2's Bump steps by the whole pixel differential.
BUMP_FILTER_WIDTH = VERSION >= (4, 3, 0)

# Material / World node trees: always on from 5.0 (use_nodes deprecated), set use_nodes before.
use_nodes = blender_env.use_nodes

# 32-bit OpenEXR output, multilayer=True for every pass: Blender 5.0 moved that choice to media_type.
openexr_output = blender_env.openexr_output

# gpu.init() came with Blender 5.2: an offscreen OpenGL context in background mode (Mesa's llvmpipe through
# EGL), so drawing can be tested without a window. Before 5.2 every gpu call there raises "GPU functions for
# drawing are not available in background mode": the drawing tests run on the newest Blender only.
HEADLESS_GPU = VERSION >= (5, 2, 0)
needs_headless_gpu = pytest.mark.skipif(
    not HEADLESS_GPU, reason="gpu.init() (an offscreen GPU context in background mode) is Blender 5.2+")


def init_headless_gpu():
    """Open the offscreen GPU context once per process (a second gpu.init() is harmless but slow)."""
    import gpu
    if not getattr(init_headless_gpu, "done", False):
        gpu.init()
        init_headless_gpu.done = True


# Material previews (bpy.ops.ed.lib_id_generate_preview): Blender 4.2 renders them in background mode, on
# a job thread; 5.0 queues the render as a job that background mode never runs, and 5.3's operator refuses to run
# without a window (its poll fails). The preview test runs where the render happens.
SYNCHRONOUS_PREVIEWS = VERSION < (5, 0, 0)
needs_synchronous_previews = pytest.mark.skipif(
    not SYNCHRONOUS_PREVIEWS, reason="ID previews render in background mode only on Blender 4.x")
