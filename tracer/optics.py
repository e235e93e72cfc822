"""Reflection, refraction and Fresnel, vectorised over batches of rays.

Conventions (pbrt's): wo points away from the surface, n is the unit normal on wo's side
(dot(wo, n) >= 0). eta is the relative index of refraction eta_t / eta_i across the boundary,
seen from the side wo lies on: entering glass of IOR 1.5 from air, eta = 1.5; leaving it, 1 / 1.5.
"""
import numpy as np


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


def reflect(wo, n):
    """Mirror direction of wo about n: R = 2 (wo.n) n - wo, i.e. d - 2 (d.n) n with d = -wo.

    wo, n: (n, 3) float unit vectors. Returns (n, 3).
    """
    reflected = scale_rows(n, 2 * dot(wo, n))
    reflected -= wo
    return reflected


def refract(wo, n, eta):
    """Snell refraction of wo through the boundary with normal n.

    wo, n: (n, 3) unit vectors, dot(wo, n) >= 0; eta: (n,) relative IOR eta_t / eta_i.
    Returns (wt, cos_theta_t, total_internal): wt (n, 3) unit transmitted directions (undefined where
    total_internal), cos_theta_t (n,) >= 0, total_internal (n,) bool.
    T = (eta_r cos_i - cos_t) n - eta_r wo with eta_r = 1 / eta = eta_i / eta_t.
    """
    cos_theta_i = np.clip(dot(wo, n), 0.0, 1.0)
    eta_r = np.broadcast_to(1.0 / np.asarray(eta, cos_theta_i.dtype), cos_theta_i.shape)
    sin2_theta_t = eta_r**2 * (1.0 - cos_theta_i**2)
    total_internal = sin2_theta_t >= 1.0
    cos_theta_t = np.sqrt(np.maximum(1.0 - sin2_theta_t, 0.0))
    wt = scale_rows(n, eta_r * cos_theta_i - cos_theta_t)
    wt -= scale_rows(wo, eta_r)
    return normalize(wt), cos_theta_t, total_internal


def fresnel_dielectric(cos_theta_i, eta):
    """Exact unpolarised Fresnel reflectance F = (Rs^2 + Rp^2) / 2 of a dielectric boundary (Cycles' Glass).

    cos_theta_i: (n,) cosine on the incident side, >= 0; eta: (n,) or scalar relative IOR eta_t / eta_i.
    Returns F (n,), 1 under total internal reflection.
    """
    cos_theta_i = np.clip(cos_theta_i, 0.0, 1.0)
    sin2_theta_t = (1.0 - cos_theta_i**2) / np.square(eta)
    total_internal = sin2_theta_t >= 1.0
    cos_theta_t = np.sqrt(np.maximum(1.0 - sin2_theta_t, 0.0))
    r_s = (cos_theta_i - eta * cos_theta_t) / np.maximum(cos_theta_i + eta * cos_theta_t, 1e-30)
    r_p = (eta * cos_theta_i - cos_theta_t) / np.maximum(eta * cos_theta_i + cos_theta_t, 1e-30)
    return np.where(total_internal, 1.0, 0.5 * (r_s**2 + r_p**2))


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


def fresnel_schlick(cos_theta, f0):
    """Schlick's approximation F0 + (1 - F0)(1 - cos)^5; f0 (n,) or (n, 3), cos_theta (n,)."""
    weight = (1.0 - np.clip(cos_theta, 0.0, 1.0)) ** 5
    if np.ndim(f0) == 2:
        weight = weight[:, None]
    return f0 + (1.0 - f0) * weight


def fresnel_dielectric_schlick(cos_theta_i, eta):
    """Schlick for a dielectric boundary, with theta taken on the air (lower-IOR) side.

    Leaving the denser medium (eta < 1) the air-side angle is the transmitted one; beyond the critical
    angle the reflectance is 1. Same arguments as fresnel_dielectric.
    """
    cos_theta_i = np.clip(cos_theta_i, 0.0, 1.0)
    eta = np.broadcast_to(eta, np.shape(cos_theta_i))
    sin2_theta_t = (1.0 - cos_theta_i**2) / np.square(eta)
    total_internal = sin2_theta_t >= 1.0
    cos_theta_t = np.sqrt(np.maximum(1.0 - sin2_theta_t, 0.0))
    cos_air = np.where(eta >= 1.0, cos_theta_i, cos_theta_t)
    return np.where(total_internal, 1.0, fresnel_schlick(cos_air, schlick_r0(eta)))
