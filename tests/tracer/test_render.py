"""Small renders with closed-form answers. Tolerances are stated per test; most are float32 round-off."""
import numpy as np
import pytest

from tracer import Lights, Materials, Mesh, Scene, Settings, World, light_row, material_row, render
from tracer.scene import ORTHOGRAPHIC
from tracer.shapes import box, look_at, merge, quad


def ortho_down(center, height, scale, pixels=8):
    """An orthographic camera above center looking straight down (-Z), spanning `scale` metres."""
    camera = look_at(np.add(center, (0, 0, height)), center, up=(0, 1, 0), projection=ORTHOGRAPHIC,
                     ortho_scale=scale, width=pixels, height=pixels, clip_start=0.01, clip_end=100)
    return camera


def close(actual, expected, **tolerance):
    """assert_allclose with expected broadcast to actual's shape."""
    np.testing.assert_allclose(actual, np.broadcast_to(expected, np.shape(actual)), **tolerance)


def settings(**kwargs):
    """Settings whose ray trees are whole and exact: no Min Contribution, no roulette."""
    kwargs.setdefault("samples", 1)
    kwargs.setdefault("min_contribution", 0.0)
    kwargs.setdefault("roulette", 0.0)
    return Settings(**kwargs)


def test_lambert_plane_under_a_point_light(save_images):
    albedo, power, height = 0.6, 1000.0, 2.0
    mesh = merge(quad((0, 0, 0), (10, 0, 0), (0, 10, 0)))
    materials = Materials.make([material_row(diffuse_color=(albedo,) * 3)])
    lights = Lights.make([light_row(position=(0, 0, height), strength=power)])
    camera = ortho_down((0.3, -0.2, 0), 5, scale=0.4, pixels=16)
    scene = Scene(mesh, materials, camera, lights, World(color=(0, 0, 0)))
    result = render(scene, settings(samples=3))
    image = result.combined
    save_images(render=image / image.max())
    # pixel centres in world space (rows bottom-up)
    half = 0.2
    centers = (np.arange(16) + 0.5) / 16 * 0.4 - half
    x = 0.3 + centers[None, :]
    y = -0.2 + centers[:, None]
    distance2 = x**2 + y**2 + height**2
    cos = height / np.sqrt(distance2)
    irradiance = power / (4 * np.pi * distance2) * cos
    expected = albedo / np.pi * irradiance
    # The filter spreads each pixel over +-1.5 px; the field is smooth, so the mean differs from the
    # centre value by well under 0.2 %.
    close(image[2:-2, 2:-2, 0], expected[2:-2, 2:-2], rtol=2e-3)
    close(image[..., 3], 1.0)
    # the light straight above: E = S / (4 pi d^2)
    single = Scene(mesh, materials, ortho_down((0, 0, 0), 5, 1e-3, pixels=1), lights, World(color=(0, 0, 0)))
    value = render(single, settings()).combined[0, 0, 0]
    assert value == pytest.approx(albedo / np.pi * power / (4 * np.pi * height**2), rel=1e-5)


def test_mirror_in_front_of_a_constant_world():
    world = (0.2, 0.5, 1.0)
    mesh = merge(quad((0, 0, 0), (1, 0, 0), (0, 1, 0)))
    materials = Materials.make([material_row(diffuse_color=(0, 0, 0), mirror_color=(0.7, 0.7, 0.7), roughness=0)])
    scene = Scene(mesh, materials, ortho_down((0, 0, 0), 3, 0.5), world=World(color=world, strength=2.0))
    image = render(scene, settings()).combined
    close(image[..., :3], 0.7 * 2.0 * np.array(world), rtol=1e-6)
    # a metal reflects F0 (Schlick at normal incidence) of the world
    metal = Materials.make([material_row(diffuse_color=(0, 0, 0), metal_color=(0.9, 0.5, 0.2), metal_weight=1,
                                         roughness=0)])
    image = render(Scene(mesh, metal, scene.camera, world=scene.world), settings()).combined
    close(image[4, 4, :3], np.array([0.9, 0.5, 0.2]) * 2.0 * np.array(world), rtol=1e-5)
    # max depth 0: no reflection at all
    image = render(scene, settings(max_depth=0)).combined
    close(image[..., :3], 0, atol=1e-7)


def slab_scene(ior=1.5, emission=1.0, fresnel="EXACT"):
    """An ortho camera looking down through a glass slab (z in [0, 1]) at an emitter (z = -2); black world."""
    slab = box((0, 0, 0.5), (5, 5, 0.5), material=0)
    emitter = quad((0, 0, -2), (5, 0, 0), (0, 5, 0), material=1)
    materials = Materials.make([
        material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1, ior=ior, roughness=0),
        material_row(name="light", diffuse_color=(0, 0, 0), emission=(emission,) * 3)])
    return Scene(merge(slab, emitter), materials, ortho_down((0, 0, 0), 4, 0.5), world=World(color=(0, 0, 0)))


@pytest.mark.parametrize("max_depth", [0, 1, 2, 3, 4, 6, 8])
def test_glass_slab_transmittance_sums_internal_bounces(max_depth):
    scene = slab_scene()
    image = render(scene, settings(max_depth=max_depth)).combined
    r = 0.04  # ((1.5 - 1) / (1.5 + 1))^2 at normal incidence
    # Straight through needs two refractions (depth 2); each extra round trip inside adds R^2 and 2 depths.
    round_trips = (max_depth - 2) // 2 + 1 if max_depth >= 2 else 0
    expected = (1 - r) ** 2 * sum(r ** (2 * k) for k in range(round_trips))
    close(image[..., :3], expected, rtol=1e-5, atol=1e-7)


def test_glass_slab_converges_to_the_infinite_sum():
    image = render(slab_scene(), settings(max_depth=16)).combined
    r = 0.04
    assert image[4, 4, 0] == pytest.approx((1 - r) ** 2 / (1 - r**2), rel=1e-6)
    # Schlick agrees with the exact formula at normal incidence
    image = render(slab_scene(), settings(max_depth=16, fresnel="SCHLICK")).combined
    assert image[4, 4, 0] == pytest.approx((1 - r) ** 2 / (1 - r**2), rel=1e-6)


def test_min_contribution_prunes_the_ray_tree():
    full = render(slab_scene(), settings(max_depth=16)).combined[4, 4, 0]
    pruned = render(slab_scene(), settings(max_depth=16, min_contribution=0.01))
    r = 0.04
    # the first internal round trip carries (1 - r) r^2 = 0.0015 < 0.01: only the direct path is left
    assert pruned.combined[4, 4, 0] == pytest.approx((1 - r) ** 2, rel=1e-6)
    assert pruned.combined[4, 4, 0] < full


def test_roulette_keeps_the_mean_of_the_rays_it_ends():
    # The slab's rays inside it after one internal round trip carry (1 - r) r^2 = 0.0015 of their sample, below
    # Roulette 0.01: each goes on with probability 0.15 carrying 0.01. So a sample is worth a little more or
    # less than the infinite sum; over the 8 x 8 pixels' 64 x 16 samples the mean is the sum within 4 of the
    # measured standard errors, and fewer rays were traced.
    r = 0.04
    exact = (1 - r) ** 2 / (1 - r**2)
    whole = render(slab_scene(), settings(samples=4, max_depth=16))
    close(whole.combined[..., 0], exact, rtol=1e-6)
    rouletted = render(slab_scene(), settings(samples=4, max_depth=16, roulette=0.01))
    values = rouletted.combined[..., 0].ravel()
    assert np.std(values) > 1e-5, "roulette left every pixel as it was"
    standard_error = np.std(values) / np.sqrt(values.size)
    assert abs(np.mean(values) - exact) < 4 * standard_error + 1e-6
    assert rouletted.stats["secondary_rays"] < 0.9 * whole.stats["secondary_rays"]


