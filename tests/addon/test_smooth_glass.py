"""Sharp glass with plain Shade Smooth (not by angle) against Cycles, through the installed zip.

A cylinder shaded with bpy.ops.object.shade_smooth() has smooth vertex normals on its flat caps too: the cap's
corners are the rim vertices, whose normals average the side and the cap, so the cap's shading normals tilt
about 45 degrees outwards and the side's tilt near the rims. Cycles raises such a normal until the mirror
direction is above the facet (ensure_valid_specular_reflection, its material's Bump Map Correction being on by
default) and does not follow a refracted direction on the viewer's side of the facet; Whitted does the same
(tests/tracer/test_shading_normals.py checks the rules one by one).
"""
import pathlib
import sys

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "out" / "test-artifacts"
sys.path.insert(0, str(REPO / "scripts" / "compare"))

WIDTH, HEIGHT = 160, 90
# The lower left of the cylinder (top-down image rows and columns), where the area light is seen through the
# glass by refraction rays that pass the tilted normals near the bottom rim.
REGION = (slice(55, 74), slice(30, 41))


def _luminance(rgb):
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _plain_smooth_glass_cylinder():
    """A glass cylinder (IOR 1.5, sharp) with plain Shade Smooth on a dark floor under a 1.6 x 0.4 m
    rectangular area light, 160 x 90."""
    import bpy
    import scenes

    scene = scenes._new_scene(WIDTH, HEIGHT)
    scenes.floor(scenes.diffuse("Slate", (0.12, 0.12, 0.13)), size=14.0)
    bpy.ops.mesh.primitive_cylinder_add(vertices=128, radius=0.6, depth=1.8, location=(-0.8, 0.2, 0.91))
    cylinder = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    cylinder.data.materials.append(scenes.glass("Cylinder Glass", ior=1.5))
    scenes.light(scene, "AREA", (-2.2, -2.4, 2.2), 300.0, target=(-0.8, 0.2, 0.91), shape="RECTANGLE", size=1.6,
                 size_y=0.4)
    scenes.world_color(scene, (0.03, 0.03, 0.03))
    scenes.camera(scene, (0.4, -6.0, 1.6), (0.1, 0, 0.8), lens=45.0)
    return scene


def _write_strip(images, path):
    import report
    difference = np.abs(images[0] - images[1])
    heat = np.clip(difference / max(float(difference.max()), 1e-6) * 4.0, 0.0, 1.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    report.write_strip([images[0], images[1], (heat, True)], ["Whitted", "Cycles 1024", "|difference| x 4"], path)
    return path


def test_plain_smooth_glass_cylinder_shows_the_area_light_as_cycles_does(whitted, tmp_path):
    # The light in the region is the area light seen by refraction rays: hidden from them by its Ray
    # Visibility, the region sums to about 18 in both engines; with Shade Smooth by Angle both give 16.
    # Whitted at 8 x 8 camera samples: at its default 4 x 4 (adaptive 8 x 8) the light's thin image along the
    # rim falls between the samples of a few pixels that the adaptive pass then does not refine (region 229,
    # frame 0.0976): anti-aliasing, not shading; 6 x 6 and more give 273-278.
    # Measured against Cycles 1024 (region 269.7, frame mean 0.10063; Cycles 4096: 266.9, 0.10083):
    #   before Whitted raised smooth normals and dropped wrong-side refraction: region 123.0 (0.456), frame
    #   mean 0.09102 (0.904); now region 275.7 (1.022), frame mean 0.10135 (1.007).
    import bpy
    import engines

    scene = _plain_smooth_glass_cylinder()
    engines.use_cycles(scene, 1024)
    engines.render_exr(bpy, scene, tmp_path / "cycles.exr")
    engines.use_whitted(scene)
    scene.whitted.samples = 8
    engines.render_exr(bpy, scene, tmp_path / "whitted.exr")
    reference, image = (engines.read_exr(tmp_path / f"{name}.exr") for name in ("cycles", "whitted"))

    region, region_reference = _luminance(image)[REGION].sum(), _luminance(reference)[REGION].sum()
    frame, frame_reference = _luminance(image).mean(), _luminance(reference).mean()
    message = (f"region light Whitted {region:.1f}, Cycles {region_reference:.1f} "
               f"(ratio {region / region_reference:.3f}); frame mean Whitted {frame:.5f}, "
               f"Cycles {frame_reference:.5f} (ratio {frame / frame_reference:.4f})")
    print(message)
    if not (region / region_reference == pytest.approx(1.0, abs=0.08)
            and frame / frame_reference == pytest.approx(1.0, abs=0.015)):
        path = _write_strip([image, reference], ARTIFACTS / "smooth-glass-cylinder.png")
        pytest.fail(f"{message}; allowed: region within 8 %, frame within 1.5 %; images: {path}")
