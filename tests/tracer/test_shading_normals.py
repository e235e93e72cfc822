"""Sharp glass whose shading normals disagree with its geometric normal, done as Cycles does it.

Cycles (4.2 to 5.x) on a sharp Glass BSDF with a smooth normal N_s:
- svm/closure.h gives the closure N = maybe_ensure_valid_specular_reflection(sd, N_s) (closure/bsdf_util.h):
  with the material's Bump Map Correction on (the default) and N_s != Ng, ensure_valid_specular_reflection
  raises N_s towards Ng until the mirror direction of the viewer is min(0.9 cos_g, 0.01) above the facet;
- the IOR is inverted on back faces (the geometric side decides entering or leaving);
- closure/bsdf_microfacet.h bsdf_microfacet_sample: H = N, the Fresnel split at wi.N, and a refracted direction
  on the viewer's side of the facet (or a reflected one below it) is not followed: that light is lost.

Each test is one glass sheet (a single interface, so the answer has one Fresnel term) seen straight down by an
orthographic camera: the world is blue, an emitting red plane lies parallel to the sheet on its far side. A
pixel is then (1 - F) red where the refracted ray is followed and F blue for the reflected one, with F the
dielectric Fresnel at the raised normal, computed here from the rules above with code of the test's own.
"""
import numpy as np
import pytest

from tracer import Materials, Scene, Settings, World, material_row, render
from tracer.bsdf import valid_reflection_normal
from tracer.scene import ORTHOGRAPHIC
from tracer.shapes import look_at, merge, quad

IOR = 1.5
WO = np.array([0.0, 0.0, 1.0])  # towards the camera


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def tilted(degrees):
    """A unit vector in the y-z plane, `degrees` from +z towards +y."""
    angle = np.radians(degrees)
    return np.array([0.0, np.sin(angle), np.cos(angle)])


def fresnel(cos_i, eta):
    """Unpolarised dielectric Fresnel (1 under total internal reflection)."""
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    if sin2_t >= 1.0:
        return 1.0
    cos_t = np.sqrt(1.0 - sin2_t)
    r_s = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    r_p = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (r_s * r_s + r_p * r_p)


def raised(geometric, wo, normal):
    """Cycles' rule by bisection (not its closed form): the normal between `geometric` and `normal`, in their
    plane, whose mirror direction of wo is exactly threshold above the facet; `normal` itself when its mirror
    direction already is."""
    threshold = min(0.9 * wo @ geometric, 0.01)

    def height(n):
        return (2.0 * (wo @ n) * n - wo) @ geometric

    if height(normal) >= threshold:
        return normal
    along = unit(normal - (normal @ geometric) * geometric)
    low, high = 0.0, np.arccos(np.clip(normal @ geometric, -1.0, 1.0))
    for _ in range(200):
        middle = 0.5 * (low + high)
        n = np.cos(middle) * geometric + np.sin(middle) * along
        low, high = (middle, high) if height(n) >= threshold else (low, middle)
    return np.cos(low) * geometric + np.sin(low) * along


def expected_pixel(geometric, normal, leaving):
    """(red, blue) of the sheet's pixel by Cycles' rules; also the raised normal and whether the refracted ray
    is followed."""
    n = raised(geometric, WO, normal)
    eta = 1.0 / IOR if leaving else IOR
    cos_i = WO @ n
    f = fresnel(cos_i, eta)
    followed = False
    if f < 1.0:
        cos_t = np.sqrt(1.0 - (1.0 - cos_i * cos_i) / (eta * eta))
        refracted = (cos_i / eta - cos_t) * n - WO / eta
        followed = refracted @ geometric < 0.0
    return ((1.0 - f) if followed else 0.0, f), n, followed


def render_sheet(geometric, normal, leaving):
    """The sheet through the origin facing the camera with `geometric` (its front the other way round when
    leaving), corner normals `normal` (the viewer's side), the red emitter 1 m behind it; 4 x 4 pixels."""
    geometric, normal = unit(geometric), unit(normal)
    across = 40.0 * unit(np.cross(geometric, (1.0, 0.0, 0.0)))
    along = np.array([-40.0 if leaving else 40.0, 0.0, 0.0])
    vertices, triangles, _, material, uv = quad((0, 0, 0), along, across, material=0)
    normals = np.broadcast_to(-normal if leaving else normal, (2, 3, 3)).astype(np.float32)
    emitter = quad(-geometric, 200.0 * np.array([1.0, 0.0, 0.0]), 200.0 * unit(np.cross(geometric, (1, 0, 0))),
                   material=1)
    mesh = merge((vertices, triangles, normals, material, uv), emitter)
    materials = Materials.make([
        material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=IOR, roughness=0.0),
        material_row(name="red light", diffuse_color=(0, 0, 0), emission=(1, 0, 0))])
    camera = look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0), projection=ORTHOGRAPHIC, ortho_scale=0.4, width=4,
                     height=4, clip_start=0.01, clip_end=100)
    scene = Scene(mesh, materials, camera, world=World(color=(0, 0, 1)))
    image = render(scene, Settings(samples=1, adaptive_threshold=0, threads=1, min_contribution=0)).combined
    return image[..., :3].reshape(-1, 3)