def test_roulette_in_refined_pixels_judges_a_ray_by_its_share_of_the_pixel(monkeypatch):
    """Adaptive supersampling adds 8 x 8 camera samples to a refined pixel's 4 x 4 (6 x 6 beside an edge): there
    Roulette grows by the pixel's samples over the 16 (0.01 -> 0.05, 0.0325), so a survivor changes the pixel by
    at most as much as one among an unrefined pixel's samples does. The slab of the test above, nearly every
    pixel refined (their samples differ by roulette alone): the mean is the infinite sum within 4 standard
    errors, and the extra samples' ray trees are smaller than with the camera samples' Roulette."""
    from tracer import integrator
    seen = []
    trace = integrator._trace

    def recording(ctx, x, y, samples, salt, params, *args, **kwargs):
        seen.append((samples, params.roulette))
        return trace(ctx, x, y, samples, salt, params, *args, **kwargs)

    monkeypatch.setattr(integrator, "_trace", recording)
    r = 0.04
    exact = (1 - r) ** 2 / (1 - r**2)
    result = render(slab_scene(), settings(samples=4, max_depth=16, roulette=0.01, adaptive_threshold=1e-6))
    stats = result.stats
    assert stats["refined_pixels"] > 48      # (a few pixels' halves may agree exactly)
    assert {roulette for samples, roulette in seen if samples == 4} == {0.01}
    refined = [roulette for samples, roulette in seen if samples == 8]
    assert refined and refined == pytest.approx([0.01 * (16 + 64) / 16] * len(refined))
    values = result.combined[..., 0].ravel()
    assert abs(np.mean(values) - exact) < 4 * np.std(values) / np.sqrt(values.size) + 1e-6
    # beside an edge (6 x 6 more), and never above 1
    assert integrator._refined_roulette(0.01, 16, 36) == pytest.approx(0.0325)
    assert integrator._refined_roulette(0.5, 16, 64) == 1.0
    # the same pixels refined with the camera samples' Roulette trace more rays
    monkeypatch.setattr(integrator, "_refined_roulette", lambda roulette, spp, extra: roulette)
    unscaled = render(slab_scene(), settings(samples=4, max_depth=16, roulette=0.01, adaptive_threshold=1e-6)).stats
    assert unscaled["refined_pixels"] == stats["refined_pixels"]
    assert stats["adaptive_rays"] < 0.9 * unscaled["adaptive_rays"]


def test_occluded_point_receives_only_the_ambient_term():
    """With env_samples 0 the world is the classic unoccluded ambient term."""
    albedo, world = 0.5, 0.3
    floor = quad((0, 0, 0), (10, 0, 0), (0, 10, 0), material=0)
    blocker = box((2.5, 0, 1.0), (0.5, 0.5, 0.5), material=0)
    materials = Materials.make([material_row(diffuse_color=(albedo,) * 3)])
    lights = Lights.make([light_row(position=(5, 0, 2), strength=5000)])
    camera = ortho_down((0, 0, 0), 1.0, 1e-4, pixels=2)
    scene = Scene(merge(floor, blocker), materials, camera, lights, World(color=(world,) * 3))
    classic = settings(env_samples=0)
    image = render(scene, classic).combined
    close(image[..., :3], albedo * world, rtol=1e-6)
    # without the blocker the light adds its Lambert term
    lit = render(Scene(merge(floor), materials, camera, lights, World(color=(world,) * 3)), classic).combined
    distance2 = 25 + 4
    expected = albedo * world + albedo / np.pi * 5000 / (4 * np.pi * distance2) * (2 / np.sqrt(distance2))
    close(lit[..., :3], expected, rtol=1e-4)
    # shadows off: the blocker no longer blocks
    unshadowed = render(scene, settings(shadows=False, env_samples=0)).combined
    close(unshadowed[..., :3], expected, rtol=1e-4)


def test_max_depth_gives_zero_one_two_recursions():
    """Camera -> mirror A (45 degrees) -> emissive mirror B -> back to A -> up into the world."""
    k, emitted, world = 0.5, 1.0, 2.0
    a = quad((0, 0, 0), (0.5, 0, 0.5), (0, 1, 0), material=0)            # normal (-1, 0, 1) / sqrt 2
    b = quad((-3, 0, 0), (0, 1, 0), (0, 0, 1), material=1)               # normal (+1, 0, 0)
    materials = Materials.make([
        material_row(name="A", diffuse_color=(0, 0, 0), mirror_color=(k,) * 3, roughness=0),
        material_row(name="B", diffuse_color=(0, 0, 0), mirror_color=(k,) * 3, emission=(emitted,) * 3, roughness=0)])
    camera = ortho_down((0, 0, 0), 3, 0.2, pixels=2)
    scene = Scene(merge(a, b), materials, camera, world=World(color=(world,) * 3))
    values = [render(scene, settings(max_depth=d)).combined[0, 0, 0] for d in range(4)]
    expected = [0, k * emitted, k * emitted, k * emitted + k**3 * world]
    close(values, expected, rtol=1e-6, atol=1e-7)


def test_escaped_rays_take_blender_equirectangular_mapping():
    """Measured in Cycles 5.0 (a marker at u = 0.75 appears looking along -Y): +X sees the image's centre
    column, -Y u = 0.75, +Y u = 0.25; straight up sees the top row."""
    height, width = 64, 128
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    image = np.zeros((height, width, 3), np.float32)
    image[..., 0] = u[None, :]
    image[..., 1] = v[:, None]
    mesh = merge(quad((0, 0, -50), (0.1, 0, 0), (0, 0.1, 0)))
    world = World(image=image, strength=1.0)
    for target, expected_u in (((1, 0, 0), 0.5), ((0, -1, 0), 0.75), ((0, 1, 0), 0.25), ((1, 1, 0), 0.375)):
        camera = look_at((0, 0, 0), target, width=1, height=1, lens=5000)
        pixel = render(Scene(mesh, Materials.make([material_row()]), camera, world=world), settings()).combined[0, 0]
        assert pixel[0] == pytest.approx(expected_u, abs=2e-3), target
        assert pixel[1] == pytest.approx(0.5, abs=2e-3)
    up = look_at((0, 0, 0), (0, 0, 1), up=(0, 1, 0), width=1, height=1, lens=5000)
    pixel = render(Scene(mesh, Materials.make([material_row()]), up, world=world), settings()).combined[0, 0]
    assert pixel[1] == pytest.approx(v[-1], abs=1e-3)


def test_film_transparent_alpha_is_coverage():
    mesh = merge(quad((0, 0, 0), (0.25, 0, 0), (0, 1, 0)))     # covers the left... a strip in the middle
    camera = ortho_down((0, 0, 0), 3, 1.0, pixels=8)
    scene = Scene(mesh, Materials.make([material_row()]), camera, world=World(color=(1, 1, 1)))
    opaque = render(scene, settings()).combined
    close(opaque[..., 3], 1.0)
    clear = render(scene, settings(film_transparent=True)).combined
    assert clear[4, 0, 3] == 0 and clear[4, 0, 0] == 0, "world pixels are transparent black"
    assert clear[4, 4, 3] == pytest.approx(1.0)
    # an alpha 0.25 material covers a quarter
    half = Materials.make([material_row(alpha=0.25)])
    image = render(Scene(mesh, half, camera, world=scene.world), settings(film_transparent=True)).combined
    assert image[4, 4, 3] == pytest.approx(0.25, abs=1e-6)


def test_depth_and_normal_passes():
    mesh = merge(quad((0, 0, 0), (5, 0, 0), (0, 5, 0)))
    camera = look_at((0, 0, 4), (0, 0, 0), up=(0, 1, 0), width=8, height=8)
    scene = Scene(mesh, Materials.make([material_row()]), camera)
    result = render(scene, settings(depth_pass=True, normal_pass=True))
    # Z depth along the view axis: the plane is 4 m away everywhere
    close(result.depth, 4.0, rtol=1e-5)
    close(result.normal, np.broadcast_to([0, 0, 1], (8, 8, 3)), atol=1e-6)


def test_dispersion_splits_the_refracted_ray_per_channel():
    from tracer.scene import dispersive_ior
    ior = dispersive_ior(1.5, 20.0)
    scene = slab_scene(ior=ior)
    image = render(scene, settings(max_depth=2)).combined
    r = ((ior - 1) / (ior + 1)) ** 2
    close(image[4, 4, :3], (1 - r) ** 2, rtol=1e-5)
    assert image[4, 4, 2] < image[4, 4, 0], "blue reflects more at a denser interface"


