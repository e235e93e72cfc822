"""Whitted against Cycles on small versions of `make compare`'s parity scenes, through the installed zip.

Each scene (scripts/compare/scenes.py, 96 x 64 pixels) is rendered in the test by Cycles set to Whitted's light
paths at 1024 samples (the reference) and 64 samples (another seed), and by WHITTED at its default settings.
Images are compared as `make compare` does: scene-linear EXR, clipped and sRGB-encoded, FLIP (LDR) and PSNR.
On failure the three images and the FLIP heatmap are written to out/test-artifacts/.
"""
import pathlib
import sys

import numpy as np
import pytest

import blender_versions

REPO = pathlib.Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "out" / "test-artifacts"
sys.path.insert(0, str(REPO / "scripts" / "compare"))

WIDTH, HEIGHT = 96, 64
REFERENCE_SAMPLES, LOW_SAMPLES = 1024, 64

# scene: (largest FLIP(Whitted, Cycles 1024), smallest PSNR in dB), measured with margin (see the numbers in
# the failure message when they move).
# Measured with the defaults of 4 x 4 camera samples, 16 world samples, 8 x 8 adaptive (FLIP / PSNR):
# 0.0083 / 44.0 dB, 0.0061 / 47.6 dB, 0.0253 / 37.4 dB (at 3 x 3 samples: 0.0106, 0.0071, 0.0276); the
# limits leave about 40 % of FLIP as margin.
THRESHOLDS = {
    "glass_sphere_checker": (0.012, 40.0),
    "metal_glass_sun_point": (0.009, 44.0),
    "textured_floor_spot_area": (0.035, 34.0),
}


class Renders:
    """The three renders of each scene, made once per test session."""

    def __init__(self, folder):
        self.folder = folder
        self.images = {}

    def get(self, name):
        if name not in self.images:
            import bpy
            import engines
            import metrics
            import scenes

            scene = scenes.build(name, WIDTH, HEIGHT, self.folder / "assets")
            images = {}
            for label, samples, seed in (("reference", REFERENCE_SAMPLES, 0), ("cycles64", LOW_SAMPLES, 1)):
                engines.use_cycles(scene, samples, seed=seed)
                engines.render_exr(bpy, scene, self.folder / f"{name}-{label}.exr")
                images[label] = engines.read_exr(self.folder / f"{name}-{label}.exr")
            engines.use_whitted(scene)
            engines.render_exr(bpy, scene, self.folder / f"{name}-whitted.exr")
            images["whitted"] = engines.read_exr(self.folder / f"{name}-whitted.exr")
            flip_whitted, heatmap = metrics.flip(images["reference"], images["whitted"])
            images.update(
                flip_whitted=flip_whitted, heatmap=heatmap,
                flip_low=metrics.flip(images["reference"], images["cycles64"])[0],
                psnr_whitted=metrics.psnr(images["reference"], images["whitted"]),
                psnr_low=metrics.psnr(images["reference"], images["cycles64"]),
                brightness=metrics.mean_ratio(images["reference"], images["whitted"]))
            self.images[name] = images
        return self.images[name]


@pytest.fixture(scope="session")
def renders(whitted, tmp_path_factory):
    return Renders(tmp_path_factory.mktemp("parity"))


def numbers(name, images):
    return (f"{name}: FLIP(Whitted, Cycles {REFERENCE_SAMPLES}) = {images['flip_whitted']:.4f}, "
            f"FLIP(Cycles {LOW_SAMPLES}, Cycles {REFERENCE_SAMPLES}) = {images['flip_low']:.4f}, "
            f"PSNR Whitted {images['psnr_whitted']:.2f} dB, Cycles {LOW_SAMPLES} {images['psnr_low']:.2f} dB, "
            f"brightness Whitted / Cycles {images['brightness']:.3f}")


def write_artifacts(name, images):
    import report
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"parity-{name}.png"
    report.write_strip([images["whitted"], images["reference"], images["cycles64"], (images["heatmap"], True)],
                       ["Whitted", f"Cycles {REFERENCE_SAMPLES}", f"Cycles {LOW_SAMPLES}", "FLIP"], path)
    return path


@pytest.mark.parametrize("name", sorted(THRESHOLDS))
def test_whitted_matches_cycles(renders, name):
    images = renders.get(name)
    flip_max, psnr_min = THRESHOLDS[name]
    print(numbers(name, images))
    if images["flip_whitted"] > flip_max or images["psnr_whitted"] < psnr_min:
        path = write_artifacts(name, images)
        pytest.fail(f"{numbers(name, images)}; allowed FLIP <= {flip_max}, PSNR >= {psnr_min} dB; images: {path}")


