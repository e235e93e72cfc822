"""Reflection, refraction, Fresnel and GGX: scalar kernels on 3-tuples (tracer.vector), and the same over
arrays for set-up and tests (the *_rows functions).

Conventions (pbrt's): wo points away from the surface, n is the unit normal on wo's side
(dot(wo, n) >= 0). eta is the relative index of refraction eta_t / eta_i across the boundary,
seen from the side wo lies on: entering glass of IOR 1.5 from air, eta = 1.5; leaving it, 1 / 1.5.
"""
import functools
import math

import numpy as np

from . import vector
from .jit import device, kernel


def dot(a, b):
    """Row-wise dot product of (n, 3) arrays -> (n,).

    Column by column: about twice as fast as einsum on (n, 3) float32 rows with numpy 1.26.
    """
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def scale_rows(v, s):
    """v (n, 3) times s (n,) row by row, i.e. v * s[:, None].

    numpy 1.26 (Blender's) runs that broadcast three numbers at a time per row; three strided column
    products are two to three times faster, and this is on every bounce of every ray batch.
    """
    out = np.empty(v.shape, np.result_type(v, s))
    for d in range(3):
        np.multiply(v[:, d], s, out=out[:, d])
    return out


def normalize(v):
    """(n, 3) -> (n, 3) unit rows; zero rows stay zero."""
    length = np.sqrt(dot(v, v))
    one = np.ones((), length.dtype)
    return scale_rows(v, one / np.where(length > 0, length, one))


@device
def reflect(wo, n):
    """Mirror direction of wo about n: R = 2 (wo.n) n - wo, i.e. d - 2 (d.n) n with d = -wo (3-tuples)."""
    return vector.sub(vector.scale(n, 2.0 * vector.dot(wo, n)), wo)


@device
def refract(wo, n, eta):
    """Snell refraction of wo through the boundary with normal n (3-tuples, dot(wo, n) >= 0), eta the
    relative IOR eta_t / eta_i. Returns (total_internal, wt, cos_theta_t): wt the unit transmitted direction,
    T = (eta_r cos_i - cos_t) n - eta_r wo with eta_r = 1 / eta; wt undefined under total internal reflection.
    """
    cos_theta_i = min(max(vector.dot(wo, n), 0.0), 1.0)
    eta_r = 1.0 / eta
    sin2_theta_t = eta_r * eta_r * (1.0 - cos_theta_i * cos_theta_i)
    if sin2_theta_t >= 1.0:
        return True, wo, 0.0
    cos_theta_t = math.sqrt(1.0 - sin2_theta_t)
    wt = vector.sub(vector.scale(n, eta_r * cos_theta_i - cos_theta_t), vector.scale(wo, eta_r))
    return False, vector.normalize(wt), cos_theta_t


@device
def fresnel_dielectric(cos_theta_i, eta):
    """Exact unpolarised Fresnel reflectance F = (Rs^2 + Rp^2) / 2 of a dielectric boundary (Cycles' Glass).

    cos_theta_i: cosine on the incident side, >= 0; eta: relative IOR eta_t / eta_i. 1 under total internal
    reflection.
    """
    cos_theta_i = min(max(cos_theta_i, 0.0), 1.0)
    sin2_theta_t = (1.0 - cos_theta_i * cos_theta_i) / (eta * eta)
    if sin2_theta_t >= 1.0:
        return 1.0
    cos_theta_t = math.sqrt(1.0 - sin2_theta_t)
    r_s = (cos_theta_i - eta * cos_theta_t) / max(cos_theta_i + eta * cos_theta_t, 1e-30)
    r_p = (eta * cos_theta_i - cos_theta_t) / max(eta * cos_theta_i + cos_theta_t, 1e-30)
    return 0.5 * (r_s * r_s + r_p * r_p)


@device
def schlick_weight(cos_theta):
    """(1 - cos)^5, Schlick's edge term."""
    m = 1.0 - min(max(cos_theta, 0.0), 1.0)
    return m * m * m * m * m


@device
def fresnel_schlick(cos_theta, f0):
    """Schlick's approximation F0 + (1 - F0)(1 - cos)^5 for one F0."""
    return f0 + (1.0 - f0) * schlick_weight(cos_theta)


