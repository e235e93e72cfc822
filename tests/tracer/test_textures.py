"""Texture lookups: image interpolation and extension modes, Blender's checker, the Mapping transform,
sRGB images decoded after interpolation."""
import io
import json

import numba
import numpy as np
import pytest

from tracer import Materials, Mesh, Scene, World, material_row
from tracer.scene import (COORDS_UV, EXTEND_CLIP, EXTEND_EXTEND, EXTEND_REPEAT, INTERP_CLOSEST, INTERP_LINEAR,
                          Textures, checker_texture, image_texture)
from tracer import textures, vector
from tracer.shapes import look_at
from tracer.textures import (EnvironmentSampler, checker, decode_srgb, encode_srgb,
                             equirectangular_uv, sample_textures, world_average,
                             world_radiance, world_uv)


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


# -- sRGB images: interpolated encoded, decoded after (Cycles) ------------------------------------

def test_srgb_curve_is_the_standard_one_extended_and_sign_symmetric():
    linear = np.array([0.0, 0.002, 0.0031308, 0.18, 0.5, 1.0, 1.8, 40.0, -0.18, -1.8])
    encoded = encode_srgb(linear)
    # IEC 61966-2-1 below 1; above it the same power law (1.8 -> 1.2928)
    np.testing.assert_allclose(encoded[:6], [0, 0.025840, 0.040449, 0.461356, 0.735357, 1.0], atol=2e-6)
    assert encoded[6] == pytest.approx(1.055 * 1.8 ** (1 / 2.4) - 0.055, rel=1e-6)
    np.testing.assert_array_equal(encoded[8:], -encoded[[3, 6]])
    np.testing.assert_allclose(decode_srgb(encoded), linear, rtol=1e-6, atol=1e-9)
    assert decode_srgb(128 / 255) == pytest.approx(0.21586, abs=1e-5)


def two_texel_image(first, second):
    """1 x 2 image, RGB (first, first / 2, first / 4) and (second, ...) in linear values, alpha 0.25 / 0.75."""
    image = np.zeros((1, 2, 4), np.float32)
    for column, value in enumerate((first, second)):
        image[0, column, :3] = (value, value / 2, value / 4)
    image[0, :, 3] = (0.25, 0.75)
    return image


def test_srgb_image_is_decoded_after_bilinear_interpolation():
    linear = two_texel_image(1.8, 0.18)
    encoded = linear.copy()
    encoded[..., :3] = encode_srgb(linear[..., :3])
    s = np.array([0.3, 0.5, 0.6, 0.7])                      # texel centres at s = 0.25 and 0.75
    weight = ((s - 0.25) * 2)[:, None]                      # the second texel's share
    srgb = lookup(image_texture(encoded, interpolation=INTERP_LINEAR, extension=EXTEND_EXTEND, srgb=True),
                  s, np.full(4, 0.5))
    plain = lookup(image_texture(linear, interpolation=INTERP_LINEAR, extension=EXTEND_EXTEND), s, np.full(4, 0.5))
    expected = decode_srgb((1 - weight) * encoded[0, 0, :3] + weight * encoded[0, 1, :3])
    np.testing.assert_allclose(srgb[:, :3], expected, rtol=1e-6)
    # midway red is 0.7428, not the linear lerp's 0.99 (in make compare's sky Cycles gives 0.915 at a 0.40
    # share of 0.18, where this gives 0.910 and the linear lerp 1.15)
    assert srgb[1, 0] == pytest.approx(0.7428, abs=1e-4) and plain[1, 0] == pytest.approx(0.99, abs=1e-6)
    np.testing.assert_allclose(srgb[:, 3], plain[:, 3], atol=1e-7)   # alpha is linear either way
    assert np.all(np.abs(srgb[:, :3] - plain[:, :3]) > 0.01)


def test_srgb_image_closest_returns_the_decoded_texel():
    linear = ramp_image() / 3 + 0.01
    encoded = encode_srgb(linear)
    s, t = [0.1, 0.3, 0.6, 0.99], [0.2, 0.7, 0.2, 0.9]
    srgb = lookup(image_texture(encoded, interpolation=INTERP_CLOSEST, srgb=True), s, t)
    plain = lookup(image_texture(linear, interpolation=INTERP_CLOSEST), s, t)
    np.testing.assert_allclose(srgb, plain, rtol=1e-6)