def test_white_plane_under_a_uniform_world_returns_its_radiance():
    """FACTS: a white diffuse plane under a uniform world of radiance L, nothing occluding it, returns L."""
    mesh = merge(quad((0, 0, 0), (10, 0, 0), (0, 10, 0)))
    scene = Scene(mesh, Materials.make([material_row(diffuse_color=(1, 1, 1))]), ortho_down((0, 0, 0), 2, 0.5),
                  world=World(color=(0.25, 0.5, 1.0), strength=2.0))
    for env_samples in (0, 1, 4, 9):
        image = render(scene, settings(env_samples=env_samples)).combined
        close(image[..., :3], [0.5, 1.0, 2.0], rtol=1e-5)


def test_world_light_is_occluded_like_cycles():
    """A point at the foot of an infinite wall sees half of the sky: E = L / 2 (cosine-weighted)."""
    floor = quad((0, 0, 0), (50, 0, 0), (0, 50, 0), material=0)
    wall = quad((0.0, 0, 25), (0, 50, 0), (0, 0, 25), material=1)     # the plane x = 0, facing +x
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)), material_row(diffuse_color=(0, 0, 0))])
    camera = ortho_down((1e-3, 0, 0), 1.0, 1e-4, pixels=1)
    scene = Scene(merge(floor, wall), materials, camera, world=World(color=(1, 1, 1)))
    value = render(scene, settings(samples=4, env_samples=256, adaptive_threshold=0)).combined[0, 0, 0]
    assert value == pytest.approx(0.5, abs=0.02)
    # the classic ambient term ignores the wall
    classic = render(scene, settings(env_samples=0)).combined[0, 0, 0]
    assert classic == pytest.approx(1.0, rel=1e-6)


def rectangle_irradiance(radiance, half_u, half_v, height):
    """Irradiance below the centre of a parallel Lambertian rectangle (view factor of four corner cells)."""
    x, y = half_u / height, half_v / height
    corner = (x / np.sqrt(1 + x * x) * np.arctan(y / np.sqrt(1 + x * x))
              + y / np.sqrt(1 + y * y) * np.arctan(x / np.sqrt(1 + y * y))) / (2 * np.pi)
    return np.pi * radiance * 4 * corner


def floor_scene(lights, albedo=1.0, pixels=1, scale=1e-4, center=(0, 0, 0)):
    mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)))
    return Scene(mesh, Materials.make([material_row(diffuse_color=(albedo,) * 3)]),
                 ortho_down(center, 0.5, scale, pixels=pixels), Lights.make(lights), World(color=(0, 0, 0)))


def test_area_light_irradiance_matches_the_view_factor():
    power, size_u, size_v, height = 100.0, 2.0, 1.0, 1.0
    scene = floor_scene([light_row(kind="AREA", position=(0, 0, height), strength=power, size_u=size_u,
                                   size_v=size_v)])
    value = render(scene, settings(samples=2, light_samples=16, adaptive_threshold=0)).combined[0, 0, 0]
    radiance = power / (np.pi * size_u * size_v)
    expected = rectangle_irradiance(radiance, size_u / 2, size_v / 2, height) / np.pi
    assert value == pytest.approx(expected, rel=5e-3)
    # far away it tends to a point source of intensity S cos / pi: E = S / (pi d^2)
    far = floor_scene([light_row(kind="AREA", position=(0, 0, 50), strength=power, size_u=0.1, size_v=0.1)])
    value = render(far, settings(light_samples=1)).combined[0, 0, 0]
    assert value == pytest.approx(power / (np.pi * 2500) / np.pi, rel=1e-4)
    # one-sided: turned upwards it lights nothing below
    up = floor_scene([light_row(kind="AREA", position=(0, 0, 1), direction=(0, 0, 1), strength=power)])
    assert render(up, settings()).combined[0, 0, 0] == 0


def test_an_emissive_rectangle_lights_the_floor_by_its_view_factor():
    # A 2 x 1 m rectangle of emitted radiance 3 (both sides emit), 1 m above a white floor, no lights: the
    # floor under its centre reflects L F (F its view factor), as under an area light of that radiance.
    radiance, half_u, half_v, height = 3.0, 1.0, 0.5, 1.0
    for facing in (1, -1):      # towards the floor or away: the same
        scene = floor_scene([])
        scene.mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)),
                           quad((0, 0, height), (half_u, 0, 0), (0, facing * half_v, 0), material=1))
        scene.materials = Materials.make([material_row(diffuse_color=(1, 1, 1)),
                                          material_row(diffuse_color=(0, 0, 0), emission=(radiance,) * 3)])
        value = render(scene, settings(samples=2, light_samples=16, adaptive_threshold=0)).combined[0, 0, 0]
        assert value == pytest.approx(rectangle_irradiance(radiance, half_u, half_v, height) / np.pi, rel=5e-3)
    # two panels of different radiance: each lights by its own view factor (picked by power, in proportion)
    scene = floor_scene([])
    scene.mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)),
                       quad((0, 0, height), (half_u, 0, 0), (0, half_v, 0), material=1),
                       quad((0, 0, 2 * height), (half_u, 0, 0), (0, half_v, 0), material=2))
    scene.materials = Materials.make([material_row(diffuse_color=(1, 1, 1)),
                                      material_row(emission=(radiance,) * 3, alpha=0.5),
                                      material_row(emission=(10.0,) * 3)])
    value = render(scene, settings(samples=2, light_samples=16, adaptive_threshold=0, shadows=False)).combined[0, 0, 0]
    # shadows off: the upper panel is not hidden by the lower one; alpha 0.5 halves what the lower one emits
    expected = (rectangle_irradiance(radiance * 0.5, half_u, half_v, height)
                + rectangle_irradiance(10.0, half_u, half_v, 2 * height)) / np.pi
    assert value == pytest.approx(expected, rel=5e-3)


def test_an_emissive_ceiling_as_wide_as_the_sky_lights_the_floor_with_its_radiance():
    # 2 km across, 1 m up: a white floor under it reflects its radiance L (the sky it hides is 0.05 % of
    # the floor's cosine-weighted hemisphere). Points drawn by area are almost all far away and nearly
    # edge-on (that estimate alone came out at 0.04 L); the cosine rays weighed against them find it
    # at the default Light Samples.
    radiance = 2.0
    scene = floor_scene([], pixels=4, scale=0.4)
    scene.mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)), quad((0, 0, 1), (1000, 0, 0), (0, 1000, 0), material=1))
    scene.materials = Materials.make([material_row(diffuse_color=(1, 1, 1)),
                                      material_row(diffuse_color=(0, 0, 0), emission=(radiance,) * 3)])
    image = render(scene, settings(samples=4, adaptive_threshold=0)).combined[..., 0]
    close(image, radiance, rtol=0.01)


def test_an_emission_texture_shapes_the_light_it_casts():
    # The panel above with its emission multiplied by a black-and-white checker on its UVs: the floor gets
    # the textured panel's view-factor integral, L / pi x sum of texture x cos cos / d^2 dA over a fine grid
    # of the panel (the checker's own values there), at a point under the panel's centre (a fine 40 x 40
    # checker: half the light) and under the centre of one quarter (2 x 2 checks: that point sees its own
    # quarter's colour most), which a misplaced texture would miss by 20 %.
    from tracer import Textures, checker_texture
    from tracer.programs import texture_programs
    from tracer.scene import COORDS_UV
    from tracer.textures import sample_textures
    radiance, half_u, half_v, height = 3.0, 1.0, 0.5, 1.0
    for scale, point in ((40.0, (0.0, 0.0)), (2.0, (-0.5, -0.25))):
        scene = floor_scene([], center=(*point, 0))
        scene.mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)),
                           quad((0, 0, height), (half_u, 0, 0), (0, half_v, 0), material=1))
        rows = [material_row(diffuse_color=(1, 1, 1)),
                material_row(diffuse_color=(0, 0, 0), emission=(radiance,) * 3)]
        scene.materials = Materials.make(rows)
        scene.textures = Textures.build([checker_texture((1, 1, 1), (0, 0, 0), scale=scale, coordinates=COORDS_UV)])
        scene.programs = texture_programs(rows, scene.textures, {1: (0, ["emission"])})
        value = render(scene, settings(samples=4, light_samples=32, adaptive_threshold=0)).combined[0, 0, 0]
        n = 1000
        u, v = np.meshgrid((np.arange(2 * n) + 0.5) / (2 * n), (np.arange(n) + 0.5) / n)
        uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float32)
        texture = sample_textures(scene.textures, np.zeros(len(uv), np.int32), uv, np.zeros((len(uv), 3), np.float32))
        x, y = (2 * uv[:, 0] - 1) * half_u - point[0], (2 * uv[:, 1] - 1) * half_v - point[1]
        kernel = height * height / (x * x + y * y + height * height) ** 2
        expected = radiance * np.sum(texture[:, 0] * kernel) * (4 * half_u * half_v / len(uv)) / np.pi
        assert value == pytest.approx(expected, rel=0.01)