@device
def fresnel_schlick3(cos_theta, f0):
    """fresnel_schlick per channel of a colour F0 (3-tuple)."""
    weight = schlick_weight(cos_theta)
    return f0[0] + (1.0 - f0[0]) * weight, f0[1] + (1.0 - f0[1]) * weight, f0[2] + (1.0 - f0[2]) * weight


@device
def fresnel_dielectric_schlick(cos_theta_i, eta):
    """Schlick for a dielectric boundary, with theta taken on the air (lower-IOR) side.

    Leaving the denser medium (eta < 1) the air-side angle is the transmitted one; beyond the critical
    angle the reflectance is 1. Same arguments as fresnel_dielectric.
    """
    cos_theta_i = min(max(cos_theta_i, 0.0), 1.0)
    sin2_theta_t = (1.0 - cos_theta_i * cos_theta_i) / (eta * eta)
    if sin2_theta_t >= 1.0:
        return 1.0
    cos_air = cos_theta_i if eta >= 1.0 else math.sqrt(1.0 - sin2_theta_t)
    r0 = (eta - 1.0) / (eta + 1.0)
    return fresnel_schlick(cos_air, r0 * r0)


@device
def fresnel(cos_theta_i, eta, schlick):
    """The dielectric Fresnel reflectance the render is set to: Schlick's or the exact one."""
    if schlick:
        return fresnel_dielectric_schlick(cos_theta_i, eta)
    return fresnel_dielectric(cos_theta_i, eta)


# -- the same on arrays, for set-up and tests --------------------------------------------------------------

@kernel
def _reflect_rows(wo, n, out):
    for i in range(len(out)):
        vector.store(out, i, reflect(vector.load(wo, i), vector.load(n, i)))


@kernel
def _refract_rows(wo, n, eta, out, cos_theta_t, total_internal):
    for i in range(len(out)):
        total_internal[i], wt, cos_theta_t[i] = refract(vector.load(wo, i), vector.load(n, i), eta[i])
        vector.store(out, i, wt)


@kernel
def _fresnel_rows(cos_theta, eta, kind, out):
    for i in range(len(out)):
        if kind == 0:
            out[i] = fresnel_dielectric(cos_theta[i], eta[i])
        elif kind == 1:
            out[i] = fresnel_dielectric_schlick(cos_theta[i], eta[i])
        else:
            out[i] = fresnel_schlick(cos_theta[i], eta[i])


def _rows(*arrays):
    """float64 C-contiguous copies of arrays broadcast together, flattened, and their common shape."""
    broadcast = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in arrays))
    return [np.array(a, np.float64).ravel() for a in broadcast], broadcast[0].shape


def _vectors(*arrays):
    broadcast = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in arrays))
    return [np.array(a, np.float64).reshape(-1, 3) for a in broadcast]


def reflect_rows(wo, n):
    """reflect of unit vectors wo, n (n, 3): (n, 3) float64."""
    wo, n = _vectors(wo, n)
    out = np.empty_like(wo)
    _reflect_rows(wo, n, out)
    return out


def refract_rows(wo, n, eta):
    """refract of rows: wo, n (n, 3), eta (n,). Returns (wt (n, 3), cos_theta_t (n,), total_internal (n,))."""
    wo, n = _vectors(wo, n)
    (eta,), _ = _rows(np.broadcast_to(np.asarray(eta, np.float64), len(wo)))
    out, cos_theta_t, total_internal = np.empty_like(wo), np.empty(len(wo)), np.empty(len(wo), np.bool_)
    _refract_rows(wo, n, eta, out, cos_theta_t, total_internal)
    return out, cos_theta_t, total_internal


def _fresnel_array(cos_theta, eta, kind):
    (cos_theta, eta), shape = _rows(cos_theta, eta)
    out = np.empty(len(cos_theta))
    _fresnel_rows(cos_theta, eta, kind, out)
    return out.reshape(shape)


def fresnel_dielectric_rows(cos_theta_i, eta):
    """fresnel_dielectric over arrays (broadcast together)."""
    return _fresnel_array(cos_theta_i, eta, 0)


