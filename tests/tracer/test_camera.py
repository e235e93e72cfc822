"""Blender's camera conventions and Cycles' Blackman-Harris filter importance sampling."""
import numpy as np
import pytest

from tracer.camera import blackman_harris, filter_offset, frame_extent, pixel_samples, primary_rays
from tracer.scene import FIT_HORIZONTAL, FIT_VERTICAL, ORTHOGRAPHIC, Camera


def angles(camera, px, py):
    _, d, _, _ = primary_rays(camera, np.array([px], float), np.array([py], float))
    d = d[0]
    return np.degrees(np.arctan2(d[0], -d[2])), np.degrees(np.arctan2(d[1], -d[2]))


def test_perspective_landscape_auto_fit_uses_sensor_width_on_the_width():
    camera = Camera(width=1920, height=1080, lens=50, sensor_width=36)
    half_fov = np.degrees(np.arctan(18 / 50))
    assert angles(camera, 1920, 540)[0] == pytest.approx(half_fov, abs=1e-9)
    half_vertical = np.degrees(np.arctan(18 / 50 * 1080 / 1920))
    assert angles(camera, 960, 1080)[1] == pytest.approx(half_vertical, abs=1e-9)


def test_perspective_portrait_auto_fit_uses_sensor_width_on_the_height():
    camera = Camera(width=1080, height=1920, lens=50, sensor_width=36)
    assert angles(camera, 540, 1920)[1] == pytest.approx(np.degrees(np.arctan(18 / 50)), abs=1e-9)


def test_vertical_fit_uses_sensor_height():
    camera = Camera(width=1920, height=1080, lens=50, sensor_height=24, sensor_fit=FIT_VERTICAL)
    assert angles(camera, 960, 1080)[1] == pytest.approx(np.degrees(np.arctan(12 / 50)), abs=1e-9)
    horizontal = Camera(width=1080, height=1920, lens=50, sensor_width=36, sensor_fit=FIT_HORIZONTAL)
    assert angles(horizontal, 1080, 960)[0] == pytest.approx(np.degrees(np.arctan(18 / 50)), abs=1e-9)


def test_shift_is_a_fraction_of_the_fitted_dimension():
    # landscape: shift_y = 0.1 moves the frame up by 10 % of the (fitted) width
    camera = Camera(width=1920, height=1080, lens=50, sensor_width=36, shift_y=0.1)
    _, d, _, _ = primary_rays(camera, np.array([960.0]), np.array([540.0]))
    assert d[0, 1] / -d[0, 2] == pytest.approx(0.1 * 36 / 50, abs=1e-12)


def test_pixel_aspect_changes_the_fit():
    camera = Camera(width=100, height=100, pixel_aspect_x=2.0, lens=50, sensor_width=36)
    half_x, half_y, _ = frame_extent(camera)
    assert half_x == pytest.approx(18 / 50) and half_y == pytest.approx(9 / 50)


def test_orthographic_rays_are_parallel_and_span_ortho_scale():
    matrix = np.eye(4)
    matrix[:3, 3] = (1, 2, 3)
    camera = Camera(matrix=matrix, projection=ORTHOGRAPHIC, ortho_scale=4.0, width=200, height=100,
                    clip_start=0.5, clip_end=10)
    origins, directions, tmax, _ = primary_rays(camera, np.array([0.0, 200.0, 100.0]), np.array([50.0, 50.0, 100.0]))
    np.testing.assert_allclose(directions, [[0, 0, -1]] * 3)
    np.testing.assert_allclose(origins[:, 0], [1 - 2, 1 + 2, 1])
    np.testing.assert_allclose(origins[:, 1], [2, 2, 2 + 1])
    np.testing.assert_allclose(origins[:, 2], 3 - 0.5)
    np.testing.assert_allclose(tmax, 9.5)


def test_clip_planes_are_planes_along_the_view_axis():
    camera = Camera(width=100, height=100, clip_start=1.0, clip_end=5.0)
    origins, directions, tmax, forward = primary_rays(camera, np.array([0.0, 50.0]), np.array([0.0, 50.0]))
    depth_near = origins @ forward
    depth_far = (origins + directions * tmax[:, None]) @ forward
    np.testing.assert_allclose(depth_near, 1.0)
    np.testing.assert_allclose(depth_far, 5.0)