def test_textures_srgb_defaults_to_linear():
    textures = Textures.build([image_texture(ramp_image()), checker_texture((1, 1, 1), (0, 0, 0)),
                               image_texture(ramp_image(), srgb=True)])
    assert textures.srgb.dtype == np.int32 and textures.srgb.tolist() == [0, 0, 1]
    assert Textures.empty().srgb.shape == (0,)


def srgb_world(image, **kwargs):
    encoded = encode_srgb(image)
    return World(image=encoded, image_srgb=True, **kwargs), World(image=image, **kwargs)


def test_world_image_srgb_is_decoded_after_interpolation():
    image = np.zeros((2, 4, 3), np.float32)
    image[:, 0::2] = (1.8, 0.9, 0.45)
    image[:, 1::2] = (0.18, 0.09, 0.045)
    srgb, plain = srgb_world(image, strength=2.0)
    u = np.array([0.125, 0.25, 0.3125])                     # texel centre, midway, a quarter of the way on
    phi = (0.5 - u) * 2 * np.pi                             # on the horizon (v = 0.5)
    directions = np.stack([np.cos(phi), np.sin(phi), np.zeros(3)], axis=1)
    weight = ((u - 0.125) * 4)[:, None]
    expected = 2.0 * decode_srgb((1 - weight) * srgb.image[0, 0] + weight * srgb.image[0, 1])
    np.testing.assert_allclose(world_radiance(srgb, directions), expected, rtol=1e-5)
    np.testing.assert_allclose(world_radiance(srgb, directions[:1]), 2.0 * image[0, 0][None], rtol=1e-5)
    assert world_radiance(plain, directions[1:2])[0, 0] == pytest.approx(2.0 * 0.99, rel=1e-5)
    assert world_radiance(srgb, directions[1:2])[0, 0] == pytest.approx(2.0 * 0.7428, abs=2e-4)


def test_world_average_and_environment_sampler_see_linear_values():
    rng = np.random.default_rng(5)
    image = (rng.random((8, 16, 3)) ** 3 * 4).astype(np.float32)
    image[5, 3] = 50.0
    srgb, plain = srgb_world(image)
    np.testing.assert_allclose(world_average(srgb), world_average(plain), rtol=1e-5)
    sampled, reference = EnvironmentSampler(srgb), EnvironmentSampler(plain)
    np.testing.assert_allclose(sampled.texel_probability, reference.texel_probability, rtol=1e-5)
    samples = rng.random((64, 2))
    np.testing.assert_allclose(sampled.sample(samples)[1], reference.sample(samples)[1], rtol=1e-5)


def _map_sampler(image, map_resolution):
    return EnvironmentSampler(World(image=image, map_resolution=map_resolution))


