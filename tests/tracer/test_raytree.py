"""The ray tree of one pixel (tracer.raytree, `python -m tracer trace-pixel`): splits with known answers (Fresnel
at normal incidence, Schlick, total internal reflection, dispersion), cuts where Max Depth and Min Contribution
must put them, and the sample's value in a render equal to the sum over its tree."""
import json
import math

import numpy as np
import pytest

from tracer import Lights, Materials, Scene, Settings, World, dispersive_ior, light_row, material_row, render
from tracer import raytree
from tracer.__main__ import main
from tracer.scene import ORTHOGRAPHIC
from tracer.shapes import box, look_at, merge, quad, sphere
from tracer.warmup import _scenes as warm_up_scenes

# the sum over a tree adds the same float64 terms as the render's film row, in another order
SUM_RTOL, SUM_ATOL = 1e-9, 1e-12


def exact_fresnel(cos_i, n):
    """Unpolarised dielectric Fresnel reflectance from the Fresnel equations (eta = n_t / n_i)."""
    sin_t = math.sqrt(1.0 - cos_i * cos_i) / n
    if sin_t >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin_t * sin_t)
    r_s = (cos_i - n * cos_t) / (cos_i + n * cos_t)
    r_p = (n * cos_i - cos_t) / (n * cos_i + cos_t)
    return 0.5 * (r_s * r_s + r_p * r_p)


def glass(ior=1.5, name="glass", **extra):
    return material_row(name=name, diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=ior, roughness=0.0, **extra)


def mirror(reflectance, name="mirror"):
    return material_row(name=name, diffuse_color=(0, 0, 0), mirror_color=(reflectance,) * 3, roughness=0.0)


def ray_camera(origin, direction):
    """A 1 x 1 orthographic camera whose pixel-centre ray starts at origin along direction."""
    origin, direction = np.asarray(origin, float), np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    up = (0, 0, 1) if abs(direction[2]) < 0.9 else (0, 1, 0)
    return look_at(origin, origin + direction, up=up, projection=ORTHOGRAPHIC, ortho_scale=1e-4, width=1, height=1,
                   clip_start=1e-4, clip_end=1000)


def ray_kinds(tree):
    return [node for node in tree.nodes if node["kind"] in raytree.RAY_KINDS]


def only_child(tree, node, kind):
    children = [child for child in tree.children(node) if child["kind"] == kind]
    assert len(children) == 1, f"#{node['id']} has {len(children)} {kind} children"
    return children[0]


def assert_sums(tree):
    """The pixel sample's value is the sum over the whole tree, and each subtree's radiance its own plus its
    children's."""
    np.testing.assert_allclose(tree.value, tree.render_value, rtol=SUM_RTOL, atol=SUM_ATOL)
    np.testing.assert_allclose(np.sum([node["direct"] for node in tree.nodes], axis=0), tree.value,
                               rtol=SUM_RTOL, atol=SUM_ATOL)
    for node in tree.nodes:
        children = tree.children(node)
        expected = node["direct"] + (np.sum([c["radiance"] for c in children], axis=0) if children else 0.0)
        np.testing.assert_allclose(node["radiance"], expected, rtol=SUM_RTOL, atol=SUM_ATOL)
        assert node["cut"] != "other", f"#{node['id']}: a ray cut for no reason the tree knows"


# -- splits with known answers ------------------------------------------------------------------------------

def head_on_sphere(ior, fresnel="EXACT"):
    # the camera on the sphere's axis: the centre pixel's centre ray meets it at normal incidence (at a vertex
    # of the UV sphere, whose corner normal is the exact radial one)
    scene = Scene(merge(sphere((0, 0, 0), 1.0, material=0, segments=64, rings=32)), Materials.make([glass(ior)]),
                  look_at((0, -5, 0), (0, 0, 0), width=9, height=9, lens=50), world=World(color=(0.3, 0.4, 0.5)))
    return raytree.trace_pixel(scene, 4, 4, settings=Settings(samples=1, fresnel=fresnel, roulette=0))


