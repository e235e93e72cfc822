"""Analytic checks of reflection, refraction and Fresnel (tolerances: float64 round-off, 1e-12 unless stated)."""
import numpy as np
import pytest

from tracer import optics
from tracer.scene import dispersive_ior


def incident(theta):
    """wo at angle theta from the normal +Z, in the xz plane; pointing away from the surface."""
    theta = np.atleast_1d(theta)
    return np.stack([-np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)


def normal(count):
    return np.tile([0.0, 0.0, 1.0], (count, 1))


def test_reflection_is_v_minus_2_v_dot_n_n():
    rng = np.random.default_rng(1)
    n = optics.normalize(rng.normal(size=(100, 3)))
    d = optics.normalize(rng.normal(size=(100, 3)))
    d = np.where((optics.dot(d, n) < 0)[:, None], d, -d)  # incoming, towards the surface
    r = optics.reflect_rows(-d, n)
    np.testing.assert_allclose(r, d - 2 * optics.dot(d, n)[:, None] * n, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(optics.dot(r, n), -optics.dot(d, n), atol=1e-12)


@pytest.mark.parametrize("eta", [1.5, 1.33, 1 / 1.5, 2.4])
def test_snell_law_and_unit_length(eta):
    theta = np.linspace(0, 1.5, 40)
    wo = incident(theta)
    wt, cos_t, tir = optics.refract_rows(wo, normal(len(theta)), np.full(len(theta), eta))
    ok = ~tir
    np.testing.assert_allclose(np.linalg.norm(wt[ok], axis=1), 1, atol=1e-12)
    sin_t = np.hypot(wt[ok, 0], wt[ok, 1])
    # sin(theta_t) / sin(theta_i) = eta_i / eta_t = 1 / eta
    np.testing.assert_allclose(sin_t, np.sin(theta[ok]) / eta, atol=1e-12)
    assert np.all(wt[ok, 2] < 0), "the transmitted ray goes through the surface"
    np.testing.assert_allclose(cos_t[ok], -wt[ok, 2], atol=1e-12)
    # the transmitted ray stays in the plane of incidence, on the far side of the normal
    np.testing.assert_allclose(wt[ok, 1], 0, atol=1e-12)
    assert np.all(wt[ok & (theta > 0), 0] > 0)


def test_refraction_matches_the_closed_form_of_the_issue():
    eta_r = 1 / 1.5
    wo = incident(np.array([0.3, 0.7]))
    n = normal(2)
    cos = optics.dot(wo, n)
    expected = (eta_r * cos - np.sqrt(1 - eta_r**2 * (1 - cos**2)))[:, None] * n - eta_r * wo
    wt, _, _ = optics.refract_rows(wo, n, np.full(2, 1.5))
    np.testing.assert_allclose(wt, expected, atol=1e-12)


def test_critical_angle_gives_total_internal_reflection():
    eta = 1 / 1.5  # leaving glass into air
    critical = np.arcsin(1 / 1.5)
    theta = np.array([critical - 1e-6, critical + 1e-6, 1.2])
    _, _, tir = optics.refract_rows(incident(theta), normal(3), np.full(3, eta))
    assert tir.tolist() == [False, True, True]
    f = optics.fresnel_dielectric_rows(np.cos(theta), eta)
    assert f[0] < 1 and f[1] == 1 and f[2] == 1
    assert optics.fresnel_dielectric_schlick_rows(np.cos(theta[1:]), eta).tolist() == [1, 1]


@pytest.mark.parametrize("eta", [1.5, 1.33, 2.0])
def test_exact_fresnel_known_values(eta):
    r0 = ((eta - 1) / (eta + 1)) ** 2
    assert optics.fresnel_dielectric_rows(np.array([1.0]), eta)[0] == pytest.approx(r0, abs=1e-12)
    # leaving the medium at normal incidence reflects the same
    assert optics.fresnel_dielectric_rows(np.array([1.0]), 1 / eta)[0] == pytest.approx(r0, abs=1e-12)
    brewster = np.arctan(eta)
    r_s, r_p = optics.fresnel_polarized(np.array([np.cos(brewster)]), eta)
    assert abs(r_p[0]) < 1e-12 and abs(r_s[0]) > 0.05
    # grazing incidence reflects everything
    assert optics.fresnel_dielectric_rows(np.array([0.0]), eta)[0] == pytest.approx(1.0, abs=1e-12)


def test_exact_fresnel_against_a_textbook_value():
    # Air to glass n = 1.5 at 45 degrees: Rs = 0.0920, Rp = 0.00846, mean 0.0502 (Hecht).
    f = optics.fresnel_dielectric_rows(np.array([np.cos(np.pi / 4)]), 1.5)[0]
    assert f == pytest.approx(0.05023, abs=5e-5)


def test_reflected_plus_transmitted_is_one():
    theta = np.linspace(0, np.pi / 2, 50)
    for eta in (1.5, 1 / 1.5):
        reflected = optics.fresnel_dielectric_rows(np.cos(theta), eta)
        _, cos_t, tir = optics.refract_rows(incident(theta), normal(len(theta)), np.full(len(theta), eta))
        # transmitted power fraction from the amplitude coefficients: T = 1 - R must equal
        # (eta cos_t / cos_i)(ts^2 + tp^2)/2 from the Fresnel transmission amplitudes
        cos_i = np.cos(theta)
        ok = ~tir & (cos_i > 1e-6)
        t_s = 2 * cos_i / (cos_i + eta * cos_t)
        t_p = 2 * cos_i / (eta * cos_i + cos_t)
        transmitted = eta * cos_t / cos_i * 0.5 * (t_s**2 + t_p**2)
        np.testing.assert_allclose(reflected[ok] + transmitted[ok], 1, atol=1e-9)


def test_schlick_endpoints():
    for eta in (1.5, 1.33):
        r0 = optics.schlick_r0(eta)
        assert optics.fresnel_schlick_rows(np.array([1.0]), r0)[0] == pytest.approx(r0, abs=1e-15)
        assert optics.fresnel_schlick_rows(np.array([0.0]), r0)[0] == pytest.approx(1.0, abs=1e-15)
        assert optics.fresnel_dielectric_schlick_rows(np.array([1.0]), eta)[0] == pytest.approx(r0, abs=1e-15)
    f0 = np.array([[0.9, 0.6, 0.2]])
    np.testing.assert_allclose(optics.fresnel_schlick_rows(np.array([1.0]), f0), f0)
    np.testing.assert_allclose(optics.fresnel_schlick_rows(np.array([0.0]), f0), 1.0)


def test_schlick_uses_the_air_side_angle_when_leaving():
    # Leaving glass at theta_i, the air-side angle is theta_t: Schlick there equals Schlick entering at theta_t.
    theta_t = 0.6
    theta_i = np.arcsin(np.sin(theta_t) / 1.5)
    leaving = optics.fresnel_dielectric_schlick_rows(np.array([np.cos(theta_i)]), 1 / 1.5)[0]
    entering = optics.fresnel_dielectric_schlick_rows(np.array([np.cos(theta_t)]), 1.5)[0]
    assert leaving == pytest.approx(entering, abs=1e-12)
    # and it stays within 0.01 of the exact value at moderate angles
    assert leaving == pytest.approx(optics.fresnel_dielectric_rows(np.array([np.cos(theta_t)]), 1.5)[0], abs=0.01)


def test_dispersive_ior_from_abbe_number():
    bk7 = dispersive_ior(1.5168, 64.17)
    assert bk7[0] < bk7[1] < bk7[2], "blue bends more than red"
    # (n_F - n_C) = (n_d - 1) / V for the fitted curve, evaluated at the F and C lines
    d, f, c = 0.5876, 0.4861, 0.6563
    b = (1.5168 - 1) / 64.17 / (1 / f**2 - 1 / c**2)
    assert bk7[1] == pytest.approx(1.5168 + b * (1 / 0.55**2 - 1 / d**2), abs=1e-6)
    np.testing.assert_array_equal(dispersive_ior(1.5, 0), [1.5, 1.5, 1.5])


def test_joint_stratification_puts_one_point_of_a_pixel_in_every_cell():
    from tracer import sampling
    keys = sampling.hash32(np.arange(4), 7)
    for group in (12345, 777, 2**31 + 5):
        groups = np.full(4, group, np.uint32)
        points = sampling.joint(groups, np.arange(4), 4, 4, sampling.LIGHT, keys)
        assert points.shape == (16, 2) and points.min() >= 0 and points.max() < 1
        # the per-pixel rotation moves whole cells: every cell of the 4 x 4 grid holds exactly one point
        cells = np.floor(points * 4).astype(int)
        assert sorted(cells[:, 0] + 4 * cells[:, 1]) == list(range(16))
    assert sampling.grid_shape(8) == (4, 2) and sampling.grid_shape(7) == (7, 1)


def test_joint_stratification_integrates_a_function_that_does_not_wrap_as_exact_strata_do():
    """The mean of u * v (1/4 over the square) from a pixel's 16 x 4 joint points, over 2000 pixels. Exact
    8 x 8 jittered strata give a standard deviation of sqrt(sum of the cells' variances) / 64 =
    sqrt(64 (1/8)^2 / 12 x 2/3) / 64 = 0.0037; a fractional per-pixel shift, which splits a column and a
    row of cells across the square's edges, gave 0.013."""
    from tracer import sampling
    pixels, count, per_sample = 2000, 16, 4
    groups = np.repeat(sampling.hash32(np.arange(pixels), 3), count)
    strata = np.tile(np.arange(count), pixels)
    keys = sampling.hash32(np.arange(pixels * count), 11)
    points = sampling.joint(groups, strata, count, per_sample, sampling.LIGHT, keys).astype(np.float64)
    estimates = (points[:, 0] * points[:, 1]).reshape(pixels, -1).mean(axis=1)
    assert abs(estimates.mean() - 0.25) < 3 * 0.0037 / np.sqrt(pixels)
    assert estimates.std() == pytest.approx(0.0037, rel=0.15)


def ggx_albedo_by_quadrature(cos_o, alpha, eta, steps=800):
    """The directional albedo of a GGX reflection lobe with dielectric Fresnel, integrated over wi on a
    midpoint grid in (cos_i, phi): sum of D G2 F / (4 cos_o) dw. Independent of the visible-normal sampling."""
    cos_i = (np.arange(steps) + 0.5) / steps
    phi = (np.arange(2 * steps) + 0.5) / (2 * steps) * 2 * np.pi
    cos_i, phi = (a.ravel() for a in np.meshgrid(cos_i, phi))
    sin_i = np.sqrt(1 - cos_i**2)
    wi = np.stack([sin_i * np.cos(phi), sin_i * np.sin(phi), cos_i], axis=1)
    wo = np.array([np.sqrt(1 - cos_o**2), 0.0, cos_o])
    half = optics.normalize(wi + wo)
    a2 = alpha * alpha
    cos_h = half[:, 2]
    distribution = a2 / (np.pi * (cos_h**2 * (a2 - 1) + 1) ** 2)
    fresnel = optics.fresnel_dielectric_rows(half @ wo, eta)
    integrand = distribution * optics.ggx_masking_shadowing_rows(cos_i, np.full_like(cos_i, cos_o), a2) * fresnel / (4 * cos_o)
    return integrand.sum() * (1.0 / steps) * (2 * np.pi / (2 * steps))


@pytest.mark.parametrize("cos_o", [0.26, 0.5, 0.9])
def test_rough_dielectric_layer_albedo_matches_quadrature(cos_o):
    # Roughness 0.5 (alpha 0.25), IOR 1.5: the Principled floor of textured_floor_spot_area. At 15 degrees
    # above the floor (cos_o 0.26) the lobe reflects 0.116, not F(cos_o) = 0.252: the diffuse base below
    # keeps 88 %, as Cycles renders it (Cycles 0.819 vs Whitted 0.830 for base 0.8 under a white world).
    # Tolerance: the 48 x 48 visible-normal table and the 800 x 1600 grid agree to 1e-3 absolute.
    expected = ggx_albedo_by_quadrature(cos_o, 0.25, 1.5)
    assert optics.ggx_dielectric_albedo(np.array([cos_o]), 0.25, 1.5)[0] == pytest.approx(expected, abs=1e-3)


def test_rough_dielectric_layer_albedo_tends_to_fresnel_when_smooth():
    cos_o = np.array([0.2, 0.5, 1.0])
    albedo = optics.ggx_dielectric_albedo(cos_o, 0.0025, 1.5)
    np.testing.assert_allclose(albedo, optics.fresnel_dielectric_rows(cos_o, 1.5), rtol=1e-2)
    # rougher lobes lose more at grazing angles (masking), never gain
    assert optics.ggx_dielectric_albedo(np.array([0.2]), 0.5, 1.5)[0] < optics.ggx_dielectric_albedo(
        np.array([0.2]), 0.1, 1.5)[0] < optics.fresnel_dielectric_rows(np.array([0.2]), 1.5)[0]


def test_height_correlated_masking_shadowing():
    # G2 = 1 / (1 + Lambda_i + Lambda_o); Lambda = (sqrt(1 + alpha^2 tan^2) - 1) / 2; 1 at normal incidence
    assert optics.ggx_masking_shadowing_rows(np.array([1.0]), np.array([1.0]), 0.3)[0] == pytest.approx(1.0)
    cos = 0.5
    tan2 = (1 - cos**2) / cos**2
    lam = 0.5 * (np.sqrt(1 + 0.09 * tan2) - 1)
    assert optics.ggx_masking_shadowing_rows(np.array([cos]), np.array([1.0]), 0.09)[0] == pytest.approx(1 / (1 + lam))