def test_a_wide_world_image_is_sampled_through_cells_of_its_texels():
    """An image wider than its Map Resolution: 40 x 20 texels on a map at most 16 wide is 14 x 7 cells of 3 x 3
    (the last column of cells 1 texel wide, the last row 2 high). A cell is drawn by the sum of its texels'
    weights and a direction inside it uniformly: the density integrates to one over the sphere, the samples'
    own densities are the sampler's pdf, and each cell gets its share of the samples."""
    rng = np.random.default_rng(11)
    image = (0.5 + rng.random((20, 40, 3))).astype(np.float32)
    image[12, 7] = 60.0
    sampler = _map_sampler(image, 16)
    assert (sampler.step, sampler.map_width, sampler.map_height) == (3, 14, 7)
    assert sampler.column_cdf.shape == (7, 15) and sampler.texel_density.shape == (98,)
    # the density over a fine grid of directions (20 x 20 points per texel) sums to one: Omega = 2 pi^2 cos du dv
    u, v = np.meshgrid((np.arange(800) + 0.5) / 800, (np.arange(400) + 0.5) / 400)
    elevation = (v - 0.5) * np.pi
    directions = np.stack([np.cos(elevation) * np.cos((0.5 - u) * 2 * np.pi),
                           np.cos(elevation) * np.sin((0.5 - u) * 2 * np.pi), np.sin(elevation)], axis=-1)
    density = sampler.pdf(directions.reshape(-1, 3), (u.ravel(), v.ravel())).reshape(u.shape)
    total = np.sum(density * 2 * np.pi ** 2 * np.cos(elevation)) / (800 * 400)
    assert total == pytest.approx(1.0, abs=1e-4)
    # the samples: their pdf is the sampler's, and they fall into cells as often as the cells' probabilities say
    directions, u, v = sampler.sample_uv(rng.random((400_000, 2)))
    pdf = sampler.pdf(directions, (u, v))
    assert np.mean(np.abs(pdf / sampler.pdf(directions) - 1) < 1e-4) > 0.9999
    column = np.minimum((u * 40).astype(int) // 3, 13)
    row = np.minimum((v * 20).astype(int) // 3, 6)
    counts = np.bincount(row * 14 + column, minlength=98) / len(u)
    probability = sampler.texel_probability.ravel()
    assert np.abs(counts - probability).max() < 4 * np.sqrt(probability.max() / len(u))
    # inside a cell, uniform: the cell of the bright texel (columns 6-8, rows 12-14) is drawn all over
    inside = (column == 2) & (row == 4)
    texels = np.bincount(((v[inside] * 20).astype(int) - 12) * 3 + (u[inside] * 40).astype(int) - 6, minlength=9)
    assert texels.min() > 0.9 * texels.mean() and texels.max() < 1.1 * texels.mean()
    # the cells' probabilities are the sums of their texels' at full resolution (up to the floor that keeps
    # every direction possible: 1e-3 of the mean, per texel there and per cell here)
    full = _map_sampler(image, 0)
    assert (full.step, full.map_width, full.map_height) == (1, 40, 20)
    cells = np.pad(full.texel_probability, ((0, 1), (0, 2))).reshape(7, 3, 14, 3).sum(axis=(1, 3))
    np.testing.assert_allclose(sampler.texel_probability, cells, rtol=1e-3, atol=1e-3 / cells.size)


def test_the_world_maps_cell_weights_are_the_spread_luminance_times_cos_summed_over_each_cell():
    """textures._cell_weights (a kernel) against the definition in numpy: each texel's luminance, the largest
    of the 3 x 3 around it (wrapping around horizontally, nothing beyond the poles, at least 0), times the
    cosine of its row's elevation, summed over each cell of step x step texels."""
    rng = np.random.default_rng(12)
    image = ((rng.random((50, 96, 3)) - 0.1) ** 3 * 9).astype(np.float32)
    height, width = image.shape[:2]
    texels = image.astype(np.float64)
    luminance = np.maximum(texels[..., 0] * 0.2126 + texels[..., 1] * 0.7152 + texels[..., 2] * 0.0722, 0)
    spread = np.maximum(luminance, np.maximum(np.roll(luminance, 1, axis=1), np.roll(luminance, -1, axis=1)))
    rows = spread.copy()
    rows[1:] = np.maximum(rows[1:], spread[:-1])
    rows[:-1] = np.maximum(rows[:-1], spread[1:])
    cos = np.cos(((np.arange(height) + 0.5) / height - 0.5) * np.pi)
    expected = rows * cos[:, None]
    for step in (1, 3, 7):
        cells = -(-height // step), -(-width // step)
        weight = np.empty(cells)
        textures._cell_weights(image, cos, step, np.empty((4, width)), weight)
        padded = np.zeros((cells[0] * step, cells[1] * step))
        padded[:height, :width] = expected
        summed = padded.reshape(cells[0], step, cells[1], step).sum(axis=(1, 3))
        if step == 1:
            np.testing.assert_array_equal(weight, expected)
        else:
            np.testing.assert_allclose(weight, summed, rtol=1e-12)


def test_an_automatic_map_has_a_cell_per_texel_and_keeps_a_small_sun_less_noisy():
    """Map Resolution 0 (Cycles' Automatic) gives every texel its own cell, whatever the image's width; a
    Manual resolution at least the image's width does the same. Under a sun of 2 x 2 texels in a 256-wide image,
    cells of 4 x 4 texels (Manual 64) draw most of the sun's cell off the sun: the irradiance of a plane, each
    estimate from 16 rays drawn by the map, varies more than through the texels (variance x 1.4 and more)."""
    rng = np.random.default_rng(21)
    image = np.full((128, 256, 3), 0.3, np.float32) * (0.7 + 0.6 * rng.random((128, 256, 1))).astype(np.float32)
    image[:64] *= 0.2                       # a darker ground
    image[90:92, 77:79] = 3000.0            # the sun, 2 x 2 texels about 37 degrees up
    normal = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
    spreads = {}
    for resolution in (0, 256, 64):
        world = World(image=image, map_resolution=resolution)
        sampler = EnvironmentSampler(world)
        assert sampler.step == (1 if resolution != 64 else 4)
        directions, pdf = sampler.sample(rng.random((320_000, 2)))
        estimates = (world_radiance(world, directions)[:, 1] * np.maximum(directions @ normal, 0) / pdf).reshape(-1, 16)
        means = estimates.mean(axis=1)
        spreads[resolution] = (means.mean(), means.std())
    # the same irradiance (within the noise of 20,000 estimates), unbiased either way
    assert spreads[64][0] == pytest.approx(spreads[0][0], rel=0.02)
    assert (spreads[64][1] / spreads[0][1]) ** 2 > 1.4
    assert spreads[256][1] == pytest.approx(spreads[0][1], rel=0.05)


def test_scene_files_written_before_the_srgb_fields_still_load(tmp_path):
    mesh = Mesh(np.zeros((3, 3)), [[0, 1, 2]], np.tile(np.eye(3)[2], (1, 3, 1)), [0],
                uvs=np.zeros((1, 3, 2)))
    scene = Scene(mesh, Materials.make([material_row()]), look_at((0, 0, 5), (0, 0, 0)),
                  world=World(image=np.full((2, 4, 3), 0.5, np.float32), image_srgb=True),
                  textures=Textures.build([image_texture(ramp_image(), srgb=True)]))
    path = tmp_path / "new.npz"
    scene.save(path)
    loaded = Scene.load(path)
    assert loaded.textures.srgb.tolist() == [1] and loaded.world.image_srgb is True
    # the same file as the format was before: no textures.srgb array, no world.image_srgb in the header
    with np.load(path) as archive:
        arrays = {key: archive[key] for key in archive.files if key != "textures.srgb"}
    header = json.loads(arrays["header"].tobytes().decode())
    del header["world"]["image_srgb"]
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    old = tmp_path / "old.npz"
    with io.open(old, "wb") as stream:
        np.savez_compressed(stream, **arrays)
    loaded = Scene.load(old)
    assert loaded.textures.srgb.tolist() == [0] and loaded.world.image_srgb is False
    np.testing.assert_array_equal(loaded.textures.texels, scene.textures.texels)


def test_directions_drawn_from_the_world_image_keep_their_image_coordinates():
    """sample_uv's u, v are where world_uv maps its directions (to float32 precision), also with a Mapping
    rotation, and pdf() at those u, v is pdf() of the directions."""
    rng = np.random.default_rng(4)
    image = (rng.random((16, 32, 3)) ** 4 * 3).astype(np.float32)
    angle = 0.7
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    world = World(image=image, rotation=rotation.astype(np.float32))
    sampler = EnvironmentSampler(world)
    directions, u, v = sampler.sample_uv(rng.random((5000, 2)).astype(np.float32))
    mapped_u, mapped_v = world_uv(world, directions)
    wrap = np.abs(mapped_u - u)
    assert np.minimum(wrap, 1 - wrap).max() < 1e-5 and np.abs(mapped_v - v).max() < 1e-5
    np.testing.assert_allclose(sampler.pdf(directions, (u, v)), sampler.pdf(directions), rtol=1e-3)
    # float32 mapping against float64 arithmetic on the same directions
    d = directions.astype(np.float64) @ rotation.T
    exact_u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi)
    exact_v = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])) / np.pi + 0.5
    assert np.abs(equirectangular_uv(d)[1] - exact_v).max() < 1e-6
    wrap = np.abs(mapped_u - exact_u)
    assert np.minimum(wrap, 1 - wrap).max() < 1e-6