@pytest.mark.parametrize("ior", [1.33, 1.5, 2.42])
@pytest.mark.parametrize("fresnel", ["EXACT", "SCHLICK"])
def test_glass_sphere_head_on_splits_by_the_fresnel_reflectance_at_normal_incidence(ior, fresnel):
    tree = head_on_sphere(ior, fresnel)
    root = tree.root
    assert root["material"] == "glass" and root["front"]
    assert root["cos_theta"] == pytest.approx(1.0, abs=1e-6)
    # exact and Schlick agree at normal incidence: ((n - 1) / (n + 1))^2
    f0 = ((ior - 1) / (ior + 1)) ** 2
    assert root["eta"] == pytest.approx(ior, rel=1e-6)
    assert root["fresnel"] == pytest.approx(f0, abs=1e-6)
    reflection, refraction = only_child(tree, root, "reflection"), only_child(tree, root, "refraction")
    np.testing.assert_allclose(reflection["weight"], f0, atol=1e-6)
    np.testing.assert_allclose(refraction["weight"], 1 - f0, atol=1e-6)
    # straight through: the refracted ray keeps the direction, meets the back of the sphere from inside
    np.testing.assert_allclose(refraction["direction"], root["direction"], atol=1e-5)
    assert refraction["front"] is False and refraction["eta"] == pytest.approx(1 / ior, rel=1e-6)
    # clear glass loses nothing: the world comes through whole (Min Contribution ends the chain at 1e-3)
    np.testing.assert_allclose(tree.value, (0.3, 0.4, 0.5), rtol=1e-3)


@pytest.mark.parametrize("fresnel", ["EXACT", "SCHLICK"])
def test_oblique_split_is_the_exact_fresnel_or_schlicks(fresnel):
    # a glass slab met at 60 degrees, where exact (0.0892 at IOR 1.5) and Schlick (0.0700) differ
    angle = math.radians(60)
    direction = (math.sin(angle), 0.0, -math.cos(angle))
    scene = Scene(merge(box((0, 0, 0), (5, 5, 1))), Materials.make([glass(1.5)]),
                  ray_camera(np.array([0, 0, 1.0]) - 3 * np.array(direction), direction), world=World(color=(1, 1, 1)))
    tree = raytree.trace_pixel(scene, 0, 0, settings=Settings(samples=1, fresnel=fresnel))
    root = tree.root
    assert root["cos_theta"] == pytest.approx(0.5, abs=1e-6)
    expected = exact_fresnel(0.5, 1.5) if fresnel == "EXACT" else 0.04 + 0.96 * 0.5 ** 5
    assert expected == pytest.approx(0.0892 if fresnel == "EXACT" else 0.07, abs=1e-4)
    assert root["fresnel"] == pytest.approx(expected, abs=1e-6)
    np.testing.assert_allclose(only_child(tree, root, "reflection")["weight"], expected, atol=1e-6)
    refraction = only_child(tree, root, "refraction")
    np.testing.assert_allclose(refraction["weight"], 1 - expected, atol=1e-6)
    # Snell: sin(theta_t) = sin(60) / 1.5
    sin_t = math.hypot(refraction["direction"][0], refraction["direction"][1])
    assert sin_t == pytest.approx(math.sin(angle) / 1.5, abs=1e-6)