def test_a_rough_metal_reflects_an_emitter_once_whichever_rays_find_it(monkeypatch):
    # A rough white metal floor (roughness 0.5) under a 2 x 2 m emissive panel 1 m up, seen straight down.
    # Its glossy rays and the emitter shadow rays both find the panel, weighed by multiple importance
    # sampling (balance heuristic); each alone, with many samples, must give the same, and the two weighed
    # together too: once, not twice or partly.
    from tracer import integrator, shading
    radiance = 2.0
    scene = floor_scene([])
    scene.mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)), quad((0, 0, 1), (1, 0, 0), (0, 1, 0), material=1))
    scene.materials = Materials.make([
        material_row(diffuse_color=(0, 0, 0), metal_weight=1.0, metal_color=(1, 1, 1), roughness=0.5),
        material_row(diffuse_color=(0, 0, 0), emission=(radiance,) * 3)])

    def value(samples=4, **overrides):
        return render(scene, settings(samples=samples, adaptive_threshold=0, **overrides)).combined[0, 0, 0]

    # at the default Light and Glossy Samples one pixel's estimate spreads by about 2.6 %: 64 camera samples
    both = value(samples=8, light_samples=3, glossy_samples=4)
    with monkeypatch.context() as patch:     # the glossy rays alone
        patch.setitem(integrator.TECHNIQUES, "emission_mis", shading.MIS_GLOSSY_ONLY)
        by_glossy_rays = value(light_samples=1, glossy_samples=64)
    with monkeypatch.context() as patch:     # the shadow rays alone
        patch.setitem(integrator.TECHNIQUES, "emission_mis", shading.MIS_SHADOW_ONLY)
        by_shadow_rays = value(light_samples=32, glossy_samples=4)
    assert by_glossy_rays == pytest.approx(by_shadow_rays, rel=0.01)
    assert both == pytest.approx(by_shadow_rays, rel=0.01)
    assert 0.3 * radiance < both < radiance     # the panel covers part of the lobe


def test_disk_area_light_uses_pi_over_four_of_its_square():
    power, size, height = 100.0, 1.0, 20.0
    disk = floor_scene([light_row(kind="AREA", shape=1, position=(0, 0, height), strength=power, size_u=size,
                                  size_v=size)])
    value = render(disk, settings(light_samples=4)).combined[0, 0, 0]
    # far field: E = S / (pi d^2) whatever the shape, since radiance S / (pi A) times A cancels
    assert value == pytest.approx(power / (np.pi * height**2) / np.pi, rel=2e-3)


def test_spot_light_cone_and_blend():
    power, height = 1000.0, 2.0
    size, blend = np.radians(60), 0.2
    spot = light_row(kind="SPOT", position=(0, 0, height), strength=power, spot_size=size, spot_blend=blend)
    point_value = power / (4 * np.pi * height**2) / np.pi
    assert render(floor_scene([spot]), settings()).combined[0, 0, 0] == pytest.approx(point_value, rel=1e-5)
    # at 35 degrees off the axis: outside the 30-degree half cone
    x = height * np.tan(np.radians(35))
    assert render(floor_scene([spot], center=(x, 0, 0)), settings()).combined[0, 0, 0] == 0
    # inside the blend band the smoothstep of FACTS.md applies
    theta = np.radians(28)
    x = height * np.tan(theta)
    cos_half = np.cos(size / 2)
    s = np.clip((np.cos(theta) - cos_half) / ((1 - cos_half) * blend), 0, 1)
    distance2 = height**2 + x**2
    expected = power / (4 * np.pi * distance2) * (height / np.sqrt(distance2)) / np.pi * (3 * s**2 - 2 * s**3)
    value = render(floor_scene([spot], center=(x, 0, 0)), settings()).combined[0, 0, 0]
    assert value == pytest.approx(expected, rel=1e-3)


def test_sun_irradiance_and_soft_sun_shadow_edge():
    sun = light_row(kind="SUN", direction=(0, 0, -1), strength=3.0)
    assert render(floor_scene([sun]), settings()).combined[0, 0, 0] == pytest.approx(3.0 / np.pi, rel=1e-6)
    # a sun of angular diameter 10 degrees over a half-plane blocker: straight under the edge half is hidden
    wall = box((-25.0, 0, 1.0), (25.0, 25.0, 0.01))
    soft = light_row(kind="SUN", direction=(0, 0, -1), strength=3.0, angle=np.radians(10))
    scene = floor_scene([soft])
    scene = Scene(merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)), wall), scene.materials, scene.camera, scene.lights,
                  scene.world)
    value = render(scene, settings(samples=2, light_samples=16, adaptive_threshold=0)).combined[0, 0, 0]
    cos_half = np.cos(np.radians(5))
    assert value == pytest.approx(3.0 / np.pi * 0.5 * (1 + cos_half) / 2, rel=0.02)


def test_point_light_radius_gives_the_same_unshadowed_light():
    hard = render(floor_scene([light_row(position=(0, 0, 2), strength=1000)]), settings()).combined[0, 0, 0]
    soft = render(floor_scene([light_row(position=(0, 0, 2), strength=1000, radius=0.5)]),
                  settings(light_samples=4)).combined[0, 0, 0]
    assert soft == pytest.approx(hard, rel=0.02)


def test_transparent_shadows_pass_one_minus_alpha():
    light = light_row(kind="SUN", direction=(0, 0, -1), strength=1.0)
    sheet = quad((0, 0, 1), (50, 0, 0), (0, 50, 0), material=1)
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)), material_row(alpha=0.25)])
    scene = floor_scene([light])
    scene = Scene(merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)), sheet), materials, look_at(
        (0, 0, 0.5), (0, 0, 0), up=(0, 1, 0), width=1, height=1, lens=5000), scene.lights, scene.world)
    value = render(scene, settings()).combined[0, 0, 0]
    assert value == pytest.approx(0.75 / np.pi, rel=1e-5)


def sun_sky_image(height=64, width=128):
    """A dim blue sky with a small, 2000x brighter sun 40 degrees up; scene-linear, rows bottom-up."""
    image = np.zeros((height, width, 3), np.float32)
    image[height // 2:] = (0.2, 0.3, 0.5)
    row = int((40 / 180 + 0.5) * height)
    image[row:row + 2, 40:42] = 400.0
    return image


def hemisphere_irradiance(image):
    """Irradiance on an upward plane from an equirectangular image: sum of L cos dOmega over texels."""
    height, width = image.shape[:2]
    elevation = ((np.arange(height) + 0.5) / height - 0.5) * np.pi
    solid_angle = (2 * np.pi / width) * (np.pi / height) * np.cos(elevation)
    cos = np.maximum(np.sin(elevation), 0)
    return np.einsum("hwc,h->c", image.astype(np.float64), solid_angle * cos)


def test_environment_sampler_density_matches_its_samples():
    from tracer.textures import EnvironmentSampler
    world = World(image=sun_sky_image())
    sampler = EnvironmentSampler(world)
    rng = np.random.default_rng(3)
    directions, pdf = sampler.sample(rng.random((200_000, 2)))
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1, atol=1e-5)
    # (a sample on a texel edge may be looked up in its neighbour: allow one in ten thousand)
    assert np.mean(np.abs(pdf / sampler.pdf(directions) - 1) < 1e-4) > 0.9999
    # the bright sun (with the texels its filtering reaches), 0.2 % of the sphere, gets most of the samples
    assert np.mean(pdf > 20) > 0.5
    # E[1 / pdf] over the samples is the solid angle: of the sky half, where every texel is lit (the black
    # half has only the floor probability, which makes its share of the estimate too noisy to test)
    upper = directions[:, 2] > 0
    assert np.mean(upper / pdf) == pytest.approx(2 * np.pi, rel=0.01)