@numba.njit
def _decode_each(values, out):
    for i in range(len(values)):
        out[i] = textures.decode_srgb1(values[i])


@numba.njit
def _angle_each(y, x, out):
    for i in range(len(x)):
        out[i] = vector.angle(y[i], x[i])


def test_the_kernels_srgb_decode_and_atan2_follow_the_exact_functions():
    # decode_srgb1 interpolates the power law in a table between 0.04045 and 1 (the power beyond, the line
    # below): within 2e-9 of the formula in float64, signs kept
    values = np.concatenate([np.linspace(-2.0, 2.0, 400_001), [0.04045, 0.0404501, 1.0, -1.0, 0.0]])
    magnitude = np.abs(values)
    exact = np.copysign(np.where(magnitude <= 0.04045, magnitude / 12.92, ((magnitude + 0.055) / 1.055) ** 2.4),
                        values)
    decoded = np.empty_like(values)
    _decode_each(values, decoded)
    assert np.abs(decoded - exact).max() < 2e-9
    # vector.angle, the world mapping's atan2: within 2e-10 rad over every octant, the axes and signed zeros
    rng = np.random.default_rng(7)
    y = np.concatenate([rng.normal(size=200_000), [0.0, -0.0, 0.0, -0.0, 1.0, -1.0, 1.0, 0.0, 1e-300]])
    x = np.concatenate([rng.normal(size=200_000), [1.0, 1.0, -1.0, -1.0, 0.0, 0.0, 1.0, 0.0, 1.0]])
    angles = np.empty_like(x)
    _angle_each(y, x, angles)
    assert np.abs(angles - np.arctan2(y, x)).max() < 2e-10
    np.testing.assert_array_equal(np.signbit(angles[-9:]), np.signbit(np.arctan2(y[-9:], x[-9:])))


