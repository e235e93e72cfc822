"""Whitted's settings: scene.whitted (render) and material.whitted (what Blender has no socket for), and the last
Compare with Cycles result: scene.whitted.comparison."""
import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import compat


class WhittedComparison(bpy.types.PropertyGroup):
    """The numbers of the scene's last finished Compare with Cycles (addon/compare.py), for scripts; a cancelled or
    failed comparison leaves them as they were."""
    done: BoolProperty(
        name="Done", description="A comparison has finished on this scene (the other fields hold its numbers)")
    flip: FloatProperty(
        name="FLIP", description="Mean FLIP (LDR) of Whitted against Cycles, lower is closer; -1 when FLIP was not "
                                 "available (see Message)")
    flip_available: BoolProperty(
        name="FLIP Available", description="The flip-evaluator package was there to compute FLIP")
    psnr: FloatProperty(name="PSNR", description="PSNR in dB of Whitted against Cycles (peak 1), higher is closer")
    brightness_ratio: FloatProperty(
        name="Brightness Ratio", description="Whitted's mean linear luminance over Cycles' (1 = as bright)")
    whitted_seconds: FloatProperty(name="Whitted Seconds", description="Wall-clock seconds of the Whitted render")
    cycles_seconds: FloatProperty(name="Cycles Seconds", description="Wall-clock seconds of the Cycles render")
    cycles_samples: IntProperty(name="Cycles Samples", description="Samples per pixel of the Cycles render")
    message: StringProperty(name="Message", description="Why FLIP was not computed ('' when it was)")
    image: StringProperty(
        name="Image", description="Name of the image holding Whitted | Cycles | FLIP (or the difference) side by side")
    folder: StringProperty(
        name="Folder", description="The folder the images and comparison.json were written to ('' for none)")
    json: StringProperty(name="JSON", description="Every number of the comparison, as written to comparison.json")


class WhittedRenderSettings(bpy.types.PropertyGroup):
    samples: IntProperty(
        name="Samples",
        description="Anti-aliasing: N gives N x N stratified camera rays per pixel",
        default=4, min=1, soft_max=8, max=64)
    viewport_samples: IntProperty(
        name="Viewport Samples",
        description="The Rendered viewport refines its image up to N x N camera rays per pixel, one pass of one "
                    "ray per pixel at a time, then stops",
        default=2, min=1, soft_max=8, max=64)
    preview_pause: BoolProperty(
        name="Pause Preview",
        description="Pause all viewport preview renders",
        default=False)
    max_depth: IntProperty(
        name="Max Depth",
        description="How many mirror reflections and glass refractions a ray may follow "
                    "(0 = direct light only, no reflections or refractions)",
        default=64, min=0, max=256)
    min_contribution: FloatProperty(
        name="Min Contribution",
        description="Stop following a reflected or refracted ray once it can change the pixel by less than "
                    "this fraction (0 = always go to Max Depth)",
        default=0.001, min=0.0, max=1.0, precision=4, step=0.01)
    roulette: FloatProperty(
        name="Roulette",
        description="A reflected or refracted ray that can change the pixel by less than this fraction goes on "
                    "with probability fraction / Roulette, carrying Roulette (Russian roulette: the image's mean "
                    "is kept, the faintest reflections get a little noise; 0 = off, every ray above Min "
                    "Contribution is traced). In pixels adaptive supersampling refines, the fraction is of the "
                    "whole pixel's samples: Roulette grows with them",
        default=0.01, min=0.0, max=1.0, precision=3, step=0.1)
    fresnel: EnumProperty(
        name="Fresnel",
        description="How glass splits light between reflection and refraction",
        items=[("EXACT", "Exact", "Exact unpolarised dielectric Fresnel, as Cycles' Glass BSDF"),
               ("SCHLICK", "Schlick", "Schlick's approximation: cheaper, slightly different at grazing angles")],
        default="EXACT")
    shadows: BoolProperty(
        name="Shadows",
        description="Cast a shadow ray towards every light from every shaded point "
                    "(off: lights reach every surface unoccluded)",
        default=True)
    filter_width: FloatProperty(
        name="Filter Width",
        description="Width in pixels of the Blackman-Harris pixel filter (Cycles' default is 1.5)",
        default=1.5, min=0.01, soft_max=5.0, max=10.0, subtype="PIXEL")
    light_samples: IntProperty(
        name="Light Samples",
        description="Soft shadows: N gives N x N shadow rays per camera sample towards each light with a size "
                    "(point/spot radius, sun angle, area lights), stratified over the pixel's samples together, "
                    "and N x N towards the scene's emissive surfaces, at camera hits and behind mirrors and "
                    "clear glass passing half the light (one each deeper; one also towards a light bringing under "
                    "a tenth of the lights' light to a diffuse surface that sends no glossy rays). Lights of "
                    "radius or angle 0 cast hard shadows with one ray",
        default=3, min=1, soft_max=8, max=32)
    env_samples: IntProperty(
        name="World Samples",
        description="Rays per diffuse hit that gather the world's light, blocked by geometry as in Cycles "
                    "(a quarter of them on surfaces seen through mirrors and glass; a quarter of that where lamps "
                    "bring over 3x the light of a uniform world). "
                    "0 = the classic Whitted ambient term: the world's mean colour, never occluded",
        default=16, min=0, soft_max=64, max=1024)
    glossy_samples: IntProperty(
        name="Glossy Samples",
        description="Rays spread over the lobe of rough reflections and refractions at the first hit "
                    "(distributed ray tracing; one ray deeper down). 0 = always perfectly sharp, the classic look",
        default=4, min=0, soft_max=32, max=256)
    adaptive_threshold: FloatProperty(
        name="Adaptive Threshold",
        description="Adaptive supersampling, as in Whitted's 1980 paper: pixels whose two interleaved halves "
                    "of samples differ by more than a third of this, or whose samples differ by more than "
                    "8 x this (an edge), in tone-mapped luminance, get Adaptive Samples more rays (below "
                    "Samples 4: samples more than this apart). 0 = off",
        default=0.02, min=0.0, max=1.0, precision=3, step=0.1)
    adaptive_samples: IntProperty(
        name="Adaptive Samples",
        description="M: M x M extra camera rays in each pixel that adaptive supersampling refines, and "
                    "(3M/4 rounded up) squared in each pixel beside an edge",
        default=8, min=0, soft_max=8, max=32)
    threads: IntProperty(
        name="Threads",
        description="Ray-casting threads (0 = one per CPU core)",
        default=0, min=0, max=1024)
    tile_size: IntProperty(
        name="Tile Size",
        description="Side in pixels of the square tiles the image is rendered and shown in. Larger tiles "
                    "trace in larger batches; frames with fewer than 8 tiles per thread at this size use "
                    "smaller ones, down to 64",
        default=128, min=8, max=4096, subtype="PIXEL")
    comparison: PointerProperty(
        type=WhittedComparison, name="Last Comparison",
        description="The numbers of the last Compare with Cycles on this scene")

    @classmethod
    def register(cls):
        bpy.types.Scene.whitted = PointerProperty(
            type=cls, name="Whitted Render Settings", description="Whitted render engine settings")

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.whitted


