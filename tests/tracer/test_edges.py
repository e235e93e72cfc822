"""Edges converge: a pixel the edge of a bright shape crosses gets the share of the filtered pixel that the
shape covers, as a converged render does, without noise or stair-steps."""
import numpy as np
import pytest

from tracer import (Lights, Materials, Scene, Settings, Textures, World, checker_texture, integrator, light_row,
                    material_row, render)
from tracer.imageio import linear_to_srgb as srgb
from tracer.programs import texture_programs
from tracer.scene import ORTHOGRAPHIC
from tracer.shapes import look_at, merge, quad


def half_plane_scene(angle_degrees, pixels=48):
    """An emitting half plane (y above a line through the centre at angle_degrees to the x axis) on black,
    seen straight down by an orthographic camera, one pixel per unit."""
    angle = np.radians(angle_degrees)
    along, across = np.array([np.cos(angle), np.sin(angle), 0.0]), np.array([-np.sin(angle), np.cos(angle), 0.0])
    corners = np.array([-100 * along, 100 * along, 100 * along + 100 * across, -100 * along + 100 * across])
    mesh = merge((corners, np.array([[0, 1, 2], [0, 2, 3]]), np.tile([0.0, 0.0, 1.0], (2, 3, 1)), 0))
    materials = Materials.make([material_row(diffuse_color=(0, 0, 0), emission=(1, 1, 1))])
    camera = look_at((0.3, 0.2, 10), (0.3, 0.2, 0), up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=pixels,
                     width=pixels, height=pixels, clip_start=0.1, clip_end=100)
    return Scene(mesh, materials, camera, world=World(color=(0, 0, 0)))


@pytest.mark.parametrize("angle", [2.0, 5.0, 30.0, 85.0, 88.0])
def test_an_edge_is_sampled_at_n_squared_levels(angle, save_images):
    # 4 x 4 camera samples, no adaptive supersampling, against 32 x 32. An edge nearly along a pixel axis
    # varies along one axis only: jittered samples meet it at 4 levels per pixel, multi-jittered ones at 16.
    # Measured on the edge's pixels, mean error (largest): jittered 2 degrees 0.0384 (0.156), 30 degrees
    # 0.0394 (0.133), 88 degrees 0.0419 (0.164); multi-jittered 2: 0.0230 (0.072), 5: 0.0248 (0.093),
    # 30: 0.0320 (0.094), 85: 0.0258 (0.096), 88: 0.0242 (0.067).
    scene = half_plane_scene(angle)
    image = render(scene, Settings(samples=4, adaptive_threshold=0)).combined[..., 0]
    reference = render(scene, Settings(samples=32, adaptive_threshold=0)).combined[..., 0]
    save_images(image=image, reference=reference)
    edge = (reference > 0.01) & (reference < 0.99)
    error = np.abs(image - reference)[edge].mean()
    print(f"{angle} degrees: {edge.sum()} edge pixels, mean error {error:.5f}, largest {np.abs(image - reference).max():.4f}")
    largest = np.abs(image - reference).max()
    assert largest < 0.11
    if min(angle, 90 - angle) <= 5:
        assert error < 0.030


def _receding_checker_scene():
    """A checkerboard of 1 m squares 200 m wide seen low over it, to the horizon, under a sun and a blue world:
    edges of every width, most of them thinner than a pixel's filter."""
    rows = [material_row(name="floor", diffuse_color=(1, 1, 1))]
    textures = Textures.build([checker_texture((0.85, 0.85, 0.85), (0.04, 0.04, 0.04), scale=200, coordinates=0)])
    mesh = merge(quad((0, 0, 0), (100, 0, 0), (0, 100, 0), 0))
    mesh.uvs[0] = (mesh.vertices[mesh.triangles][..., :2] + 100) / 200
    camera = look_at((0.3, -60, 1.2), (0.7, 0, 0.4), width=96, height=48)
    lights = Lights.make([light_row(kind="SUN", direction=(-0.3, 0.5, -0.8), strength=3.0)])
    return Scene(mesh, Materials.make(rows), camera, lights, World(color=(0.45, 0.6, 0.9)), textures,
                 programs=texture_programs(rows, textures, {0: (0, ["diffuse_color"])}))


def test_pixels_next_to_an_edge_are_refined_as_the_filter_reaches_across_it(monkeypatch):
    # A pixel's camera samples spread over its filter (1.5 pixels wide), whose tail reaches into the next
    # pixels: a pixel beside an edge may have none of its 16 samples across it though its value depends on
    # what lies there. Adaptive supersampling gives such pixels (not refined themselves, next to one with an
    # edge among the samples of its half towards them) 6 x 6 more samples. Against 32 x 32 samples per
    # pixel, in sRGB, on the pixels that rule adds, the default render's mean error halves (measured 0.0230
    # -> 0.0099; taking every neighbour of an edge pixel, 4 x as many, 0.0102), and the frame's falls.
    scene = _receding_checker_scene()
    reference = srgb(render(scene, Settings(samples=32, adaptive_threshold=0)).combined[..., :3])
    default = render(scene, Settings())
    monkeypatch.setattr(integrator, "_ring_samples", lambda adaptive_samples: 0)
    without = render(scene, Settings())
    assert default.stats["refined_pixels"] == without.stats["refined_pixels"]
    assert default.stats["edge_neighbour_pixels"] > 50 and without.stats["edge_neighbour_pixels"] == 0
    image, image_without = srgb(default.combined[..., :3]), srgb(without.combined[..., :3])
    added = np.abs(image - image_without).max(axis=2) > 0
    assert added.sum() > 50
    error, error_without = np.abs(image - reference), np.abs(image_without - reference)
    assert error[added].mean() < 0.6 * error_without[added].mean()
    assert error.mean() < error_without.mean()