# Scenes where Whitted at its defaults is not yet closer to the reference than Cycles at 64 samples, on the
# Blenders where that was measured: strict xfail there, with the numbers, so the test starts failing (XPASS)
# once it holds. textured_floor_spot_area at this small size (the tiles' lines thinner than a pixel
# everywhere): Whitted 0.0197-0.0198 on all three Blenders since the pixels beside edges are refined (0.0268
# before); Cycles 64's own error is 0.0190 with Cycles 4.2 and 5.3, 0.0208 with 5.0 (met there). At make
# compare's 480 x 270 it is met: 0.0099 vs 0.0113.
TARGET_NOT_MET = {
    "textured_floor_spot_area": (
        blender_versions.VERSION[:2] in ((4, 2), (5, 3)),
        "measured FLIP Whitted 0.0197 vs Cycles 64 0.0190 (PSNR 39.76 vs 39.66 dB) on Blender 4.2 and 5.3: "
        "anti-aliasing noise on the tiles' sub-pixel lines"),
}


@pytest.mark.parametrize("name", [
    pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=TARGET_NOT_MET[name][1]))
    if TARGET_NOT_MET.get(name, (False,))[0] else name for name in sorted(THRESHOLDS)])
def test_whitted_is_closer_to_cycles_than_cycles_64(renders, name):
    images = renders.get(name)
    if images["flip_whitted"] > images["flip_low"]:
        path = write_artifacts(name, images)
        pytest.fail(f"{numbers(name, images)}; images: {path}")


# -- Cycles' closure selection on diffuse-and-glossy surfaces -------------------------------------------

def _wall_scene(lighting):
    """A rough Principled floor (red base under its specular layer, roughness 0.4) before a white wall,
    64 x 48, lit three ways: "sunlit", the wall lit by a low sun from the camera's side in a black world
    (the floor gets little direct light); "sky", a blue sky and no light; "emitting", the wall an Emission
    shader in a black world."""
    import bpy
    import scenes

    scene = scenes._new_scene(64, 48)

    def principled(nodes, links):
        node = nodes.new("ShaderNodeBsdfPrincipled")
        node.inputs["Base Color"].default_value = (0.8, 0.25, 0.1, 1)
        node.inputs["Roughness"].default_value = 0.4
        return node

    def emission(nodes, links):
        node = nodes.new("ShaderNodeEmission")
        node.inputs["Strength"].default_value = 1.0
        return node

    scenes.floor(scenes._material("Floor", principled), size=10.0)
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0, 1.5, 1.0), rotation=(1.5708, 0, 0))
    wall = bpy.context.active_object
    wall.scale = (4.0, 2.0, 1.0)
    wall.data.materials.append(scenes._material("Panel", emission) if lighting == "emitting"
                               else scenes.diffuse("Wall", (0.8, 0.8, 0.8)))
    if lighting == "sky":
        scenes.world_color(scene, (0.3, 0.5, 0.9))
    else:
        if lighting == "sunlit":
            scenes.light(scene, "SUN", (0, -5, 1), 3.0, target=(0, 0, 0.8))
        scenes.world_color(scene, (0, 0, 0))
    scenes.camera(scene, (0, -4, 1.0), (0, 0.5, 0.3), lens=35.0)
    return scene


@pytest.mark.parametrize("lighting", ["sunlit", "sky", "emitting"])
def test_a_rough_layered_floor_before_a_wall_matches_cycles(whitted, tmp_path, monkeypatch, lighting):
    # With Diffuse Bounces 0, Cycles picks one closure per bounce: the floor's light from the sunlit wall
    # comes only through glossy-picked bounces, weighted by p_g pdf_g / (p_g pdf_g + p_d pdf_d) and carrying
    # the diffuse BSDF too (bsdf.closure_cut); the sky the glossy rays reach is direct light, all of it (the
    # rays' escape weight); an emitting wall is a light to the floor's diffuse base and, by multiple importance
    # sampling with its glossy rays, to its specular layer (the emitters' shadow rays and probes). Each part
    # is switched off through integrator.TECHNIQUES. The floor in the lower half of the frame is compared channel by channel
    # with Cycles at 1024 samples. Measured: within 0.3 % in all three. Without the part
    # under test the floor is off by up to 6.5 % (sunlit: no cut), 5.1 % (sky: the sky's light cut too),
    # 46 % (emitting: no shadow rays to the panel, only the glossy rays' weighted share of it).
    import bpy
    import engines
    import importlib

    integrator = importlib.import_module("bl_ext.user_default.whitted.tracer.integrator")
    scene = _wall_scene(lighting)

    def floor_mean(name):
        engines.render_exr(bpy, scene, tmp_path / f"{name}.exr")
        return engines.read_exr(tmp_path / f"{name}.exr")[24:, :, :3].mean(axis=(0, 1))

    engines.use_cycles(scene, 1024)
    reference = floor_mean("cycles")
    engines.use_whitted(scene)
    ratio = floor_mean("whitted") / reference
    with monkeypatch.context() as patch:
        switch = {"sky": "escape_uncut", "sunlit": "closure_cut", "emitting": "emitter_light"}[lighting]
        patch.setitem(integrator.TECHNIQUES, switch, False)
        without = floor_mean("without") / reference
    print(f"{lighting}: Whitted / Cycles {ratio.round(4)}, without the part under test {without.round(4)}")
    np.testing.assert_allclose(ratio, 1.0, atol=0.015)
    assert np.max(np.abs(without - 1.0)) > 0.04