class WhittedMaterialSettings(bpy.types.PropertyGroup):
    abbe_number: FloatProperty(
        name="Abbe Number",
        description="Dispersion of glass: lower splits colours more (crown glass about 60, flint about 35). "
                    "0 = no dispersion",
        default=0.0, min=0.0, soft_max=100.0, max=1000.0)

    @classmethod
    def register(cls):
        bpy.types.Material.whitted = PointerProperty(
            type=cls, name="Whitted Material Settings", description="Whitted settings of this material")

    @classmethod
    def unregister(cls):
        del bpy.types.Material.whitted


def settings_from_scene(scene, view_layer):
    """The tracer.Settings the engine renders scene / view_layer with."""
    from .. import tracer

    whitted = scene.whitted
    render = scene.render
    border = ((render.border_min_x, render.border_min_y, render.border_max_x, render.border_max_y)
              if render.use_border else (0.0, 0.0, 1.0, 1.0))
    return tracer.Settings(
        samples=whitted.samples,
        max_depth=whitted.max_depth,
        min_contribution=whitted.min_contribution,
        roulette=whitted.roulette,
        fresnel=whitted.fresnel,
        shadows=whitted.shadows,
        filter_width=whitted.filter_width,
        threads=whitted.threads,
        tile_size=whitted.tile_size,
        light_samples=whitted.light_samples,
        env_samples=whitted.env_samples,
        glossy_samples=whitted.glossy_samples,
        adaptive_threshold=whitted.adaptive_threshold,
        adaptive_samples=whitted.adaptive_samples,
        depth_pass=bool(view_layer.use_pass_z),
        normal_pass=bool(view_layer.use_pass_normal),
        film_transparent=bool(render.film_transparent),
        border=border,
        bump_shadowing=compat.bump_shadowing(),
    )


classes = (WhittedComparison, WhittedRenderSettings, WhittedMaterialSettings)