def fresnel_dielectric_schlick_rows(cos_theta_i, eta):
    """fresnel_dielectric_schlick over arrays (broadcast together)."""
    return _fresnel_array(cos_theta_i, eta, 1)


def fresnel_schlick_rows(cos_theta, f0):
    """fresnel_schlick over arrays; f0 (n,) or (n, 3) with cos_theta (n,)."""
    f0 = np.asarray(f0, np.float64)
    cos_theta = np.asarray(cos_theta, np.float64)
    if f0.ndim == 2:
        cos_theta = cos_theta[:, None]
    return _fresnel_array(cos_theta, f0, 2)


def fresnel_polarized(cos_theta_i, eta):
    """The amplitude ratios (r_s, r_p) behind fresnel_dielectric, for tests (Brewster: r_p = 0)."""
    cos_theta_i = np.clip(cos_theta_i, 0.0, 1.0)
    cos_theta_t = np.sqrt(np.maximum(1.0 - (1.0 - cos_theta_i**2) / np.square(eta), 0.0))
    r_s = (cos_theta_i - eta * cos_theta_t) / (cos_theta_i + eta * cos_theta_t)
    r_p = (eta * cos_theta_i - cos_theta_t) / (eta * cos_theta_i + cos_theta_t)
    return r_s, r_p


def schlick_r0(eta):
    """Reflectance at normal incidence, ((eta - 1) / (eta + 1))^2; symmetric in eta and 1 / eta."""
    return ((eta - 1.0) / (eta + 1.0)) ** 2


# -- GGX microfacets (Cycles' glossy lobes) ------------------------------------------------------------

@device
def ggx_lambda(cos_theta, alpha2):
    """Smith's Lambda of GGX for a direction at cos_theta > 0 to the normal; alpha2 = alpha^2."""
    cos2 = max(cos_theta * cos_theta, 1e-12)
    return 0.5 * (math.sqrt(1.0 + alpha2 * max(1.0 / cos2 - 1.0, 0.0)) - 1.0)


@device
def ggx_masking_shadowing(cos_i, cos_o, alpha2):
    """The height-correlated Smith term G2 = 1 / (1 + Lambda_i + Lambda_o) (Heitz 2014), as Cycles uses."""
    return 1.0 / (1.0 + ggx_lambda(cos_i, alpha2) + ggx_lambda(cos_o, alpha2))


@device
def ggx_distribution(cos_n_h, alpha2):
    """GGX (Trowbridge-Reitz) D(h) at cos(n, h)."""
    denominator = cos_n_h * cos_n_h * (alpha2 - 1.0) + 1.0
    return alpha2 / (math.pi * denominator * denominator)


@kernel
def _ggx_rows(cos_i, cos_o, alpha2, kind, out):
    for i in range(len(out)):
        if kind == 0:
            out[i] = ggx_lambda(cos_i[i], alpha2[i])
        else:
            out[i] = ggx_masking_shadowing(cos_i[i], cos_o[i], alpha2[i])


def ggx_lambda_rows(cos_theta, alpha2):
    """ggx_lambda over arrays (broadcast together)."""
    (cos_theta, alpha2), shape = _rows(cos_theta, alpha2)
    out = np.empty(len(cos_theta))
    _ggx_rows(cos_theta, cos_theta, alpha2, 0, out)
    return out.reshape(shape)


def ggx_masking_shadowing_rows(cos_i, cos_o, alpha2):
    """ggx_masking_shadowing over arrays (broadcast together)."""
    (cos_i, cos_o, alpha2), shape = _rows(cos_i, cos_o, alpha2)
    out = np.empty(len(cos_i))
    _ggx_rows(cos_i, cos_o, alpha2, 1, out)
    return out.reshape(shape)