@blender_versions.needs_light_exposure_and_temperature
def test_light_exposure_and_temperature_light_as_in_cycles(whitted, tmp_path):
    # A white-ish diffuse floor under a point light of 100 W at exposure 1 and 3000 K (Blender 4.5+): the
    # frame's mean colour channel by channel against Cycles 256 (measured: within 0.01 %); the light is
    # twice as strong and orange, so a missing factor is 2x or a white image.
    import bpy
    import engines
    import scenes

    scene = scenes._new_scene(32, 32)
    scenes.floor(scenes.diffuse("Floor", (0.8, 0.8, 0.8)), size=10.0)
    light = scenes.light(scene, "POINT", (0, 0, 2), 100.0)
    light.data.exposure, light.data.use_temperature, light.data.temperature = 1.0, True, 3000.0
    scenes.world_color(scene, (0, 0, 0))
    scenes.camera(scene, (0, -0.01, 1.5), (0, 0, 0), lens=50.0)
    means = {}
    for name, use in (("cycles", lambda: engines.use_cycles(scene, 256)), ("whitted", lambda: engines.use_whitted(scene))):
        use()
        engines.render_exr(bpy, scene, tmp_path / f"{name}.exr")
        means[name] = engines.read_exr(tmp_path / f"{name}.exr")[..., :3].mean(axis=(0, 1))
    np.testing.assert_allclose(means["whitted"], means["cycles"], rtol=0.005)
    assert means["cycles"][0] > 5 * means["cycles"][2]      # 3000 K: orange


# -- lights with a size seen in sharp glass and mirrors -------------------------------------------------

def test_lights_with_a_size_appear_in_glass_and_mirror_where_and_as_bright_as_in_cycles(whitted, tmp_path):
    # make compare's glass cylinder and chrome ball beside a tall rectangular area light, with a point light of
    # radius 0.25 (hidden from refraction rays by its Ray Visibility) and a sun 4 degrees across, at 160 x 90.
    # The lights' images are the pixels far brighter than anything lit (linear luminance > 2; 99 % of the
    # frame is below 0.9). Before lamps were seen by reflection and refraction rays Whitted had none of them.
    # Measured against Cycles 1024: 99 bright pixels in Whitted, 105 in Cycles, overlap (intersection over
    # union) 0.81 (the rest are edge pixels at this size); their light 0.983 of Cycles' (the cylinder's
    # 293 / 290, the ball's 1520 / 1553); the rest of the frame 0.995.
    import bpy
    import engines
    import scenes

    scene = scenes.build("glass_cylinder_mirror_sized_lights", 160, 90, tmp_path / "assets")
    engines.use_cycles(scene, 1024)
    engines.render_exr(bpy, scene, tmp_path / "cycles.exr")
    engines.use_whitted(scene)
    engines.render_exr(bpy, scene, tmp_path / "whitted.exr")
    reference, image = (engines.read_exr(tmp_path / f"{name}.exr") for name in ("cycles", "whitted"))

    def luminance(rgb):
        return rgb @ np.array([0.2126, 0.7152, 0.0722])

    bright_reference, bright = luminance(reference) > 2.0, luminance(image) > 2.0
    either = bright_reference | bright
    overlap = (bright_reference & bright).sum() / either.sum()
    light_ratio = luminance(image)[either].sum() / luminance(reference)[either].sum()
    rest = ~either
    rest_ratio = luminance(image)[rest].mean() / luminance(reference)[rest].mean()
    print(f"bright pixels: {bright_reference.sum()} in Cycles, {bright.sum()} in Whitted, overlap {overlap:.3f}; "
          f"their light Whitted / Cycles {light_ratio:.4f}; the rest of the frame {rest_ratio:.4f}")
    assert bright_reference.sum() > 50
    assert overlap > 0.7
    assert light_ratio == pytest.approx(1.0, abs=0.05)
    assert rest_ratio == pytest.approx(1.0, abs=0.015)
