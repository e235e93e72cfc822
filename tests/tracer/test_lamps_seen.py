"""Lights with a size are seen by reflection and refraction rays (Cycles: Ray Visibility glossy and
transmission on, camera off by default), as emitters are: a sharp mirror shows an area light's radiance, a
rough one weighs what its glossy rays find against its shadow rays (the balance heuristic)."""
import numpy as np
import pytest

from tracer import Lights, Materials, Scene, Settings, World, light_row, material_row, render
from tracer.scene import ORTHOGRAPHIC, VISIBLE_CAMERA, VISIBLE_GLOSSY, VISIBLE_TRANSMISSION
from tracer.shapes import look_at, merge, quad

POWER, SIZE = 100.0, 2.0
RADIANCE = POWER / (np.pi * SIZE * SIZE)        # an area light's: S / (pi A)


def mirror_scene(visibility=VISIBLE_GLOSSY | VISIBLE_TRANSMISSION, roughness=0.0, reflectance=0.8, size=SIZE):
    """A mirror floor seen straight down by an orthographic camera whose rays reflect straight up into an area
    light 2 m above it, facing down (the camera's rays pass the light's back first: camera rays see no light
    unless it is visible to the camera)."""
    mesh = merge(quad((0, 0, 0), (20, 0, 0), (0, 20, 0)))
    if roughness:
        materials = Materials.make([material_row(diffuse_color=(0, 0, 0), metal_weight=1.0,
                                                 metal_color=(reflectance,) * 3, roughness=roughness)])
    else:
        materials = Materials.make([material_row(diffuse_color=(0, 0, 0), mirror_color=(reflectance,) * 3,
                                                 roughness=0.0)])
    lights = Lights.make([light_row(kind="AREA", position=(0, 0, 2), direction=(0, 0, -1), strength=POWER,
                                    size_u=size, size_v=size, visibility=visibility)])
    camera = look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=0.5, width=4, height=4,
                     clip_start=0.01, clip_end=100)
    return Scene(mesh, materials, camera, lights, World(color=(0, 0, 0)))


def test_a_sharp_mirror_shows_an_area_lights_radiance():
    value = render(mirror_scene(), Settings(samples=1, adaptive_threshold=0)).combined[..., :3]
    np.testing.assert_allclose(value, 0.8 * RADIANCE, rtol=1e-5)


def test_ray_visibility_decides_which_rays_see_a_light():
    hidden = render(mirror_scene(visibility=VISIBLE_TRANSMISSION), Settings(samples=1, adaptive_threshold=0))
    assert hidden.combined[..., :3].max() == 0.0
    # visible to the camera: its rays meet the light (from behind: one-sided, it shows nothing) ... so look up
    scene = mirror_scene(visibility=VISIBLE_CAMERA)
    scene.camera = look_at((0, 0, 0.5), (0, 0, 5), up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=0.5, width=4,
                           height=4, clip_start=0.01, clip_end=100)
    seen = render(scene, Settings(samples=1, adaptive_threshold=0)).combined
    np.testing.assert_allclose(seen[..., :3], RADIANCE, rtol=1e-5)
    np.testing.assert_allclose(seen[..., 3], 1.0)
    scene.lights.visibility[:] = VISIBLE_GLOSSY
    assert render(scene, Settings(samples=1, adaptive_threshold=0)).combined[..., :3].max() == 0.0


def test_a_sphere_light_is_seen_through_glass_with_its_radiance():
    # a point light of radius r is a sphere of radiance S / (4 pi^2 r^2); through a pane of IOR 1 (no Fresnel)
    radius = 0.5
    mesh = merge(quad((0, 0, 1), (5, 0, 0), (0, 5, 0)))
    materials = Materials.make([material_row(diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=1.0)])
    lights = Lights.make([light_row(kind="POINT", position=(0, 0, 3), strength=POWER, radius=radius)])
    camera = look_at((0, 0, -1), (0, 0, 3), up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=0.2, width=4, height=4,
                     clip_start=0.01, clip_end=100)
    value = render(Scene(mesh, materials, camera, lights, World(color=(0, 0, 0))),
                   Settings(samples=1, adaptive_threshold=0)).combined[..., :3]
    np.testing.assert_allclose(value, POWER / (4 * np.pi ** 2 * radius ** 2), rtol=1e-5)


def test_a_rough_mirror_takes_a_light_once_whichever_rays_find_it(monkeypatch):
    # A rough metal floor under a large area light: its glossy rays and its shadow rays both find the light,
    # weighed by the balance heuristic; each alone, with many samples, must give the same, and the two weighed
    # together too: once, not twice or partly.
    from tracer import integrator, shading
    scene = mirror_scene(roughness=0.4, reflectance=1.0, size=6.0)

    def value(**overrides):
        return render(scene, Settings(adaptive_threshold=0, **overrides)).combined[..., 0].mean()

    both = value(samples=8, light_samples=3, glossy_samples=4)
    with monkeypatch.context() as patch:
        patch.setitem(integrator.TECHNIQUES, "emission_mis", shading.MIS_GLOSSY_ONLY)
        by_glossy_rays = value(samples=8, light_samples=1, glossy_samples=32)
    with monkeypatch.context() as patch:
        patch.setitem(integrator.TECHNIQUES, "emission_mis", shading.MIS_SHADOW_ONLY)
        by_shadow_rays = value(samples=8, light_samples=16, glossy_samples=4)
    assert by_glossy_rays == pytest.approx(by_shadow_rays, rel=0.02)
    assert both == pytest.approx(by_shadow_rays, rel=0.02)
    assert 0.2 * RADIANCE * 4 / 36 < both      # lit, not black
