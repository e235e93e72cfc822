"""Glass beyond the sharp, clear kind: absorption inside (Beer-Lambert) and rough glass (GGX reflection and
refraction at each microfacet, with Cycles' energy compensation)."""
import math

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


def _rough_lobes(alpha, eta):
    from tracer import bsdf
    from tracer.surface import GLASS_REFLECTION, SURFACE_WIDTH
    row = np.zeros(SURFACE_WIDTH, np.float32)
    row[GLASS_REFLECTION] = 1.0
    zero, one = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
    return row, bsdf.Closure(zero, zero, True, alpha, 0.0, one, one, zero, zero, (eta, eta, eta), one, zero, 1.0)


@pytest.mark.parametrize("alpha, cos_o", [(0.1, 0.9), (0.36, 0.5), (0.36, 0.12), (0.64, 0.3)])
def test_the_lamps_refraction_lobe_integrates_to_what_the_refracted_rays_carry(alpha, cos_o):
    # Rough glass refracts light from lamps without a size through bsdf.rough_refraction, and everything else
    # through rays drawn from the visible normals with weight (1 - F) G2 / G1 (shading._rough_glass_rays).
    # The two must be the same lobe: integrated over the far hemisphere (a 300 x 600 grid in theta, phi) the
    # first equals the second's mean over 14 400 stratified draws, to 1 % (also at grazing views, where the
    # draws were once D(h) cos(h) and their weights up to 1 / cos_o).
    from tracer import bsdf, optics
    eta = 1.5
    row, lobes = _rough_lobes(alpha, eta)
    normal = (0.0, 0.0, 1.0)
    wo = (math.sqrt(1 - cos_o * cos_o), 0.0, cos_o)
    theta = (np.arange(300) + 0.5) / 300 * (math.pi / 2)
    phi = (np.arange(600) + 0.5) / 600 * (2 * math.pi)
    integral, mass = 0.0, 0.0
    for t in theta:
        ring, ring_mass = 0.0, 0.0
        for p in phi:
            wi = (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), -math.cos(t))
            value, pdf = bsdf.rough_refraction(row, lobes, wo, normal, wi, cos_o, False)
            ring += value[0]
            ring_mass += pdf
        integral += ring * math.sin(t) * (math.pi / 2 / 300) * (2 * math.pi / 600)
        mass += ring_mass * math.sin(t) * (math.pi / 2 / 300) * (2 * math.pi / 600)
    a2 = alpha * alpha
    unmasked = 1.0 + optics.ggx_lambda(cos_o, a2)
    carried, refracted = 0.0, 0
    side = 120
    for i in range(side):
        for j in range(side):
            h = optics.visible_normal(normal, wo, alpha, (i + 0.5) / side, (j + 0.5) / side)
            cos_oh = sum(a * b for a, b in zip(wo, h))
            if cos_oh <= 0:
                continue
            total_internal, wt, _ = optics.refract(wo, h, eta)
            if total_internal or wt[2] >= 0:
                continue
            refracted += 1
            passed = 1.0 - optics.fresnel(cos_oh, eta, False)
            carried += passed * optics.ggx_masking_shadowing(-wt[2], cos_o, a2) * unmasked
    carried /= side * side
    assert integral == pytest.approx(carried, rel=0.01)
    assert 0.3 < carried < 1.0
    # and the density the lamps' shadow rays weigh the refracted rays by integrates to the share of draws
    # that refract
    assert mass == pytest.approx(refracted / side ** 2, rel=0.01)


@pytest.mark.parametrize("alpha, cos_o", [(0.1, 0.9), (0.36, 0.12), (0.64, 0.3)])
def test_glossy_rays_from_visible_normals_carry_the_lobes_albedo(alpha, cos_o):
    # The glossy rays' weight G2 / G1(wo) (F = 1) averaged over stratified visible-normal draws is the GGX
    # lobe's directional albedo, the integral of D G2 / (4 cos_o) over the directions above the surface, and
    # their pdf (bsdf.drawn_pdf, for the lights they find) integrates to the share of draws above it
    from tracer import bsdf, optics
    a2 = alpha * alpha
    normal, wo = (0.0, 0.0, 1.0), (math.sqrt(1 - cos_o * cos_o), 0.0, cos_o)
    albedo, mass = 0.0, 0.0
    steps_t, steps_p = 300, 600
    for t in (np.arange(steps_t) + 0.5) / steps_t * (math.pi / 2):
        for p in (np.arange(steps_p) + 0.5) / steps_p * (2 * math.pi):
            wi = (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))
            half = np.add(wi, wo)
            half = tuple(half / np.linalg.norm(half))
            area = math.sin(t) * (math.pi / 2 / steps_t) * (2 * math.pi / steps_p)
            albedo += optics.ggx_distribution(half[2], a2) * optics.ggx_masking_shadowing(wi[2], cos_o, a2) \
                / (4 * cos_o) * area
            mass += bsdf.drawn_pdf(half[2], cos_o, a2) * area
    carried, above, side = 0.0, 0, 120
    for i in range(side):
        for j in range(side):
            h = optics.visible_normal(normal, wo, alpha, (i + 0.5) / side, (j + 0.5) / side)
            wi = optics.reflect(wo, h)
            if wi[2] <= 0:
                continue
            above += 1
            carried += optics.ggx_masking_shadowing(wi[2], cos_o, a2) * (1.0 + optics.ggx_lambda(cos_o, a2))
    assert carried / side ** 2 == pytest.approx(albedo, rel=0.01)
    assert mass == pytest.approx(above / side ** 2, rel=0.01)