@numba.njit
def _turn_each(t, out):
    for i in range(len(t)):
        out[i, 0], out[i, 1] = vector.turn(t[i])


def test_turn_is_the_cosine_and_sine_of_a_whole_turns_fraction():
    # vector.turn, the sampling's sincos (2 pi t): within 2e-9 over [0, 1), every quadrant's ends included
    ends = np.array([0.0, 0.25, 0.5, 0.75, np.nextafter(0.25, 0), np.nextafter(0.5, 0), np.nextafter(0.75, 0),
                     np.nextafter(1.0, 0)])
    t = np.concatenate([np.random.default_rng(5).random(400_000), ends])
    turned = np.empty((len(t), 2))
    _turn_each(t, turned)
    assert np.abs(turned[:, 0] - np.cos(2 * np.pi * t)).max() < 2e-9
    assert np.abs(turned[:, 1] - np.sin(2 * np.pi * t)).max() < 2e-9


@numba.njit
def _searches(cdf, guide, x, out):
    for i in range(len(x)):
        out[i, 0] = textures._search_guided(cdf, guide, x[i])
        out[i, 1] = textures._search_right(cdf, 0, len(cdf), x[i])


def test_the_world_samplers_guided_search_finds_what_a_full_search_finds():
    # CDFs with steep, flat (zero-weight) and uniform stretches, one with all its weight in the last bin
    rng = np.random.default_rng(3)
    weight = rng.random((5, 40)) ** 8
    weight[2, 10:30] = 0
    weight[3] = 1
    weight[4, :39] = 0
    cdf = np.concatenate([np.zeros((5, 1)), np.cumsum(weight, axis=1)], axis=1)
    cdf /= cdf[:, -1:]
    guide = textures.cdf_guide(cdf)
    # entry k: the last index whose value is <= k / 40 (0 if none), on every row
    for row in range(5):
        expected = np.searchsorted(cdf[row], np.arange(41) / 40, side="right") - 1
        np.testing.assert_array_equal(guide[row], np.clip(expected, 0, 40))
    x = np.concatenate([rng.random(20_000), np.arange(41) / 40, [1.0 - 1e-16, np.nextafter(0.5, 0)]])
    for row in range(5):
        found = np.empty((len(x), 2), np.int64)
        _searches(cdf[row], guide[row], x, found)
        np.testing.assert_array_equal(found[:, 0], found[:, 1])