@pytest.mark.parametrize("map_resolution", [0, 48])
def test_hdri_world_light_on_a_diffuse_plane_matches_quadrature(map_resolution):
    """Also sampled through an importance map of cells of 3 x 3 texels (128 texels wide: 43 cells, the last of 2
    columns), as a world image wider than its Map Resolution is."""
    image = sun_sky_image()
    expected = hemisphere_irradiance(image) / np.pi
    mesh = merge(quad((0, 0, 0), (10, 0, 0), (0, 10, 0)))
    scene = Scene(mesh, Materials.make([material_row(diffuse_color=(1, 1, 1))]), ortho_down((0, 0, 0), 2, 1e-3, 8),
                  world=World(image=image, map_resolution=map_resolution))
    value = render(scene, settings(samples=4, env_samples=16, adaptive_threshold=0)).combined[..., :3].mean(axis=(0, 1))
    # 16k world rays in all: Monte Carlo noise well under 2 %
    np.testing.assert_allclose(value, expected, rtol=0.02)
    # adaptive refinement traces its extra camera rays with fewer world rays each: the image is still lit by
    # the HDRI itself, not by its mean colour (refined pixels once turned grey)
    refined = render(scene, settings(samples=4, env_samples=16, adaptive_threshold=0.001))
    assert refined.stats["refined_pixels"] > 0
    np.testing.assert_allclose(refined.combined[..., :3].mean(axis=(0, 1)), expected, rtol=0.03)


def test_transparent_colour_tints_what_passes_and_the_shadow():
    light = light_row(kind="SUN", direction=(0, 0, -1), strength=1.0)
    sheet = quad((0, 0, 1), (50, 0, 0), (0, 50, 0), material=1)
    tint = (1.0, 0.5, 0.25)
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)),
                                material_row(diffuse_color=(0, 0, 0), alpha=0.0, transparent_color=tint)])
    floor = quad((0, 0, 0), (50, 0, 0), (0, 50, 0))
    camera = look_at((0, 0, 0.5), (0, 0, 0), up=(0, 1, 0), width=1, height=1, lens=5000)
    scene = Scene(merge(floor, sheet), materials, camera, Lights.make([light]), World(color=(0, 0, 0)))
    close(render(scene, settings()).combined[0, 0, :3], np.array(tint) / np.pi, rtol=1e-5)
    # seen through the sheet from above, the shadowed floor is tinted twice
    above = look_at((0, 0, 2), (0, 0, 0), up=(0, 1, 0), width=1, height=1, lens=5000)
    image = render(Scene(scene.mesh, materials, above, scene.lights, scene.world), settings()).combined
    close(image[0, 0, :3], np.square(tint) / np.pi, rtol=1e-5)


def test_refraction_bsdf_has_no_reflection():
    scene = slab_scene()
    scene.materials.glass_reflection[0] = 0.0
    image = render(Scene(scene.mesh, scene.materials, scene.camera, world=scene.world), settings(max_depth=8)).combined
    close(image[..., :3], 1.0, rtol=1e-6)


@pytest.mark.parametrize("light_direction, cos_shading", [((0, 0, 1), np.cos(np.radians(80))),
                                                          ((-0.6, 0, 0.8), 0.0)])
def test_diffuse_light_takes_a_shading_normal_turned_from_the_viewer_as_it_is(light_direction, cos_shading):
    # Cycles' diffuse closure lights by the interpolated normal N even where N faces away from the viewer
    # (the lower silhouette of a smooth low-poly cylinder, whose rim normals tilt down): here N leans 80
    # degrees towards +x and the camera looks from -x, so N.wo < 0. Lambert uses N.L, never the facet's.
    albedo, power, distance = 0.8, 1000.0, 2.0
    tilt = np.radians(80)
    floor = list(quad((0, 0, 0), (5, 0, 0), (0, 5, 0)))
    floor[2] = np.broadcast_to([np.sin(tilt), 0, np.cos(tilt)], (2, 3, 3)).copy()
    position = distance * np.asarray(light_direction, float) / np.linalg.norm(light_direction)
    camera = look_at((-3, 0, 1.5), (0, 0, 0), projection=ORTHOGRAPHIC, ortho_scale=1e-4, width=1, height=1)
    scene = Scene(merge(tuple(floor)), Materials.make([material_row(diffuse_color=(albedo,) * 3)]), camera,
                  Lights.make([light_row(position=position, strength=power)]), World(color=(0, 0, 0)))
    value = render(scene, settings()).combined[0, 0, 0]
    # the facet's own cosine (what the geometric-normal fallback gave) would be 1.0 and 0.8
    expected = albedo / np.pi * power / (4 * np.pi * distance**2) * cos_shading
    assert value == pytest.approx(expected, rel=1e-4, abs=1e-7)


def test_rough_dielectric_layer_passes_what_it_does_not_reflect_to_the_diffuse_base():
    # A Principled-like floor (base 0.8, specular layer IOR 1.5, roughness 0.5) under a uniform white world,
    # seen 15 degrees above the horizon. The layer reflects its lobe's albedo A (0.116 here, not F = 0.252),
    # brightened by the multiple scattering single-scattering GGX loses (b = 1.016 here, as Cycles'
    # multiscatter GGX), and the diffuse base gets the rest: 0.8 (1 - A b) + A b = 0.8236. Cycles 1024 spp
    # renders 0.819 (bpy 5.0.1).
    from tracer import optics
    cos_o = np.sin(np.radians(15))
    floor = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)))
    layered = material_row(diffuse_color=(0.8,) * 3, coat_weight=1.0, coat_ior=1.5, specular_color=(1, 1, 1),
                           roughness=0.5)
    camera = look_at((-10 * np.cos(np.radians(15)), 0, 10 * cos_o), (0, 0, 0), projection=ORTHOGRAPHIC,
                     ortho_scale=1e-3, width=1, height=1)
    scene = Scene(floor, Materials.make([layered]), camera, world=World(color=(1, 1, 1)))
    albedo = optics.ggx_dielectric_albedo(np.array([cos_o]), 0.25, 1.5)[0]
    assert albedo == pytest.approx(0.116, abs=2e-3)
    alpha = 0.25
    boost = optics.multiscatter_factor(optics.ggx_albedo(np.array([cos_o]), alpha), optics.ggx_average_albedo(alpha),
                                       np.full((1, 3), optics.fresnel_dielectric_average(1.5)))[0, 0]
    assert boost == pytest.approx(1.0157, abs=2e-3)
    expected = 0.8 * (1 - albedo * boost) + albedo * boost
    # Glossy Samples 0: the layer's reflection is one mirror ray carrying A, so the value is exact.
    sharp = render(scene, settings(glossy_samples=0)).combined[0, 0, 0]
    assert sharp == pytest.approx(expected, rel=1e-4)
    # Rays over the lobe, Fresnel per microfacet: their mean is A again (16 x 4 stratified rays, 1 %).
    rough = render(scene, settings(samples=4, glossy_samples=16, adaptive_threshold=0)).combined[0, 0, 0]
    assert rough == pytest.approx(expected, rel=1e-2)


