"""Cycles set to compute exactly Whitted's light paths, for comparing the two. No bpy and no relative imports.

The one copy of these settings: the Compare with Cycles operator imports it from the add-on, and `make compare`
(scripts/compare/engines.py) loads this file from the checkout.
"""


def whitted_paths(max_depth=64, filter_width=1.5):
    """The scene.cycles settings that compute Whitted's light paths at its Max Depth and Filter Width.

    No caustics and no diffuse bounces (Whitted lights diffuse surfaces directly only), as many specular
    bounces as Whitted follows, no clamping, no denoising, no adaptive sampling (a fixed sample count is the
    reference), Whitted's Blackman-Harris pixel filter, on the CPU (../../shared/FACTS.md).
    """
    return {
        "device": "CPU",
        "use_adaptive_sampling": False,
        "use_denoising": False,
        "caustics_reflective": False,
        "caustics_refractive": False,
        "max_bounces": max_depth,
        "diffuse_bounces": 0,
        "glossy_bounces": max_depth,
        "transmission_bounces": max_depth,
        "transparent_max_bounces": 16,
        "volume_bounces": 0,
        "sample_clamp_direct": 0.0,
        "sample_clamp_indirect": 0.0,
        "blur_glossy": 0.0,
        "light_sampling_threshold": 0.0,
        "pixel_filter_type": "BLACKMAN_HARRIS",
        "filter_width": filter_width,
    }


def use_cycles(scene, samples, seed=0, paths=None):
    """Switch scene (a bpy Scene) to Cycles with samples per pixel, a fixed seed and the given scene.cycles
    settings (default whitted_paths() at Whitted's defaults)."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    for name, value in (whitted_paths() if paths is None else paths).items():
        setattr(cycles, name, value)
    cycles.samples = samples
    cycles.seed = seed
    cycles.use_animated_seed = False
    return scene