def test_filter_importance_sampling_follows_blackman_harris():
    width = 1.5
    rng = np.random.default_rng(0)
    offsets = filter_offset(rng.random(400_000), width)
    assert offsets.min() >= -width and offsets.max() <= width
    histogram, edges = np.histogram(offsets, bins=30, range=(-width, width), density=True)
    centers = 0.5 * (edges[1:] + edges[:-1])
    x = np.linspace(-width, width, 10001)
    pdf = blackman_harris(centers, width) / np.trapz(blackman_harris(x, width), x)
    np.testing.assert_allclose(histogram, pdf, atol=0.02)


def test_stratified_samples_cover_each_pixel():
    px, py, pixel, keys, groups = pixel_samples(10, 20, 4, 3, 4, 1.5, 100)
    assert len(px) == 4 * 3 * 16
    offset_x = px - (10 + pixel % 4 + 0.5)
    offset_y = py - (20 + pixel // 4 + 0.5)
    # each of the 4 x 4 strata of a pixel lands in its own quantile cell of the filter distribution
    quantiles = filter_offset(np.arange(5) / 4, 1.5)
    cell = (np.clip(np.digitize(offset_x, quantiles) - 1, 0, 3) + 4 * np.clip(np.digitize(offset_y, quantiles) - 1, 0, 3))
    for p in range(12):
        assert sorted(cell[pixel == p]) == list(range(16))


def test_samples_are_multi_jittered_one_in_each_of_n_squared_columns_and_rows():
    # Multi-jittered: beyond one sample per cell of the 4 x 4 grid, the 16 samples of a pixel fall one in each
    # of 16 columns and one in each of 16 rows (quantiles of the filter along each axis), and the pattern
    # differs from pixel to pixel (permutations drawn per pixel).
    samples = 4
    px, py, pixel, keys, groups = pixel_samples(10, 20, 8, 8, samples, 1.5, 100)
    fine = filter_offset(np.arange(samples**2 + 1) / samples**2, 1.5)
    column = np.clip(np.digitize(px - (10 + pixel % 8 + 0.5), fine) - 1, 0, samples**2 - 1)
    row = np.clip(np.digitize(py - (20 + pixel // 8 + 0.5), fine) - 1, 0, samples**2 - 1)
    patterns = set()
    for p in range(64):
        assert sorted(column[pixel == p]) == list(range(samples**2))
        assert sorted(row[pixel == p]) == list(range(samples**2))
        patterns.add(tuple(column[pixel == p] % samples))
    assert len(patterns) > 8


def test_depth_of_field_blurs_by_the_thin_lens_circle_of_confusion():
    """A bright half-plane x < 0 at depth d, focus at f, aperture R: each pixel sees the half-plane
    through a disk of radius r = R (d - f) / f around its central ray, so it gets the part of that
    disk beyond the edge."""
    from tracer import Materials, Scene, Settings, World, material_row, render
    from tracer.shapes import look_at, merge, quad
    depth, focus, radius = 4.0, 2.0, 0.05
    spread = radius * (depth - focus) / focus
    bright = quad((-50, 0, 0), (50, 0, 0), (0, 50, 0), material=0)
    materials = Materials.make([material_row(diffuse_color=(0, 0, 0), emission=(1, 1, 1))])
    settings = Settings(samples=16, env_samples=0, adaptive_threshold=0)
    for offset in (0.0, 0.5 * spread, -0.5 * spread, 1.2 * spread):
        camera = look_at((offset, 0, depth), (offset, 0, 0), up=(0, 1, 0), width=1, height=1, lens=50000,
                         aperture_radius=radius, focus_distance=focus)
        value = render(Scene(merge(bright), materials, camera, world=World(color=(0, 0, 0))), settings).combined[0, 0, 0]
        a = abs(offset) / spread
        segment = (2 * np.arccos(min(a, 1)) - np.sin(2 * np.arccos(min(a, 1)))) / (2 * np.pi)
        expected = segment if offset >= 0 else 1 - segment
        assert value == pytest.approx(expected, abs=0.02), offset
    # in focus, the same edge is sharp again
    camera = look_at((0.5 * spread, 0, depth), (0.5 * spread, 0, 0), up=(0, 1, 0), width=1, height=1, lens=50000,
                     aperture_radius=radius, focus_distance=depth)
    assert render(Scene(merge(bright), materials, camera, world=World(color=(0, 0, 0))),
                  settings).combined[0, 0, 0] == pytest.approx(0.0, abs=1e-6)