@pytest.mark.parametrize("roughness", [0.3, 0.6, 1.0])
def test_rough_white_metal_in_a_white_world_reflects_everything(roughness):
    # The white furnace: a metal with F0 = 1 loses nothing to Fresnel, so with multiple scattering put back
    # (Cycles' multiscatter GGX) it reflects all of a uniform world at every angle: 1.0, where single
    # scattering alone keeps only E(cos_o) (0.96 at roughness 0.3 seen at 20 degrees, 0.31 at 1.0 from above).
    from tracer import optics
    floor = merge(quad((-25, -25, 0), (50, 0, 0), (0, 50, 0)))
    metal = material_row(diffuse_color=(0, 0, 0), metal_weight=1.0, metal_color=(1, 1, 1), roughness=roughness)
    singles = []
    for elevation in (20, 60, 90):
        cos_o = np.sin(np.radians(elevation))
        direction = np.array([np.cos(np.radians(elevation)), 0, cos_o])
        camera = look_at(tuple(10 * direction), (0, 0, 0), projection=ORTHOGRAPHIC, ortho_scale=1e-3, width=1,
                         height=1, up=(0, 1, 0) if elevation == 90 else (0, 0, 1))
        scene = Scene(floor, Materials.make([metal]), camera, world=World(color=(1, 1, 1)))
        singles.append(optics.ggx_albedo(np.array([cos_o]), roughness**2)[0])
        # Glossy Samples 0: one mirror ray carrying the lobe's reflectance towards the viewer, exact
        sharp = render(scene, settings(glossy_samples=0, max_depth=1)).combined[0, 0, 0]
        assert sharp == pytest.approx(1.0, abs=2e-3)
        # rays over the lobe: weights F G2 (wo.h) / (cos_o cos_h), mean E, boosted to 1; 16 x 64 stratified
        # rays: within 1.5 % (measured: 0.3 % at most)
        rough = render(scene, settings(samples=4, glossy_samples=64, adaptive_threshold=0, max_depth=1)).combined[0, 0, 0]
        assert rough == pytest.approx(1.0, abs=0.015)
    assert min(singles) < 0.97     # what single scattering alone would have given


def test_glass_standing_on_a_floor_shows_the_floor_through_its_bottom():
    # A glass cube whose bottom face coincides with the floor. Embree returns either of two coincident
    # faces, by the order of the triangles: with the cube's first, rays inside the glass got its bottom
    # face and refracted out past the floor into the white world below it (mean 1.20 against 0.74).
    # Cycles shows the floor; so must Whitted, whatever the order. Under the cube the floor gets no
    # light (glass blocks shadow and world rays, as in Cycles with caustics off): darker than the world.
    materials = Materials.make([material_row(name="floor", diffuse_color=(0.8, 0.8, 0.8)),
                                material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1, ior=1.5,
                                             roughness=0)])
    floor, cube = quad((0, 0, 0), (4, 0, 0), (0, 4, 0), 0), box((0.1, 0.05, 0.5), (0.5, 0.5, 0.5), 1)
    camera = look_at((0, -3, 5), (0, 0, 0.3), width=16, height=16, lens=120, clip_start=0.1)
    lights = Lights.make([light_row(kind="SUN", direction=(0, 0, -1), strength=3.0)])
    images = [render(Scene(merge(*parts), materials, camera, lights, World(color=(1, 1, 1))),
                     settings(samples=2, adaptive_threshold=0)).combined[:, :, :3] for parts in ((floor, cube), (cube, floor))]
    np.testing.assert_allclose(images[1], images[0], atol=1e-4)
    # 2 x 2 samples on 16 x 16 pixels: the mean moves with the sample pattern (0.737 jittered, 0.750
    # multi-jittered), far from the 1.20 of the bug
    assert images[1].mean() == pytest.approx(0.745, abs=0.015)
    assert images[1][6:10, 6:10].mean() < 0.5


def test_the_glass_probe_keeps_every_opaque_triangle_that_touches_glass():
    # _boxes_touching (which opaque triangles go into the probe BVH) against brute force: it may keep
    # more than needed, never fewer; with small boxes scattered in a large scene it keeps few.
    from tracer.coincident import _boxes_touching
    rng = np.random.default_rng(3)
    for big_targets in (0, 5):
        centres = rng.uniform(-50, 50, (400, 3))
        targets = (centres - rng.uniform(0.1, 1, (400, 3)), centres + rng.uniform(0.1, 1, (400, 3)))
        if big_targets:
            targets[1][:big_targets] += 30.0
        box_centres = rng.uniform(-60, 60, (5000, 3))
        boxes = (box_centres - rng.uniform(0.1, 2, (5000, 3)), box_centres + rng.uniform(0.1, 2, (5000, 3)))
        boxes[1][:10] += 100.0                              # a few huge boxes (a floor)
        truth = np.zeros(5000, bool)
        for low, high in zip(*targets):
            truth |= np.all((boxes[0] <= high) & (boxes[1] >= low), axis=1)
        kept = _boxes_touching(boxes, targets)
        assert np.all(kept[truth]), "a box touching glass was left out"
        assert kept.sum() < 0.5 * len(kept) and truth.sum() > 50


def test_the_glass_probe_of_a_scene_holds_every_opaque_triangle_near_glass():
    # The whole _build_probe (outcode cuts, then bounds) against brute force over triangle bounds, on
    # random triangles: a dense glass cloud over a large scattered opaque set, and the other way round.
    from tracer.integrator import _Context
    rng = np.random.default_rng(5)
    for glass_count, opaque_count, spread in ((20000, 300, 6), (300, 8000, 12)):
        count = glass_count + opaque_count
        centres = np.concatenate([rng.uniform(-2, 2, (glass_count, 3)), rng.uniform(-spread, spread, (opaque_count, 3))])
        vertices = (np.repeat(centres, 3, axis=0) + rng.uniform(-0.3, 0.3, (3 * count, 3))).astype(np.float32)
        triangles = np.arange(3 * count, dtype=np.int32).reshape(-1, 3)
        material = np.r_[np.ones(glass_count, np.int32), np.zeros(opaque_count, np.int32)]
        normals = np.tile(np.array([0, 0, 1], np.float32), (count, 3, 1))
        mesh = Mesh(vertices, triangles, normals, material)
        materials = Materials.make([material_row(), material_row(transmission_weight=1.0, roughness=0)])
        scene = Scene(mesh, materials, look_at((0, -60, 0), (0, 0, 0), width=4, height=4))
        context = _Context(scene, settings())
        corners = vertices[triangles]
        low, high = corners.min(axis=1), corners.max(axis=1)
        glass = material == 1
        # the glass triangles' largest ray offset (hits.triangle_offsets) and the relative part, four times
        margin = 4 * (context.tables.geometry.offset[glass].max()
                      + context.offset_relative * np.abs(corners[glass]).max())
        truth = np.zeros(count, bool)
        for o in np.flatnonzero(~glass):
            truth[o] = np.any(np.all((low[glass] - margin <= high[o]) & (high[glass] + margin >= low[o]), axis=1))
        kept = np.zeros(count, bool)
        kept[context.probe_ids] = True
        assert np.all(kept[truth]), "an opaque triangle near glass is missing from the probe"
        assert not np.any(kept[glass]) and 10 < truth.sum() <= kept.sum() < opaque_count
        # the glass triangles whose hits are probed: every one from which a probe (2 ray offsets / max(cos,
        # 0.05) around its hit: 10 margins at most) could reach a triangle of the probe, and not all
        reach = 10 * margin
        needed = np.zeros(count, bool)
        for g in np.flatnonzero(glass):
            needed[g] = np.any(np.all((low[kept] - reach <= high[g]) & (high[kept] + reach >= low[g]), axis=1))
        assert np.all(context.probed[needed]), "a glass triangle a probe could start from is not probed"
        assert not np.any(context.probed[~glass]) and 0 < needed.sum() <= context.probed.sum() < glass.sum()


