"""Cycles' bump shadowing on diffuse light: a surface whose Normal Map or Bump moved its normal off the smooth
one takes a light by the moved normal's cosine times GGX's Smith masking G1(|cos| to the smooth normal) at
alpha^2 = tan^2(theta_d) / 8 (theta_d: how far the normal moved), and nothing from a light behind the smooth
surface, however the moved normal faces it."""
import numpy as np
import pytest

from tracer import Lights, Materials, Scene, Settings, World, light_row, material_row, render
from tracer.programs import ProgramBuilder
from tracer.scene import ORTHOGRAPHIC, SceneError
from tracer.shapes import look_at, merge, quad


def bumped_floor(normal, sun_direction, bump_correction=1.0):
    """A white floor z = 0 whose shading normal a program sets to `normal`, under a sun shining along
    sun_direction, seen straight down through one pixel."""
    builder = ProgramBuilder(1)
    program = builder.program(0)
    program.store(program.const(list(normal)), "normal")
    camera = look_at((0.1, 0.2, 0.5), (0.1, 0.2, 0), up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=1e-4,
                     width=1, height=1, clip_start=0.01, clip_end=100)
    return Scene(merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0))), Materials.make([material_row(diffuse_color=(1, 1, 1),
                                                                       bump_correction=bump_correction)]),
                 camera, Lights.make([light_row(kind="SUN", direction=sun_direction, strength=2.0)]),
                 World(color=(0, 0, 0)), programs=builder.build())


def expected(normal, to_light):
    """strength / pi x cos(normal, light) x G1 of GGX at alpha^2 = tan^2(theta_d) / 8, cos_i to +Z."""
    cos_s, cos_i, cos_d = np.dot(normal, to_light), to_light[2], normal[2]
    alpha2 = min(0.125 * (1 / cos_d**2 - 1), 1.0)
    lam = 0.5 * (np.sqrt(1 + alpha2 * (1 / cos_i**2 - 1)) - 1)
    return 2.0 / np.pi * max(cos_s, 0) / (1 + lam)


def unit(v):
    return np.asarray(v, float) / np.linalg.norm(v)


@pytest.mark.parametrize("tilt, elevation", [(20, 60), (35, 15), (35, 5), (60, 10), (10, 30)])
def test_grazing_light_on_a_bumped_surface_is_softened_by_ggx_masking(tilt, elevation):
    # the normal tilted towards the sun by `tilt` degrees; the sun `elevation` degrees above the floor. Without
    # the term the floor takes strength / pi x cos(normal, light): at 35 / 5 degrees 0.372 instead of 0.183
    t, e = np.radians(tilt), np.radians(elevation)
    normal = (np.sin(t), 0.0, np.cos(t))
    to_light = unit((np.cos(e), 0.0, np.sin(e)))
    value = render(bumped_floor(normal, -to_light), Settings(samples=1, min_contribution=0)).combined[0, 0, 0]
    assert value == pytest.approx(expected(normal, to_light), rel=1e-4)
    assert value < 2.0 / np.pi * np.dot(normal, to_light) * (1 - 1e-3)


def test_a_light_behind_the_smooth_surface_gives_nothing_to_a_normal_that_faces_it():
    # the normal tilted 40 degrees towards +X faces a sun 10 degrees below the floor's horizon
    t, e = np.radians(40), np.radians(-10)
    normal = (np.sin(t), 0.0, np.cos(t))
    to_light = unit((np.cos(e), 0.0, np.sin(e)))
    assert np.dot(normal, to_light) > 0.4
    value = render(bumped_floor(normal, -to_light), Settings(samples=1, min_contribution=0)).combined[0, 0, 0]
    assert value == 0.0


def test_an_unmoved_normal_takes_lambert_exactly():
    to_light = unit((1.0, 0.0, 0.2))
    value = render(bumped_floor((0.0, 0.0, 1.0), -to_light), Settings(samples=1, min_contribution=0)).combined[0, 0, 0]
    assert value == pytest.approx(2.0 / np.pi * to_light[2], rel=1e-5)


def expected_cubic(normal, to_light):
    """strength / pi x cos(normal, light) x Chiang et al.'s cubic g + g^2 - g^3, g = cos_i / (cos_s cos_d)."""
    cos_s, cos_i, cos_d = np.dot(normal, to_light), to_light[2], normal[2]
    g = min(max(cos_i / (cos_s * cos_d), 0.0), 1.0)
    return 2.0 / np.pi * max(cos_s, 0) * (g + g * g - g ** 3)


@pytest.mark.parametrize("tilt, elevation", [(20, 60), (35, 15), (35, 5), (60, 10), (40, -10)])
def test_the_cubic_term_of_blender_4_2_to_4_4(tilt, elevation, tmp_path):
    # Settings.bump_shadowing CUBIC (what the add-on exports from Blender 4.2-4.4): at 35 / 5 degrees 0.0771 where
    # the microfacet term gives 0.205 and the plain cosine 0.409; a sun below the horizon still gives 0. The
    # setting survives the .npz.
    t, e = np.radians(tilt), np.radians(elevation)
    normal = (np.sin(t), 0.0, np.cos(t))
    to_light = unit((np.cos(e), 0.0, np.sin(e)))
    scene = bumped_floor(normal, -to_light)
    scene.settings = Settings(samples=1, min_contribution=0, bump_shadowing="cubic")
    scene.save(tmp_path / "cubic.npz")
    loaded = Scene.load(tmp_path / "cubic.npz")
    assert loaded.settings.bump_shadowing == "CUBIC"
    value = render(loaded, loaded.settings).combined[0, 0, 0]
    assert value == pytest.approx(expected_cubic(normal, to_light), rel=1e-4, abs=1e-7)
    if elevation > 0:
        assert abs(value - expected(normal, to_light)) > 1e-3 * value


def test_an_unknown_bump_shadowing_is_an_error():
    with pytest.raises(SceneError, match="bump_shadowing"):
        Settings(bump_shadowing="SMOOTH")


@pytest.mark.parametrize("tilt, elevation", [(35, 5), (60, 10), (40, -10)])
def test_without_bump_map_correction_the_mapped_normal_takes_the_plain_cosine(tilt, elevation):
    # Material > Settings > Bump Map Correction off: Cycles renders the plain cosine of the mapped normal (measured
    # in Blender 4.2 and 5.0 at 35 / 5 degrees: 1.000 of it with the correction off, 0.188 / 0.50 on); light from
    # below the floor still gives nothing
    t, e = np.radians(tilt), np.radians(elevation)
    normal = (np.sin(t), 0.0, np.cos(t))
    to_light = unit((np.cos(e), 0.0, np.sin(e)))
    value = render(bumped_floor(normal, -to_light, bump_correction=0.0),
                   Settings(samples=1, min_contribution=0)).combined[0, 0, 0]
    plain = 2.0 / np.pi * np.dot(normal, to_light) if elevation > 0 else 0.0
    assert value == pytest.approx(plain, rel=1e-5, abs=1e-7)
