"""Texture lookups: image interpolation and extension modes, Blender's checker, the Mapping transform."""
import numpy as np

from tracer.scene import (COORDS_UV, EXTEND_CLIP, EXTEND_EXTEND, EXTEND_REPEAT, INTERP_CLOSEST, INTERP_LINEAR,
                          Textures, checker_texture, image_texture)
from tracer.textures import checker, sample_textures


def ramp_image():
    """4 x 2 image, rows bottom-up: red = column index, green = row index."""
    image = np.zeros((2, 4, 3), np.float32)
    image[..., 0] = np.arange(4)[None, :]
    image[..., 1] = np.arange(2)[:, None]
    return image


def lookup(entry, s, t):
    textures = Textures.build([entry])
    uv = np.stack([np.asarray(s, float), np.asarray(t, float)], axis=1).astype(np.float32)
    return sample_textures(textures, np.zeros(len(uv), np.int32), uv, np.zeros((len(uv), 3), np.float32))


def test_closest_picks_the_texel_under_the_point():
    rgba = lookup(image_texture(ramp_image(), interpolation=INTERP_CLOSEST), [0.1, 0.3, 0.6, 0.99], [0.2, 0.7, 0.2, 0.9])
    np.testing.assert_array_equal(rgba[:, 0], [0, 1, 2, 3])
    np.testing.assert_array_equal(rgba[:, 1], [0, 1, 0, 1])
    np.testing.assert_array_equal(rgba[:, 3], 1)


def test_linear_interpolates_between_texel_centres():
    # texel centres sit at (i + 0.5) / width: halfway between the first two is u = 0.25
    rgba = lookup(image_texture(ramp_image(), interpolation=INTERP_LINEAR, extension=EXTEND_EXTEND),
                  [0.125, 0.25, 0.3125], [0.25, 0.25, 0.5])
    np.testing.assert_allclose(rgba[:, 0], [0.0, 0.5, 0.75], atol=1e-6)
    np.testing.assert_allclose(rgba[:, 1], [0.0, 0.0, 0.5], atol=1e-6)


def test_repeat_extend_and_clip():
    image = ramp_image()
    s, t = [1.1, -0.2], [0.25, 0.25]
    repeat = lookup(image_texture(image, interpolation=INTERP_CLOSEST, extension=EXTEND_REPEAT), s, t)
    np.testing.assert_array_equal(repeat[:, 0], [0, 3])
    extend = lookup(image_texture(image, interpolation=INTERP_CLOSEST, extension=EXTEND_EXTEND), s, t)
    np.testing.assert_array_equal(extend[:, 0], [3, 0])
    clip = lookup(image_texture(image, interpolation=INTERP_CLOSEST, extension=EXTEND_CLIP), s + [0.6], t + [0.25])
    np.testing.assert_array_equal(clip[:, 3], [0, 0, 1])
    np.testing.assert_array_equal(clip[:2, :3], 0)


def test_checker_phase_matches_cycles():
    """Measured with Cycles 5.0: Checker (scale 4) on UVs of a plane, rows bottom-up, 1 = Color1."""
    cycles = np.array([[0, 0, 1, 1, 0, 0, 1, 1], [0, 0, 1, 1, 0, 0, 1, 1], [1, 1, 0, 0, 1, 1, 0, 0],
                       [1, 1, 0, 0, 1, 1, 0, 0]] * 2)
    centres = (np.arange(8) + 0.5) / 8
    u, v = np.meshgrid(centres, centres)
    coords = np.stack([u.ravel(), v.ravel(), np.zeros(64)], axis=1)
    first = checker(coords, 4.0, (1, 0, 0), (0, 0, 1))[:, 0].reshape(8, 8)
    np.testing.assert_array_equal(first, cycles)


def test_mapping_transforms_coordinates_before_the_lookup():
    mapping = np.array([[2, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0]], np.float32)  # scale u by 2, then shift
    rgba = lookup(image_texture(ramp_image(), interpolation=INTERP_CLOSEST, mapping=mapping), [0.1], [0.2])
    assert rgba[0, 0] == 2  # 0.1 * 2 + 0.5 = 0.7 -> column 2
    # (0.3, 0.2) maps to (1.1, 0.2): the next check along u, Color1 instead of Color2
    mapped = checker_texture((1, 1, 1), (0, 0, 0), scale=1.0, coordinates=COORDS_UV, mapping=mapping)
    plain = checker_texture((1, 1, 1), (0, 0, 0), scale=1.0, coordinates=COORDS_UV)
    assert lookup(mapped, [0.3], [0.2])[0, 0] == 1 and lookup(plain, [0.3], [0.2])[0, 0] == 0