@device
def visible_normal(normal, wo, alpha, u, v):
    """A microfacet normal of the GGX lobe of roughness alpha about a unit normal, drawn from the normals
    visible from wo (Heitz 2018, "Sampling the GGX Distribution of Visible Normals"): density
    G1(wo) D(h) max(wo.h, 0) / cos_o. Sampled so, a lobe's f cos_i / pdf is F G2 / G1(wo), at most F: no
    rare heavy samples at grazing views, where drawing D(h) cos(h) gave weights up to 1 / cos_o."""
    tangent, bitangent = vector.frame(normal)
    # wo in the normal's frame, stretched to the hemisphere configuration (alpha 1)
    x, y = alpha * vector.dot(wo, tangent), alpha * vector.dot(wo, bitangent)
    z = max(vector.dot(wo, normal), 1e-6)
    length = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / length, y / length, z / length
    across = x * x + y * y
    if across > 0.0:
        inverse = 1.0 / math.sqrt(across)
        t1 = (-y * inverse, x * inverse, 0.0)
    else:
        t1 = (1.0, 0.0, 0.0)
    t2 = (y * t1[2] - z * t1[1], z * t1[0] - x * t1[2], x * t1[1] - y * t1[0])
    # a point on the disk, its second coordinate warped to the visible half of the projected hemisphere
    radius = math.sqrt(u)
    cos_phi, sin_phi = vector.turn(v)
    p1, p2 = radius * cos_phi, radius * sin_phi
    s = 0.5 * (1.0 + z)
    p2 = (1.0 - s) * math.sqrt(max(1.0 - p1 * p1, 0.0)) + s * p2
    p3 = math.sqrt(max(1.0 - p1 * p1 - p2 * p2, 0.0))
    hx = p1 * t1[0] + p2 * t2[0] + p3 * x
    hy = p1 * t1[1] + p2 * t2[1] + p3 * y
    hz = p1 * t1[2] + p2 * t2[2] + p3 * z
    # unstretched back to the lobe's roughness
    hx, hy, hz = alpha * hx, alpha * hy, max(hz, 0.0)
    length = math.sqrt(hx * hx + hy * hy + hz * hz)
    if length <= 0.0:
        return normal
    hx, hy, hz = hx / length, hy / length, hz / length
    return (tangent[0] * hx + bitangent[0] * hy + normal[0] * hz,
            tangent[1] * hx + bitangent[1] * hy + normal[1] * hz,
            tangent[2] * hx + bitangent[2] * hy + normal[2] * hz)


@kernel
def _visible_normal_rows(cos_o, alpha, u, v, out):
    for i in range(len(out)):
        sin_o = math.sqrt(max(1.0 - cos_o[i] * cos_o[i], 0.0))
        vector.store(out, i, visible_normal((0.0, 0.0, 1.0), (sin_o, 0.0, np.float64(cos_o[i])), alpha,
                                            np.float64(u[i]), np.float64(v[i])))


def ggx_visible_normals(cos_o, alpha, u, v):
    """Microfacet normals (n, 3) in the local frame (normal +z, wo in the xz plane with wo.x >= 0) drawn from
    the distribution of normals visible from wo (visible_normal), for uniform numbers u, v (n,)."""
    (cos_o, u, v), _ = _rows(cos_o, u, v)
    out = np.empty((len(cos_o), 3))
    _visible_normal_rows(cos_o, float(alpha), u, v, out)
    return out


ALBEDO_GRID_SIZE = 64


def ggx_dielectric_albedo_grid(count=ALBEDO_GRID_SIZE):
    """The cos_o points (count,) the albedo tables are computed at: uniform on [0, 1], the first at 1e-4."""
    cos_o = np.linspace(0.0, 1.0, count)
    cos_o[0] = 1e-4
    return cos_o


def _visible_normal_samples(alpha, count, strata):
    """The albedo tables' quadrature points: for each cos_o of the grid (count,), strata x strata stratified
    GGX visible normals. Returns cos_o (count,) and, one row per point (count x strata^2), mu = cos_o, wo
    (in the x-z plane), the microfacet normal half and cos(wo, half) (0 at the least)."""
    cos_o = ggx_dielectric_albedo_grid(count)
    grid = (np.arange(strata) + 0.5) / strata
    u, v = (a.ravel() for a in np.meshgrid(grid, grid))
    mu = np.repeat(cos_o, len(u))
    half = ggx_visible_normals(mu, alpha, np.tile(u, count), np.tile(v, count))
    wo = np.stack([np.sqrt(1.0 - mu * mu), np.zeros_like(mu), mu], axis=-1)
    return cos_o, mu, wo, half, np.maximum(dot(wo, half), 0.0)