def test_the_glass_reflection_takes_its_own_tint_and_the_refraction_the_transmission_colour():
    # Cycles' Principled tints a glass's reflection by Specular Tint and its refraction by sqrt(Base Color):
    # the reflection weight is F x reflection colour, the refraction's (1 - F) x transmission colour, per channel
    angle = math.radians(60)
    direction = (math.sin(angle), 0.0, -math.cos(angle))
    tinted = glass(1.5, transmission_color=(0.2, 0.6, 1.0), glass_reflection_color=(1.0, 0.5, 0.25))
    scene = Scene(merge(box((0, 0, 0), (5, 5, 1))), Materials.make([tinted]),
                  ray_camera(np.array([0, 0, 1.0]) - 3 * np.array(direction), direction), world=World(color=(1, 1, 1)))
    tree = raytree.trace_pixel(scene, 0, 0, settings=Settings(samples=1))
    f = exact_fresnel(0.5, 1.5)
    np.testing.assert_allclose(only_child(tree, tree.root, "reflection")["weight"], f * np.array([1.0, 0.5, 0.25]),
                               atol=1e-6)
    np.testing.assert_allclose(only_child(tree, tree.root, "refraction")["weight"],
                               (1 - f) * np.array([0.2, 0.6, 1.0]), atol=1e-6)
    # without a reflection colour of its own a glass reflects in its one colour, as Cycles' Glass BSDF
    plain = Materials.make([glass(1.5, transmission_color=(0.2, 0.6, 1.0))])
    np.testing.assert_allclose(plain.glass_reflection_color[0], (0.2, 0.6, 1.0))


def test_inside_glass_beyond_the_critical_angle_everything_reflects():
    # A ray enters the top of a glass cube at 60 degrees (refracted to 35.26) and meets the cube's side at
    # 54.74 degrees from its normal, beyond the critical angle asin(1 / 1.5) = 41.81: total internal reflection.
    angle = math.radians(60)
    direction = np.array([math.sin(angle), 0.0, -math.cos(angle)])
    scene = Scene(merge(box((0, 0, 0), 1.0)), Materials.make([glass(1.5)]),
                  ray_camera(np.array([0.5, 0, 1.0]) - 2 * direction, direction), world=World(color=(1, 1, 1)))
    tree = raytree.trace_pixel(scene, 0, 0, settings=Settings(samples=1))
    inside = only_child(tree, tree.root, "refraction")
    assert inside["front"] is False
    np.testing.assert_allclose(inside["hit"][0], 1.0, atol=1e-5)      # on the side x = 1
    assert inside["cos_theta"] == pytest.approx(math.cos(math.radians(54.7356)), abs=1e-5)
    assert inside["eta"] == pytest.approx(1 / 1.5, rel=1e-6)
    assert inside["total_internal_reflection"] and inside["cut"] == "total internal reflection"
    assert inside["fresnel"] == 1.0
    assert [child["kind"] for child in tree.children(inside)] == ["reflection"]
    np.testing.assert_allclose(only_child(tree, inside, "reflection")["weight"], 1.0, atol=1e-7)
    # nothing was cut by a limit: there is no refraction to cut
    assert inside["cut_rays"] == []
    # the reflected ray then leaves through the bottom at 35.26 degrees (below the critical angle)
    bottom = only_child(tree, inside, "reflection")
    assert not bottom["total_internal_reflection"] and bottom["hit"][2] == pytest.approx(-1.0, abs=1e-5)
    assert len([c for c in tree.children(bottom) if c["kind"] == "refraction"]) == 1


def dispersive_scene():
    angle = math.radians(50)
    direction = (math.sin(angle), 0.0, -math.cos(angle))
    ior = dispersive_ior(1.5, 20)
    scene = Scene(merge(box((0, 0, 0), (5, 5, 1))), Materials.make([glass(ior)]),
                  ray_camera(np.array([0, 0, 1.0]) - 3 * np.array(direction), direction), world=World(color=(1, 1, 1)))
    return scene, ior, angle


def test_dispersive_glass_refracts_each_channel_on_a_ray_of_its_own():
    scene, ior, angle = dispersive_scene()
    tree = raytree.trace_pixel(scene, 0, 0, settings=Settings(samples=1))
    root = tree.root
    np.testing.assert_allclose(root["eta"], ior, rtol=1e-6)
    expected = [exact_fresnel(math.cos(angle), n) for n in ior]
    np.testing.assert_allclose(root["fresnel"], expected, atol=1e-6)
    refractions = [child for child in tree.children(root) if child["kind"] == "refraction"]
    assert [child["channel"] for child in refractions] == ["R", "G", "B"]
    for channel, (child, n) in enumerate(zip(refractions, ior)):
        # each carries its own channel only, (1 - F) of it, bent by its own IOR
        weight = np.zeros(3)
        weight[channel] = 1 - expected[channel]
        np.testing.assert_allclose(child["weight"], weight, atol=1e-6)
        sin_t = math.hypot(child["direction"][0], child["direction"][1])
        assert sin_t == pytest.approx(math.sin(angle) / n, abs=1e-6)
    # blue bends most
    assert math.hypot(*refractions[2]["direction"][:2]) < math.hypot(*refractions[0]["direction"][:2])
    # one reflection for all three channels, F per channel
    np.testing.assert_allclose(only_child(tree, root, "reflection")["weight"], expected, atol=1e-6)