def test_adaptive_supersampling_refines_uncertain_estimates_and_edges_not_sample_spread():
    # _needs_refining on hand-made 4 x 4 samples per pixel, in luminance mapped by L / (1 + L).
    from tracer.integrator import _needs_refining

    def pixel(mapped):     # grey samples whose mapped luminance is `mapped` (16,)
        value = np.asarray(mapped, np.float64) / (1.0 - np.asarray(mapped, np.float64))
        return np.repeat(value[:, None], 3, axis=1)

    cell = np.arange(16)
    half = (cell % 4 + cell // 4) % 2 == 0
    base = np.full(16, 0.4)
    # jointly stratified light: samples spread by 0.12 (more than 5 x 0.02, the edge test's factor before
    # 2026-12-17, less than its 8) but both halves see the same share of it
    spread = base + np.where(cell % 2 == 0, 0.06, -0.06)
    assert np.isclose(spread[half].mean(), spread[~half].mean())
    # the halves disagree by 0.008 (half-difference 0.004 > 0.02 / 6): the mean is uncertain
    uncertain = base + np.where(half, 0.004, -0.004)
    # an edge through the pixel, the same in both halves: samples 0.2 apart (> 8 x 0.02)
    edge = base + np.where(cell % 4 < 2, 0.1, -0.1)
    colors = np.stack([pixel(base), pixel(spread), pixel(uncertain), pixel(edge)])
    sides, refined = _needs_refining(colors, 4, 0.02)
    np.testing.assert_array_equal(refined, [False, False, True, True])
    # only the last holds an edge: between the film grid's second and third columns, so in both halves of
    # its rows (-y, +y) and in neither half of its columns (test_edges: the neighbours on those sides)
    np.testing.assert_array_equal(sides, [[False] * 4] * 3 + [[False, False, True, True]])
    # the test before (any two samples more than 0.02 apart) refined the spread pixel too
    assert spread.max() - spread.min() > 0.02
    # one sample per pixel: nothing to compare; 2 x 2 samples: any two more than the threshold apart
    sides, refined = _needs_refining(pixel([0.9])[None], 1, 0.02)
    assert not sides.any() and not refined.any()
    sides, refined = _needs_refining(np.stack([pixel([0.4, 0.41, 0.4, 0.41]), pixel([0.4, 0.43, 0.4, 0.4])]), 2, 0.02)
    np.testing.assert_array_equal(refined, [False, True])
    np.testing.assert_array_equal(sides, [[False] * 4, [True] * 4])


def _wall_foot_in_a_mirror(reflectance, lights=None):
    """The foot of the wall of test_world_light_is_occluded_like_cycles under a white world, seen in a small
    45-degree mirror 1 m above it, facing the camera (+x) and the floor (it hides 1e-5 of the floor point's
    cosine-weighted sky)."""
    floor = quad((0, 0, 0), (50, 0, 0), (0, 50, 0), material=0)
    wall = quad((0.0, 0, 25), (0, 50, 0), (0, 0, 25), material=1)
    size = 2e-3
    mirror = quad((1e-3, 0, 1), np.array((1, 0, 1)) * size / 2, (0, size, 0), material=2)
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)), material_row(diffuse_color=(0, 0, 0)),
                                material_row(diffuse_color=(0, 0, 0), mirror_color=(reflectance,) * 3, roughness=0)])
    camera = look_at((5, 0, 1), (1e-3, 0, 1), up=(0, 0, 1), projection=ORTHOGRAPHIC, ortho_scale=1e-4,
                     width=1, height=1, clip_start=0.01, clip_end=100)
    return Scene(merge(floor, wall, mirror), materials, camera, lights, World(color=(1, 1, 1)))


# the wall's foot and a point light beyond it, where the wall does not hide it
WALL_FOOT, LAMP = np.array([1e-3, 0, 0]), np.array([2.0, 0, 2.0])


def _lamp_term(power, lamp=LAMP, point=WALL_FOOT):
    """Lambert's term of a white floor (z = 0) at `point` under a point light of `power` at `lamp` (also a
    sphere light's there, wholly above the floor's horizon)."""
    distance2 = float(np.sum((lamp - point) ** 2))
    return 1.0 / np.pi * power / (4 * np.pi * distance2) * (lamp[2] / np.sqrt(distance2))


@pytest.mark.parametrize("reflectance", [1.0, 0.4])
def test_world_light_seen_in_a_mirror_takes_the_camera_budget_while_the_mirror_passes_half(reflectance):
    """The foot of the wall of test_world_light_is_occluded_like_cycles seen in a 45-degree mirror: E = L / 2
    still, times the mirror's reflectance. A mirror that passes at least half of the light
    (shading.FIRST_BUDGET_WEIGHT) shows the floor as the camera's own hits would: World Samples rays per hit
    (256); a darker one, a quarter of them (64), as below any other bounce; both stratified over the pixel's
    16 camera samples together."""
    result = render(_wall_foot_in_a_mirror(reflectance), settings(samples=4, env_samples=256, adaptive_threshold=0))
    assert result.combined[0, 0, 0] == pytest.approx(0.5 * reflectance, abs=0.02 * reflectance)
    # the camera's 16 samples hit the mirror (no world rays: it is not diffuse), their reflections the floor
    assert result.stats["shadow_rays"] == 16 * (256 if reflectance >= 0.5 else 256 // 4)



@pytest.mark.parametrize("power", [100.0, 1000.0, 3000.0])
def test_a_uniform_world_outshone_by_the_lamps_takes_a_quarter_of_its_rays(power):
    """The foot of the wall of test_world_light_is_occluded_like_cycles (the world brings L / 2) lit also by a
    point light beyond it: the lamp's Lambert term adds to the world's half. At a camera hit the world takes
    World Samples rays (256) where it brings at least a quarter of the hit's light were nothing in the way
    (shading.WORLD_FULL_SHARE: world albedo x L = 1 against the lamp's 0.22 and 2.2), and a quarter of them
    (64) where the lamp outshines it (6.7): either way stratified over the pixel's 16 camera samples, and the
    mean the same."""
    floor = quad((0, 0, 0), (50, 0, 0), (0, 50, 0), material=0)
    wall = quad((0.0, 0, 25), (0, 50, 0), (0, 0, 25), material=1)
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)), material_row(diffuse_color=(0, 0, 0))])
    scene = Scene(merge(floor, wall), materials, ortho_down(tuple(WALL_FOOT), 1.0, 1e-4, pixels=1),
                  Lights.make([light_row(position=tuple(LAMP), strength=power)]), World(color=(1, 1, 1)))
    result = render(scene, settings(samples=4, env_samples=256, adaptive_threshold=0))
    assert result.combined[0, 0, 0] == pytest.approx(0.5 + _lamp_term(power), abs=0.02)
    outshone = 1.0 < 0.25 * (1.0 + _lamp_term(power))
    assert outshone == (power == 3000.0)
    # the camera's 16 samples hit the floor: one shadow ray to the lamp (no size) and the world's rays each
    assert result.stats["shadow_rays"] == 16 * (1 + (256 // 4 if outshone else 256))


@pytest.mark.parametrize("reflectance", [1.0, 0.4])
def test_a_uniform_world_outshone_below_a_bounce_takes_one_ray(reflectance):
    """The scene of the test above (a point light 3x brighter than the world's light at the wall's foot) seen in
    the 45-degree mirror of test_world_light_seen_in_a_mirror_takes_the_camera_budget_while_the_mirror_passes_half:
    behind a mirror passing half the light the floor takes the camera hit's outshone count (a quarter of 256);
    behind a darker one, one ray instead of the deep hits' quarter. The value: the reflectance times the direct
    one (the world's half within the error of 16 stratified rays)."""
    scene = _wall_foot_in_a_mirror(reflectance, Lights.make([light_row(position=tuple(LAMP), strength=3000.0)]))
    result = render(scene, settings(samples=4, env_samples=256, adaptive_threshold=0))
    assert result.combined[0, 0, 0] / reflectance - _lamp_term(3000.0) == pytest.approx(0.5, abs=0.07)
    assert result.stats["shadow_rays"] == 16 * (1 + (256 // 4 if reflectance >= 0.5 else 1))


@pytest.mark.parametrize("reflectance", [1.0, 0.4])
def test_an_area_light_seen_in_a_mirror_takes_light_samples_where_the_mirror_passes_half(reflectance):
    """A floor point lit by a 0.5 x 0.5 m area light 2 m above it, seen in the 45-degree mirror of the test
    above: its irradiance as seen directly (16 x 16 points), times the reflectance. Behind a mirror that passes
    at least half of the light the hit takes Light Samples^2 (9) shadow rays to the lamp, as a camera hit does;
    behind a darker one, one (shading.light_points), the pixel's 16 camera samples stratifying them together."""
    lamp = light_row(kind="AREA", position=(1e-3, 0, 2), direction=(0, 0, -1), strength=100.0, size_u=0.5,
                     size_v=0.5)
    direct = render(floor_scene([lamp], center=(1e-3, 0, 0)),
                    settings(samples=2, light_samples=16, adaptive_threshold=0)).combined[0, 0, 0]
    floor = quad((0, 0, 0), (50, 0, 0), (0, 50, 0), material=0)
    size = 2e-3
    mirror = quad((1e-3, 0, 1), np.array((1, 0, 1)) * size / 2, (0, size, 0), material=1)
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)),
                                material_row(diffuse_color=(0, 0, 0), mirror_color=(reflectance,) * 3, roughness=0)])
    camera = look_at((5, 0, 1), (1e-3, 0, 1), up=(0, 0, 1), projection=ORTHOGRAPHIC, ortho_scale=1e-4,
                     width=1, height=1, clip_start=0.01, clip_end=100)
    scene = Scene(merge(floor, mirror), materials, camera, Lights.make([lamp]), World(color=(0, 0, 0)))
    result = render(scene, settings(samples=4, light_samples=3, adaptive_threshold=0))
    assert direct > 0.1
    assert result.combined[0, 0, 0] == pytest.approx(reflectance * direct, rel=0.01)
    assert result.stats["shadow_rays"] == 16 * (9 if reflectance >= 0.5 else 1)