def _ggx_albedo_quadrature(alpha, count, strata):
    """(cos_o grid (count,), cos(wo, h) (count, strata^2), weights (count, strata^2)): stratified
    visible-normal quadrature of one GGX reflection lobe; the mean of F(wo.h) x weight over a row is the
    lobe's directional albedo at that cos_o with Fresnel F (weight = G2 / G1(wo), 0 below the horizon)."""
    cos_o, mu, _, half, cos_oh = _visible_normal_samples(alpha, count, strata)
    cos_i = 2.0 * cos_oh * half[:, 2] - mu
    alpha2 = alpha * alpha
    weight = np.where(cos_i > 0, ggx_masking_shadowing_rows(np.maximum(cos_i, 1e-6), mu, alpha2)
                      * (1.0 + ggx_lambda_rows(mu, alpha2)), 0.0)
    return cos_o, cos_oh.reshape(count, -1), weight.reshape(count, -1)


@functools.lru_cache(maxsize=256)
def _ggx_glass_albedo_table(alpha, eta, schlick, count=ALBEDO_GRID_SIZE, strata=48):
    """(cos_o grid (count,), E (count,)): the directional albedo of a rough GGX glass (reflection and
    refraction at each microfacet, split by its dielectric Fresnel of relative IOR eta, no radiance scaling by
    eta^2 as Cycles), what single scattering keeps of the light from wo; Cycles' glass scales both lobes by
    1 / E (its multiscatter energy preservation)."""
    cos_o, mu, wo, half, cos_oh = _visible_normal_samples(alpha, count, strata)
    alpha2 = alpha * alpha
    fresnel = (fresnel_dielectric_schlick_rows if schlick else fresnel_dielectric_rows)(cos_oh, np.float64(eta))
    g1 = 1.0 + ggx_lambda_rows(mu, alpha2)          # 1 / G1(wo)
    reflected = 2.0 * cos_oh[:, None] * half - wo
    cos_r = reflected[:, 2]
    reflect = np.where(cos_r > 0, fresnel * ggx_masking_shadowing_rows(np.maximum(cos_r, 1e-6), mu, alpha2) * g1, 0.0)
    refracted, _, total = refract_rows(wo, half, np.full(len(mu), eta))
    cos_t = -refracted[:, 2]
    refract = np.where(~total & (cos_t > 0),
                       (1.0 - fresnel) * ggx_masking_shadowing_rows(np.maximum(cos_t, 1e-6), mu, alpha2) * g1, 0.0)
    return cos_o, (reflect + refract).reshape(count, -1).mean(axis=1)


def ggx_glass_albedo(cos_o, alpha, eta, schlick=False):
    """_ggx_glass_albedo_table at cos_o (n,) for one alpha and relative IOR eta (entering: the IOR; leaving:
    its inverse). Tends to 1 as alpha -> 0."""
    grid, albedo = _ggx_glass_albedo_table(float(alpha), float(eta), bool(schlick))
    return np.interp(np.clip(cos_o, 0.0, 1.0), grid, albedo).astype(np.float32)


@functools.lru_cache(maxsize=128)
def _ggx_dielectric_albedo_table(alpha, eta, schlick, count=ALBEDO_GRID_SIZE, strata=48):
    """(cos_o grid (count,), albedo (count,)) of one GGX lobe with the dielectric Fresnel of eta."""
    cos_o, cos_oh, weight = _ggx_albedo_quadrature(alpha, count, strata)
    fresnel = (fresnel_dielectric_schlick_rows if schlick else fresnel_dielectric_rows)(cos_oh, np.float64(eta))
    return cos_o, (fresnel * weight).mean(axis=1)


@functools.lru_cache(maxsize=128)
def _ggx_energy_tables(alpha, count=ALBEDO_GRID_SIZE, strata=48):
    """(cos_o grid, E (count,), E5 (count,)) from one quadrature: the albedo of a GGX lobe with F = 1, and
    with "Fresnel" (1 - wo.h)^5, Schlick's edge term."""
    cos_o, cos_oh, weight = _ggx_albedo_quadrature(alpha, count, strata)
    return cos_o, weight.mean(axis=1), ((1.0 - cos_oh) ** 5 * weight).mean(axis=1)