# -- cuts ---------------------------------------------------------------------------------------------------

def mirror_corridor(reflectance, length=5.0):
    """Two mirrors facing each other at y = -1 and y = 1 along x in [-length, length]; the camera ray starts
    between them at 30 degrees from the y axis, so it advances 2 tan(30) = 1.155 along x per bounce."""
    mesh = merge(quad((0, 1, 0), (0, 0, 1), (length, 0, 0), material=0),
                 quad((0, -1, 0), (length, 0, 0), (0, 0, 1), material=0))
    angle = math.radians(30)
    return Scene(mesh, Materials.make([mirror(reflectance)]),
                 ray_camera((0, 0, 0), (math.sin(angle), math.cos(angle), 0)), world=World(color=(1, 0.5, 0.25)))


def chain(tree):
    """The ray nodes from the camera on, each the only child of the one before."""
    nodes = [tree.root]
    while True:
        children = [child for child in tree.children(nodes[-1]) if child["kind"] in raytree.RAY_KINDS]
        if not children:
            return nodes
        assert len(children) == 1
        nodes.append(children[0])


def test_mirror_chain_multiplies_the_reflectance_bounce_by_bounce():
    # hits at x = 0.577, 1.732, 2.887, 4.041; the fifth would be at 5.196, past the mirrors' end: it escapes
    tree = raytree.trace_pixel(mirror_corridor(0.9), 0, 0, settings=Settings(samples=1, min_contribution=0))
    nodes = chain(tree)
    assert [node["kind"] for node in nodes] == ["camera"] + ["reflection"] * 4
    assert [node["depth"] for node in nodes] == [0, 1, 2, 3, 4]
    for depth, node in enumerate(nodes[:4]):
        # (each bounce starts its ray an offset of 2e-5 x the scene's size off the mirror)
        assert node["hit"][0] == pytest.approx(math.tan(math.radians(30)) * (1 + 2 * depth), abs=1e-3)
        assert node["material"] == "mirror" and node["cut"] == "none"
        np.testing.assert_allclose(node["reflectance"], 0.9, atol=1e-7)
    for depth, node in enumerate(nodes[1:], start=1):
        np.testing.assert_allclose(node["weight"], 0.9, atol=1e-6)
        np.testing.assert_allclose(node["throughput"], 0.9 ** depth, rtol=1e-6)
    assert nodes[-1]["cut"] == "escaped" and nodes[-1]["hit"] is None
    np.testing.assert_allclose(tree.value, 0.9 ** 4 * np.array([1, 0.5, 0.25]), rtol=1e-6)
    np.testing.assert_allclose(nodes[-1]["direct"], tree.value, rtol=1e-12)


@pytest.mark.parametrize("max_depth", [0, 1, 2, 3])
def test_max_depth_cuts_the_chain_at_that_depth(max_depth):
    tree = raytree.trace_pixel(mirror_corridor(0.9), 0, 0,
                               settings=Settings(samples=1, max_depth=max_depth, min_contribution=0))
    nodes = chain(tree)
    assert len(nodes) == max_depth + 1 and nodes[-1]["depth"] == max_depth
    last = nodes[-1]
    assert last["cut"] == "max depth"
    assert [ray["kind"] for ray in last["cut_rays"]] == ["reflection"]
    np.testing.assert_allclose(last["cut_rays"][0]["throughput"], 0.9 ** (max_depth + 1), rtol=1e-6)
    assert all(node["cut"] == "none" for node in nodes[:-1])
    # the chain never reaches the world: black
    np.testing.assert_array_equal(tree.value, 0.0)