# Two sphere lights (radius 0.3) above a white floor point at the origin: a bright one straight above it, and
# another 1 m aside whose strength the tests choose.
BRIGHT_LAMP, SIDE_LAMP, ORIGIN = np.array([0.0, 0, 2]), np.array([1.0, 0, 2]), np.zeros(3)


@pytest.mark.parametrize("power", [30.0, 300.0])
def test_a_lamp_outshone_at_a_diffuse_hit_takes_one_shadow_ray(power):
    """A lamp with a size whose light at a diffuse camera hit (from its centre, unblocked) is under a tenth of
    all the lamps' there (shading.LAMP_FULL_SHARE) takes one shadow ray per camera sample instead of Light
    Samples^2 (9), from the deep hits' table: the pixel's 16 camera samples stratify them together. The side
    lamp brings 2 % of the light at power 30 (one ray), 18 % at 300 (nine); the mean is the two terms' sum
    either way."""
    lamps = [light_row(position=tuple(BRIGHT_LAMP), strength=1000.0, radius=0.3),
             light_row(position=tuple(SIDE_LAMP), strength=power, radius=0.3)]
    result = render(floor_scene(lamps), settings(samples=4, light_samples=3, adaptive_threshold=0))
    bright, side = _lamp_term(1000.0, BRIGHT_LAMP, ORIGIN), _lamp_term(power, SIDE_LAMP, ORIGIN)
    assert result.combined[0, 0, 0] == pytest.approx(bright + side, rel=0.01)
    outshone = side < 0.1 * (bright + side)
    assert outshone == (power == 30.0)
    assert result.stats["shadow_rays"] == 16 * (9 + (1 if outshone else 9))


def test_an_outshone_lamp_half_hidden_keeps_its_mean():
    """The side lamp of the test above at power 30 (one shadow ray per camera sample), with a wall hiding about
    half of it from the floor point: the two lamps' light together is what each one gives alone (9 x 9 rays
    per camera sample, where no share is compared), within 3 % of the side lamp's term (its 16 rays stratified
    over its half-hidden disc)."""
    # a vertical wall at x = 0.7 from z = 1.4 up: the line to the side lamp's centre meets its lower edge
    wall = quad((0.7, 0, 2.9), (0, 1, 0), (0, 0, 1.5), material=1)
    mesh = merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0)), wall)
    materials = Materials.make([material_row(diffuse_color=(1, 1, 1)), material_row(diffuse_color=(0, 0, 0))])

    def lit(lamps, light_samples):
        scene = Scene(mesh, materials, ortho_down((0, 0, 0), 0.3, 1e-4, pixels=1), Lights.make(lamps),
                      World(color=(0, 0, 0)))
        return render(scene, settings(samples=4, light_samples=light_samples, adaptive_threshold=0))

    bright = light_row(position=tuple(BRIGHT_LAMP), strength=1000.0, radius=0.3)
    side = light_row(position=tuple(SIDE_LAMP), strength=30.0, radius=0.3)
    alone = [lit([lamp], 9).combined[0, 0, 0] for lamp in (bright, side)]
    both = lit([bright, side], 3)
    assert both.stats["shadow_rays"] == 16 * (9 + 1)
    # the wall hides part of the side lamp, none of the bright one
    assert 0.2 < alone[1] / _lamp_term(30.0, SIDE_LAMP, ORIGIN) < 0.8
    assert alone[0] == pytest.approx(_lamp_term(1000.0, BRIGHT_LAMP, ORIGIN), rel=0.01)
    assert both.combined[0, 0, 0] == pytest.approx(sum(alone), abs=0.03 * alone[1])


def test_a_glossy_hit_keeps_light_samples_for_every_lamp():
    """A floor with a rough coat sends glossy rays, which find the lamps too and weigh their light against the
    shadow rays' (multiple importance sampling by each lamp's count of them): every lamp keeps Light
    Samples^2 shadow rays there, however little light it brings."""
    lamps = [light_row(position=tuple(BRIGHT_LAMP), strength=1000.0, radius=0.3),
             light_row(position=tuple(SIDE_LAMP), strength=30.0, radius=0.3)]
    coated = material_row(diffuse_color=(0.8,) * 3, coat_weight=1.0, coat_ior=1.5, specular_color=(1, 1, 1),
                          roughness=0.5)
    scene = floor_scene(lamps)
    scene = Scene(scene.mesh, Materials.make([coated]), scene.camera, scene.lights, scene.world)
    result = render(scene, settings(samples=4, light_samples=3, glossy_samples=4, adaptive_threshold=0))
    assert result.stats["shadow_rays"] == 16 * (9 + 9)


@pytest.mark.parametrize("hidden", ["camera", "glossy", "transmission", "diffuse"])
def test_world_ray_visibility_hides_it_from_that_kind_of_ray_alone(hidden):
    """World.visibility, as Cycles' World > Ray Visibility: an ortho camera looks down at three strips under a
    uniform world L = (1, 0.5, 0.25): a sharp mirror (it shows L), a clear glass slab with nothing under it
    (refracted rays go out below: L), a white diffuse floor (L x albedo 0.8, world rays unoccluded), and a
    gap where camera rays miss (L). Hiding the world from one kind of ray blacks out that strip alone; the
    camera-missed gap stays opaque (alpha 1), as in Cycles."""
    from tracer.scene import VISIBLE_ALL, VISIBLE_CAMERA, VISIBLE_DIFFUSE, VISIBLE_GLOSSY, VISIBLE_TRANSMISSION
    bits = {"camera": VISIBLE_CAMERA, "glossy": VISIBLE_GLOSSY, "transmission": VISIBLE_TRANSMISSION,
            "diffuse": VISIBLE_DIFFUSE}
    materials = Materials.make([
        material_row(name="mirror", diffuse_color=(0, 0, 0), mirror_color=(1, 1, 1), roughness=0),
        material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1, ior=1.0, roughness=0),
        material_row(name="floor", diffuse_color=(0.8, 0.8, 0.8))])
    # four strips across x (each 1 wide): mirror, glass slab (index 1: reflection-free at IOR 1), floor, gap
    mesh = merge(quad((-1.5, 0, 0), (0.5, 0, 0), (0, 2, 0), material=0),
                 box((-0.5, 0, -0.2), (0.5, 2, 0.2), material=1),   # below the floor's and mirror's sky
                 quad((0.5, 0, 0), (0.5, 0, 0), (0, 2, 0), material=2))
    light = np.array([1.0, 0.5, 0.25])
    expected = {"mirror": light, "glass": light, "floor": 0.8 * light, "gap": light}
    seen_by = {"mirror": "glossy", "glass": "transmission", "floor": "diffuse", "gap": "camera"}
    world = World(color=light, visibility=VISIBLE_ALL & ~bits[hidden])
    camera = ortho_down((0, 0, 0), 5, 4, pixels=16)
    image = render(Scene(mesh, materials, camera, world=world),
                   settings(samples=2, env_samples=16, adaptive_threshold=0)).combined
    # 4 pixels per strip; the pixel filter (1.5 px wide) blends only the columns beside a strip's edges
    for strip, first in {"mirror": 0, "glass": 4, "floor": 8, "gap": 12}.items():
        want = np.zeros(3) if seen_by[strip] == hidden else expected[strip]
        close(image[4:12, first + 1:first + 3, :3], want, rtol=0.02, atol=1e-6)
        close(image[4:12, first + 1:first + 3, 3], 1.0)