def ggx_schlick_edge_albedo(cos_o, alpha):
    """E5(cos_o): with ggx_albedo E, a GGX lobe with Schlick's Fresnel of F0 has the albedo F0 E + (1 - F0) E5
    (Schlick is linear in F0), so one pair of tables serves every colour of a rough metal."""
    grid, _, edge = _ggx_energy_tables(float(alpha))
    return np.interp(np.clip(cos_o, 0.0, 1.0), grid, edge).astype(np.float32)


def ggx_dielectric_albedo(cos_o, alpha, eta, schlick=False):
    """Directional albedo of a GGX reflection lobe (alpha, one value) with the dielectric Fresnel of eta
    (one value): the share of light from wo (cos_o (n,)) it reflects, what a layer of it takes away from
    the diffuse base below (Cycles' Principled layering). Tends to F(cos_o) as alpha -> 0.
    """
    grid, albedo = _ggx_dielectric_albedo_table(float(alpha), float(eta), bool(schlick))
    return np.interp(np.clip(cos_o, 0.0, 1.0), grid, albedo).astype(np.float32)


# -- energy lost by single scattering (Cycles' multiscatter GGX) ----------------------------------------

def ggx_albedo(cos_o, alpha):
    """Directional albedo E(cos_o) of a GGX reflection lobe with F = 1: what single scattering keeps of
    the light from wo; the rest (1 - E) is light that bounces between microfacets more than once."""
    grid, albedo, _ = _ggx_energy_tables(float(alpha))
    return np.interp(np.clip(cos_o, 0.0, 1.0), grid, albedo).astype(np.float32)


@functools.lru_cache(maxsize=128)
def ggx_average_albedo(alpha):
    """E_avg = 2 * integral of E(mu) mu dmu over [0, 1]: the hemispherical average of ggx_albedo."""
    grid, albedo, _ = _ggx_energy_tables(float(alpha))
    integrand = 2.0 * albedo * grid
    return float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(grid)))


@functools.lru_cache(maxsize=128)
def fresnel_dielectric_average(eta, schlick=False, steps=2048):
    """F_avg = 2 * integral of F(mu) mu dmu over [0, 1] for a dielectric of relative IOR eta (> 1)."""
    mu = (np.arange(steps) + 0.5) / steps
    fresnel = (fresnel_dielectric_schlick_rows if schlick else fresnel_dielectric_rows)(mu, np.float64(eta))
    return float(np.mean(2.0 * fresnel * mu))


@device
def multiscatter(energy, average_energy, average_fresnel):
    """How much brighter a GGX lobe is with its multiple scattering put back (Kulla and Conty 2017, as
    Cycles' multiscatter GGX does it): 1 + F_ms (1 - E) / E with F_ms = F_avg E_avg / (1 - F_avg (1 - E_avg)),
    the share of the missing light that survives the Fresnel of the extra bounces; E = energy at cos_o."""
    energy = max(energy, 1e-3)
    multiple = average_fresnel * average_energy / (1.0 - average_fresnel * (1.0 - average_energy))
    return 1.0 + multiple * (1.0 - energy) / energy


@kernel
def _multiscatter_rows(energy, average_energy, average_fresnel, out):
    for i in range(len(out)):
        out[i] = multiscatter(energy[i], average_energy[i], average_fresnel[i])


def multiscatter_factor(energy, average_energy, average_fresnel):
    """multiscatter over arrays: energy E (n,), average_energy E_avg (n,) or scalar, average_fresnel F_avg
    (n, 3) or (n,); returns the shape of F_avg, float32."""
    energy, average_fresnel = np.asarray(energy, np.float64), np.asarray(average_fresnel, np.float64)
    average_energy = np.asarray(average_energy, np.float64)
    if average_fresnel.ndim == 2:
        energy = energy[:, None]
        average_energy = average_energy[..., None] if average_energy.ndim else average_energy
    (energy, average_energy, average_fresnel), shape = _rows(energy, average_energy, average_fresnel)
    out = np.empty(len(energy))
    _multiscatter_rows(energy, average_energy, average_fresnel, out)
    return out.reshape(shape).astype(np.float32)