@pytest.mark.parametrize("min_contribution, depth", [(0.3, 1), (0.1, 3), (0.05, 4), (0.01, 6)])
def test_min_contribution_cuts_the_first_ray_that_would_carry_less(min_contribution, depth):
    # reflectance 1/2: the ray at depth d carries 2^-d; the last one traced is the deepest with 2^-d >= the limit
    tree = raytree.trace_pixel(mirror_corridor(0.5, length=50), 0, 0,
                               settings=Settings(samples=1, min_contribution=min_contribution))
    nodes = chain(tree)
    assert nodes[-1]["depth"] == depth
    assert 0.5 ** depth >= min_contribution > 0.5 ** (depth + 1)
    last = nodes[-1]
    assert last["cut"] == "min contribution"
    assert [ray["reason"] for ray in last["cut_rays"]] == ["min contribution"]
    np.testing.assert_allclose(last["cut_rays"][0]["throughput"], 0.5 ** (depth + 1), rtol=1e-6)


def test_roulette_carries_a_weak_ray_on_at_its_threshold_or_ends_it():
    # reflectance 1/2, Roulette 0.1, no Min Contribution: the rays at depth 1-3 carry 2^-d >= 0.1 whole; the one
    # at depth 4 (1/16) goes on with probability 0.625 carrying 0.1 (x 1.6), every later one (0.05 when drawn)
    # with 1/2 carrying 0.1 (x 2). The pixel's 16 camera samples each draw their own.
    ends = []
    for sample in range(16):
        tree = raytree.trace_pixel(mirror_corridor(0.5, length=50), 0, 0, sample=sample,
                                   settings=Settings(samples=4, min_contribution=0, roulette=0.1))
        nodes = chain(tree)
        assert all(node["cut"] != "other" for node in tree.nodes)
        for node in nodes[:4]:
            assert not node.get("rouletted")
            np.testing.assert_allclose(node["throughput"], 0.5 ** node["depth"], rtol=1e-6)
        for node in nodes[4:]:
            assert node["rouletted"] == pytest.approx(1.6 if node["depth"] == 4 else 2.0, rel=1e-5)
            np.testing.assert_allclose(node["throughput"], 0.1, rtol=1e-5)
        last = nodes[-1]
        assert last["cut"] == "roulette" and [ray["reason"] for ray in last["cut_rays"]] == ["roulette"]
        np.testing.assert_allclose(last["cut_rays"][0]["throughput"], 0.0625 if last["depth"] == 3 else 0.05,
                                   rtol=1e-5)
        assert "roulette: went on" in tree.text() or last["depth"] == 3
        ends.append(last["depth"])
    # some chains end at the first draw, some go on past it
    assert min(ends) == 3 and max(ends) >= 5


# -- the tree adds up to the pixel ---------------------------------------------------------------------------

def lit_scene():
    """Glass, a mirror, a rough metal and a diffuse floor under a hard point light, a soft point light, an area
    light, an emissive quad and a world: every kind of shadow ray and the probes."""
    mesh = merge(quad((0, 0, -1.0), (8, 0, 0), (0, 8, 0), material=1),
                 sphere((0, 0, 0), 1.0, material=0, segments=48, rings=24),
                 sphere((2.2, 0.5, -0.3), 0.7, material=3, segments=32, rings=16),
                 quad((-2.2, 0.8, 0), (0, 0.6, 0.6), (0.8, 0, 0), material=4),
                 quad((0, 0, 3.0), (0.5, 0, 0), (0, -0.5, 0), material=2))
    materials = Materials.make([glass(1.5), material_row(name="floor", diffuse_color=(0.7, 0.5, 0.3)),
                                material_row(name="lamp", diffuse_color=(0, 0, 0), emission=(5, 5, 5)),
                                material_row(name="metal", diffuse_color=(0, 0, 0), metal_weight=1.0,
                                             metal_color=(0.9, 0.6, 0.3), roughness=0.3),
                                mirror(0.8)])
    lights = Lights.make([light_row(kind="POINT", position=(2, -3, 4), strength=800),
                          light_row(kind="POINT", position=(-2, -3, 4), strength=800, radius=0.3),
                          light_row(kind="AREA", position=(0, -2, 3), direction=(0, 0, -1), strength=300)])
    camera = look_at((0, -6, 1.5), (0, 0, -0.3), width=16, height=12, lens=30)
    return Scene(mesh, materials, camera, lights, world=World(color=(0.3, 0.4, 0.5)))