# (geometric normal towards the camera, shading normal on the camera's side, leaving the glass)
CASES = {
    # sane: the mirror direction of a normal tilted 20 degrees stays well above the facet, nothing changes
    "entering, tilted 20 degrees": (tilted(0), tilted(20), False),
    # a smooth-shaded cap's rim: tilted 50 degrees, the mirror direction would go 10 degrees below the facet;
    # the normal is raised to 44.7 degrees (mirror direction 0.01 above), F(44.7) instead of F(50)
    "entering, tilted 50 degrees": (tilted(0), tilted(50), False),
    # the viewer below the shading normal (wo.N_s = -0.2): raised as well, not replaced by the geometric normal
    "entering, viewer below the shading normal": (tilted(60), tilted(101.54), False),
    # leaving through a facet seen at cos 0.5 with wo.N_s = 0.9: refracted out, the usual split
    "leaving, refracted out": (tilted(60), tilted(25.84), True),
    # leaving through a facet seen at cos 0.2 with wo.N_s = 0.9: the refracted direction stays inside the
    # glass; Cycles does not follow it, so the light is F (reflected) alone
    "leaving, refracted direction on the wrong side": (tilted(78.46), tilted(25.84), True),
}
# what the tracer gave before it did as Cycles (raised only mapped normals, bent wrong-side directions back
# across the facet), measured: (red, blue)
BEFORE = {
    "entering, tilted 20 degrees": (0.9597, 0.0403),
    "entering, tilted 50 degrees": (0.9423, 0.0577),  # the mirror direction bent up, F(50 degrees)
    "entering, viewer below the shading normal": (0.9108, 0.0892),  # the geometric normal, F(60 degrees)
    "leaving, refracted out": (0.9537, 0.0463),
    "leaving, refracted direction on the wrong side": (0.9537, 0.0463),  # bent out of the glass, followed
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_sharp_glass_takes_the_raised_normal_and_drops_refraction_to_the_wrong_side(name):
    geometric, normal, leaving = CASES[name]
    (red, blue), _, followed = expected_pixel(unit(geometric), unit(normal), leaving)
    pixels = render_sheet(geometric, normal, leaving)
    print(f"{name}: red {pixels[:, 0].mean():.4f} blue {pixels[:, 2].mean():.4f} (expected {red:.4f}, {blue:.4f}; "
          f"before {BEFORE[name]})")
    np.testing.assert_allclose(pixels[:, 0], red, atol=2e-4)
    np.testing.assert_allclose(pixels[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(pixels[:, 2], blue, atol=2e-4)
    # energy: all of it where both directions are followed, only the reflected F where the refracted one is not
    assert pixels.sum(axis=1) == pytest.approx(np.full(16, 1.0 if followed else blue), abs=3e-4)


def test_the_cases_are_what_they_say():
    # the expectations themselves: which normals get raised and which refracted rays are dropped
    details = {name: expected_pixel(unit(g), unit(n), leaving) for name, (g, n, leaving) in CASES.items()}
    for name, (_, normal, followed) in details.items():
        was_raised = not np.allclose(normal, unit(CASES[name][1]))
        assert was_raised == (name in ("entering, tilted 50 degrees", "entering, viewer below the shading normal"))
        assert followed == (name != "leaving, refracted direction on the wrong side")
    # tilted 50 degrees: raised so that the mirror direction is 0.01 above the facet, cos_i = sqrt(0.505)
    normal = details["entering, tilted 50 degrees"][1]
    assert WO @ normal == pytest.approx(np.sqrt(0.505), abs=1e-9)
    assert np.degrees(np.arccos(WO @ normal)) == pytest.approx(44.71, abs=0.01)


def test_valid_reflection_normal_raises_just_enough_and_keeps_sane_normals():
    # Cycles' ensure_valid_specular_reflection: an untouched normal where the mirror direction is at least
    # min(0.9 cos_g, 0.01) above the facet; else a unit normal in the plane of N and Ng whose mirror direction
    # is exactly that high (within float64 rounding)
    generator = np.random.default_rng(7)
    raised_count = 0
    for _ in range(400):
        geometric = unit(generator.normal(size=3))
        wo = unit(generator.normal(size=3))
        if wo @ geometric < 0.0:
            wo = -wo
        normal = unit(generator.normal(size=3))
        if normal @ geometric < 0.05:
            continue
        result = np.array(valid_reflection_normal(tuple(geometric), tuple(wo), tuple(normal)))
        threshold = min(0.9 * wo @ geometric, 0.01)
        height = (2.0 * (wo @ normal) * normal - wo) @ geometric
        if height >= threshold:
            np.testing.assert_array_equal(result, normal)
            continue
        raised_count += 1
        assert np.linalg.norm(result) == pytest.approx(1.0, abs=1e-9)
        assert np.linalg.det(np.stack([result, normal, geometric])) == pytest.approx(0.0, abs=1e-9)
        assert (2.0 * (wo @ result) * result - wo) @ geometric == pytest.approx(threshold, abs=1e-7)
        assert result @ geometric > normal @ geometric
        np.testing.assert_allclose(result, raised(geometric, wo, normal), atol=1e-6)
    assert raised_count > 50
