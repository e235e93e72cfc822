"""Glass beyond the sharp, clear kind: absorption inside (Beer-Lambert) and rough glass (GGX reflection and
refraction at each microfacet, with Cycles' energy compensation)."""
import numpy as np
import pytest

from tracer import Materials, Scene, Settings, World, material_row, render
from tracer.scene import ORTHOGRAPHIC
from tracer.shapes import box, look_at, merge, quad, sphere


def ortho_down(center, height, scale, pixels=4):
    return look_at(np.add(center, (0, 0, height)), center, up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=scale,
                   width=pixels, height=pixels, clip_start=0.01, clip_end=100)


def test_light_through_absorbing_glass_falls_off_as_exp_minus_sigma_d():
    # A slab of glass of IOR 1 (no Fresnel, no bending) over an emitting floor, seen straight down: the light
    # that reaches the camera has crossed the slab's thickness d, exp(-sigma d) of it per channel.
    sigma = np.array([0.2, 1.0, 3.0])
    for thickness in (0.5, 2.0):
        mesh = merge(quad((0, 0, 0), (10, 0, 0), (0, 10, 0), material=1),
                     box((0, 0, 0.5 + thickness / 2), (3, 3, thickness / 2), material=0))
        materials = Materials.make([
            material_row(name="absorbing", diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=1.0, roughness=0.0,
                         absorption=sigma),
            material_row(name="light", diffuse_color=(0, 0, 0), emission=(1, 1, 1))])
        scene = Scene(mesh, materials, ortho_down((0, 0, 0), 10, 1.0), world=World(color=(0, 0, 0)))
        value = render(scene, Settings(samples=2, adaptive_threshold=0, threads=1)).combined[..., :3].mean(axis=(0, 1))
        np.testing.assert_allclose(value, np.exp(-sigma * thickness), rtol=1e-4)


def test_leaving_the_medium_ends_the_absorption():
    # the same slab, the light 5 m below it: only the 1 m inside the slab absorbs
    sigma = np.array([0.5, 0.5, 0.5])
    mesh = merge(quad((0, 0, -5), (10, 0, 0), (0, 10, 0), material=1), box((0, 0, 1), (3, 3, 0.5), material=0))
    materials = Materials.make([
        material_row(diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=1.0, roughness=0.0, absorption=sigma),
        material_row(diffuse_color=(0, 0, 0), emission=(1, 1, 1))])
    scene = Scene(mesh, materials, ortho_down((0, 0, 0), 10, 1.0), world=World(color=(0, 0, 0)))
    value = render(scene, Settings(samples=1, adaptive_threshold=0, threads=1)).combined[..., :3].mean(axis=(0, 1))
    np.testing.assert_allclose(value, np.exp(-0.5), rtol=1e-4)


@pytest.mark.parametrize("roughness", [0.6, 0.9])
def test_rough_glass_in_a_white_furnace_keeps_its_energy(roughness, save_images):
    # A rough glass sphere in a uniform white world, nothing else: every ray ends in the world, so a glass that
    # loses no energy (Cycles' multiscatter glass scales its lobes by 1 / E) looks exactly like the world.
    # Single-scattering GGX alone loses energy with every rough bounce: measured on this sphere without the
    # compensation, 0.98 at roughness 0.3, 0.76 at 0.6.
    mesh = merge(sphere((0, 0, 0), 1.0, segments=96, rings=48))
    materials = Materials.make([material_row(diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=1.5,
                                             roughness=roughness)])
    camera = look_at((0, -6, 0), (0, 0, 0), width=24, height=24, lens=90)
    scene = Scene(mesh, materials, camera, world=World(color=(1, 1, 1)))
    image = render(scene, Settings(samples=4, glossy_samples=4, max_depth=24, min_contribution=0,
                                   adaptive_threshold=0)).combined
    save_images(furnace=image)
    inside = image[6:18, 6:18, :3]
    assert inside.mean() == pytest.approx(1.0, abs=0.02)
    # and the sharp glass of the same sphere is exactly the world (no energy is lost by sharp refraction)
    materials.roughness[:] = 0.0
    sharp = render(scene, Settings(samples=2, max_depth=24, min_contribution=0, adaptive_threshold=0)).combined
    assert sharp[6:18, 6:18, :3].mean() == pytest.approx(1.0, abs=0.005)