def test_every_pixel_sample_is_the_sum_over_its_tree():
    tracer = raytree.PixelTracer(lit_scene(), Settings(samples=2))
    kinds = set()
    for y in range(0, 12, 2):
        for x in range(0, 16, 3):
            tree = tracer.trace(x, y, sample=(x + y) % 4)
            assert_sums(tree)
            kinds |= {node["kind"] for node in tree.nodes}
    assert kinds == {"camera", "reflection", "glossy", "refraction", "shadow", "emitter", "world", "probe"}


def test_shadow_rays_go_to_the_light_they_are_counted_for():
    # lit_scene's hard point light at (2, -3, 4), the soft one of radius 0.3 at (-2, -3, 4), the 1 x 1 area light
    # about (0, -2, 3) and the emissive quad about (0, 0, 3): where each shadow ray ends (it stops just short of
    # its light), and the world rays never end
    tracer = raytree.PixelTracer(lit_scene(), Settings(samples=2))
    ends = {"shadow": [], "emitter": []}
    for x, y, sample in [(2, 10, 0), (8, 11, 1), (13, 9, 2), (6, 6, 3), (10, 3, 0)]:
        for node in tracer.trace(x, y, sample=sample).nodes:
            if node["kind"] in ("shadow", "emitter"):
                ends[node["kind"]].append((node["light"], node["hit"]))
            elif node["kind"] == "world":
                assert node["reach"] is None and node["hit"] is None and node["light"] is None
    lamps = [end for light, end in ends["shadow"] if light == 0]
    soft = [end for light, end in ends["shadow"] if light == 1]
    area = [end for light, end in ends["shadow"] if light == 2]
    # (Light Samples^2 = 9 to each light with a size from a camera hit, one from a hit below a bounce)
    assert len(lamps) >= 5 and len(soft) >= 9 * 3 and len(area) >= 9 * 3
    np.testing.assert_allclose(lamps, np.broadcast_to((2, -3, 4), (len(lamps), 3)), atol=0.01)
    assert np.all(np.abs(np.linalg.norm(np.subtract(soft, (-2, -3, 4)), axis=1) - 0.3) < 0.01)
    assert np.all(np.abs(np.subtract(area, (0, -2, 3))) < (0.51, 0.51, 0.01))
    assert [light for light, _ in ends["emitter"]] == [None] * len(ends["emitter"]) and len(ends["emitter"]) >= 27
    assert np.all(np.abs(np.subtract([end for _, end in ends["emitter"]], (0, 0, 3))) < (0.51, 0.51, 0.01))


@pytest.mark.parametrize("index", [0, 1], ids=["emitter scene", "alpha scene"])
def test_the_warm_up_scenes_add_up_too(index):
    # tracer.warmup's two scenes take every path a render takes: material programs, textures, an HDRI world,
    # every light type, rough glass, alpha (transparent rays and shadows)
    scene = warm_up_scenes()[index]
    tracer = raytree.PixelTracer(scene)
    kinds = set()
    for y in range(scene.camera.height):
        for x in range(0, scene.camera.width, 2):
            tree = tracer.trace(x, y, sample=(x // 2 + y) % 4)
            assert_sums(tree)
            kinds |= {node["kind"] for node in tree.nodes}
    assert {"camera", "reflection", "glossy", "refraction", "shadow", "world"} <= kinds
    assert ("transparent" in kinds) == (index == 1)


def test_growing_the_film_rows_changes_nothing():
    # a tree of more nodes than the film rows the recorder starts with is traced again with more
    scene = lit_scene()
    small = raytree.PixelTracer(scene, Settings(samples=2), capacity=8).trace(8, 9, sample=1)
    large = raytree.PixelTracer(scene, Settings(samples=2)).trace(8, 9, sample=1)
    assert len(small.nodes) == len(large.nodes) > 8
    np.testing.assert_array_equal(small.value, large.value)


def test_the_pixel_centre_ray_is_the_render_of_a_vanishing_filter():
    # With a filter 1e-4 px wide and Samples 1 the render's only camera ray goes through the pixel's centre: the
    # centre ray's tree sums to that pixel (the path differs from it by 1e-4 px, so to 1e-3 off edges).
    scene = lit_scene()
    settings = Settings(samples=1, filter_width=1e-4, adaptive_threshold=0, threads=1)
    image = render(scene, settings).combined
    tracer = raytree.PixelTracer(scene, settings)
    for x, y in [(3, 8), (8, 5), (12, 7), (8, 10)]:
        tree = tracer.trace(x, y)
        assert tree.sample is None and tree.render_value is None
        np.testing.assert_allclose(tree.value, image[scene.camera.height - 1 - y, x, :3], rtol=1e-3, atol=1e-5)


def test_the_tree_follows_the_scenes_shadow_setting():
    scene = lit_scene()
    tree = raytree.trace_pixel(scene, 8, 11, sample=0, settings=Settings(samples=2, shadows=False))
    assert_sums(tree)
    # Shadows off: the lamps and emitters light the floor unoccluded, straight into its own radiance; the world
    # light stays occluded (its rays are not shadow rays of a lamp)
    assert tree.root["material"] == "floor"
    assert {node["kind"] for node in tree.children(tree.root)} == {"world"}
    assert np.all(tree.root["direct"] > 0)


def test_shadow_rays_are_blocked_exactly_where_the_sphere_is_in_the_way():
    # a glass ball of radius 0.5 over a floor, a hard light 4 m above its centre: a floor hit's shadow ray is
    # blocked where the segment to the light passes within 0.5 of the centre (the tessellated sphere deviates
    # from that by less than 0.01, so hits that close to the edge are left out)
    centre, radius, lamp = np.array([0, 0, 1.0]), 0.5, np.array([0, 0, 5.0])
    scene = Scene(merge(quad((0, 0, 0), (6, 0, 0), (0, 6, 0), material=1), sphere(centre, radius, material=0)),
                  Materials.make([glass(1.5), material_row(name="floor")]),
                  look_at((0, -4, 3), (0, 0, 0), width=12, height=12, lens=40),
                  Lights.make([light_row(kind="POINT", position=lamp, strength=500)]), World(color=(0, 0, 0)))
    tracer = raytree.PixelTracer(scene, Settings(samples=1, env_samples=0))
    outcomes = []
    for y in range(12):
        for x in range(12):
            tree = tracer.trace(x, y)
            if tree.root["material"] != "floor":
                continue
            point = tree.root["hit"]
            to_lamp = (lamp - point) / np.linalg.norm(lamp - point)
            closest = np.linalg.norm(np.cross(centre - point, to_lamp))
            if abs(closest - radius) < 0.01:
                continue
            (shadow,) = [node for node in tree.children(tree.root) if node["kind"] == "shadow"]
            assert shadow["light"] == 0 and np.all(shadow["carried"] > 0)
            blocked = closest < radius
            assert shadow["blocked"] == (1.0 if blocked else 0.0)
            if blocked:
                assert shadow["blocker"]["material"] == "glass"
                # the first crossing of the ball along the segment
                along = np.dot(centre - point, to_lamp) - math.sqrt(radius ** 2 - closest ** 2)
                assert shadow["blocker"]["distance"] == pytest.approx(along, abs=0.01)
                np.testing.assert_array_equal(shadow["direct"], 0.0)
            else:
                np.testing.assert_allclose(shadow["direct"], shadow["carried"], rtol=1e-12)
            outcomes.append(blocked)
    assert outcomes.count(True) >= 4 and outcomes.count(False) >= 20


def test_pixels_outside_the_frame_and_unknown_samples_are_errors():
    scene = lit_scene()
    with pytest.raises(raytree.SceneError, match="outside"):
        raytree.trace_pixel(scene, 16, 0)
    with pytest.raises(raytree.SceneError, match="4 stratified samples"):
        raytree.trace_pixel(scene, 0, 0, sample=4, settings=Settings(samples=2))


# -- the command line -----------------------------------------------------------------------------------------

def test_trace_pixel_command_prints_the_tree_and_writes_json(tmp_path, capsys):
    scene = lit_scene()
    path = tmp_path / "scene.npz"
    scene.save(path)
    out = tmp_path / "tree.json"
    assert main(["trace-pixel", str(path), "8", "5", "--sample", "2", "--samples", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("pixel (8, 5) from the top left, sample 2")
    data = json.loads(out.read_text())
    expected = raytree.trace_pixel(scene, 8, 5, sample=2, settings=Settings(samples=2))
    assert data["format"] == "whitted-ray-tree" and data["pixel"] == [8, 5] and data["sample"] == 2
    np.testing.assert_allclose(data["value"], expected.value, rtol=1e-12)
    np.testing.assert_allclose(data["render_value"], data["value"], rtol=SUM_RTOL, atol=SUM_ATOL)
    assert data["nodes"] == len(expected.nodes)
    # grouped, a hit's shadow rays to one light share a line; one line per ray with --every-shadow-ray
    assert main(["trace-pixel", str(path), "8", "5", "--sample", "2", "--samples", "2", "--every-shadow-ray"]) == 0
    every = capsys.readouterr().out.splitlines()
    assert len(every) == 3 + data["nodes"] > len(text.splitlines())
    assert [int(line.split("#")[1].split()[0]) for line in every[3:]][:2] == [0, 1]
    # --table: a header and one row per ray after the tree, each row's id and parent
    assert main(["trace-pixel", str(path), "8", "5", "--sample", "2", "--samples", "2", "--table"]) == 0
    table = capsys.readouterr().out.split("\n\n")[1].splitlines()
    assert table[0].split()[:3] == ["id", "parent", "kind"] and len(table) == 1 + data["nodes"]
    assert [row.split()[:2] for row in table[1:3]] == [["0", "-"], ["1", "0"]]

    def walk(node):
        yield node
        for child in node["children"]:
            yield from walk(child)

    nodes = list(walk(data["tree"]))
    assert len(nodes) == data["nodes"]
    fields = {"id", "parent", "kind", "depth", "origin", "direction", "hit", "object", "material", "cos_theta", "eta",
              "fresnel", "weight", "throughput", "radiance", "cut", "children"}
    assert all(fields <= set(node) for node in nodes)
    np.testing.assert_allclose(np.sum([node["direct"] for node in nodes], axis=0), data["value"], rtol=SUM_RTOL)


def test_trace_pixel_counts_rows_from_the_top(tmp_path, capsys):
    # the camera looks at the horizon over a floor: the top row sees the sky, the bottom row the floor
    scene = Scene(merge(quad((0, 0, 0), (50, 0, 0), (0, 50, 0))), Materials.make([material_row(name="floor")]),
                  look_at((0, -5, 1), (0, 0, 1), width=5, height=5), world=World(color=(0.2, 0.3, 0.4)))
    path = tmp_path / "floor.npz"
    scene.save(path)
    assert main(["trace-pixel", str(path), "2", "0"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("pixel (2, 0) from the top left, the pixel centre") and "cut: escaped" in lines[2]
    assert main(["trace-pixel", str(path), "2", "4", "--every-shadow-ray"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "hit [floor]" in lines[2] and len(lines) == 3 + 16     # 16 world rays, one line each
    assert main(["trace-pixel", str(path), "5", "0"]) == 2
    assert "outside the 5 x 5 frame" in capsys.readouterr().err
