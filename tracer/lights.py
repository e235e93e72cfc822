"""Light in Cycles' units (FACTS.md), in one place: what each light delivers to a batch of points."""
import numpy as np

from .scene import AREA, ELLIPSE, POINT, SPOT, SUN


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def spot_attenuation(lights, index, to_point):
    """Cone falloff of spot `index` for unit directions from the light to the points (n, 3)."""
    # The cone is measured in the light's frame; the object's x/y scale squashes it as in Cycles.
    local = np.stack([to_point @ lights.axis_u[index] / lights.spot_scale[index, 0],
                      to_point @ lights.axis_v[index] / lights.spot_scale[index, 1],
                      to_point @ lights.direction[index]], axis=1)
    cos_theta = local[:, 2] / np.maximum(np.linalg.norm(local, axis=1), 1e-30)
    cos_half = np.cos(0.5 * lights.spot_size[index])
    blend = lights.spot_blend[index]
    if blend <= 0:
        return (cos_theta > cos_half).astype(np.float32)
    return smoothstep((cos_theta - cos_half) / ((1.0 - cos_half) * blend)).astype(np.float32)


def is_soft(lights, index):
    """Whether the light has an extent to sample (soft shadows) or is a point / a parallel beam."""
    kind = lights.kind[index]
    if kind in (POINT, SPOT):
        return lights.radius[index] > 0
    if kind == SUN:
        return lights.angle[index] > 0
    return True


def concentric_disk(samples):
    """Shirley's concentric map of the unit square (n, 2) onto the unit disk, keeping strata apart."""
    a = 2.0 * samples[:, 0] - 1.0
    b = 2.0 * samples[:, 1] - 1.0
    first = np.abs(a) > np.abs(b)
    safe_a = np.where(a == 0, 1.0, a)
    safe_b = np.where(b == 0, 1.0, b)
    radius = np.where(first, a, b)
    phi = np.where(first, np.pi / 4 * (b / safe_a), np.pi / 2 - np.pi / 4 * (a / safe_b))
    return radius * np.cos(phi), radius * np.sin(phi)


def orthonormal_basis(normal):
    """Two unit vectors (n, 3) perpendicular to unit normals (n, 3) and to each other."""
    sign = np.where(normal[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + normal[:, 2])
    b = normal[:, 0] * normal[:, 1] * a
    tangent = np.stack([1.0 + sign * normal[:, 0] ** 2 * a, sign * b, -sign * normal[:, 0]], axis=1)
    bitangent = np.stack([b, sign + normal[:, 1] ** 2 * a, -normal[:, 1]], axis=1)
    return tangent, bitangent


def _length(v):
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def illuminate(lights, index, points, samples=None, repeat=1):
    """Light `index` seen from points (m, 3) float32.

    samples: (m * repeat, 2) uniform numbers in [0, 1) choosing points on the light's extent (radius,
    sun angle, area), `repeat` consecutive ones per point; None for the light's centre (repeat 1).
    Returns (direction (n, 3) unit vectors from the points towards the light sample, distance (n,)
    to it (inf for the sun), irradiance (n, 3) float32 on a surface facing that direction), n = m *
    repeat. Averaging over uniform samples gives the light's irradiance.
    """
    kind = lights.kind[index]
    strength = lights.strength[index].astype(np.float32)
    count = len(points) * repeat
    if kind == SUN:
        toward = -lights.direction[index].astype(np.float32)
        direction = np.broadcast_to(toward, (count, 3))
        if samples is not None and lights.angle[index] > 0:
            # Uniform over the cone of the sun's angular diameter.
            cos_max = np.cos(0.5 * lights.angle[index])
            cos_theta = 1.0 - samples[:, 0] * (1.0 - cos_max)
            sin_theta = np.sqrt(np.maximum(1.0 - cos_theta**2, 0))
            phi = np.float32(2 * np.pi) * samples[:, 1]
            tangent, bitangent = orthonormal_basis(toward[None])
            direction = tangent * (sin_theta * np.cos(phi))[:, None] + bitangent * (sin_theta * np.sin(phi))[:, None] \
                + toward * cos_theta[:, None]
        distance = np.full(count, np.inf, np.float32)
        return direction.astype(np.float32), distance, np.broadcast_to(strength, (count, 3))
    position = lights.position[index].astype(np.float32)
    if kind in (POINT, SPOT):
        radius = np.float32(lights.radius[index])
        center_offset = position - points
        center_distance = np.maximum(_length(center_offset), np.float32(1e-30))
        axis = center_offset / center_distance[:, None]
        # Radiant intensity S / (4 pi); a spot does not focus its power into the cone.
        falloff = spot_attenuation(lights, index, -axis)[:, None] if kind == SPOT else np.float32(1)
        irradiance = strength[None] * (np.float32(1 / (4 * np.pi)) / center_distance**2)[:, None] * falloff
        soft = samples is not None and radius > 0
        if not soft:
            direction, distance = axis, center_distance
            if repeat > 1:
                direction, distance, irradiance = (np.repeat(a, repeat, axis=0) for a in (direction, distance, irradiance))
            return direction.astype(np.float32), distance.astype(np.float32), irradiance.astype(np.float32)
        # A sphere of radiance S / (4 pi^2 r^2): sample the cone it subtends uniformly in solid angle;
        # each sample carries L * solid angle, which averages to the sphere's irradiance. Points inside
        # the sphere see it as a point.
        outside = center_distance > radius * np.float32(1.0001)
        sin_max = np.where(outside, radius / center_distance, np.float32(0))
        cos_max = np.sqrt(np.maximum(1.0 - sin_max**2, 0.0))
        solid_angle = np.float32(2 * np.pi) * (1.0 - cos_max)
        sphere = strength[None] * (solid_angle / np.float32(4 * np.pi**2 * radius**2))[:, None] * falloff
        irradiance = np.where(outside[:, None], sphere, irradiance)
        tangent, bitangent = orthonormal_basis(axis)
        # per-point quantities, then one row per sample
        axis, tangent, bitangent, irradiance, center_distance, cos_max = (
            np.repeat(a, repeat, axis=0) for a in (axis, tangent, bitangent, irradiance, center_distance, cos_max))
        cos_theta = 1.0 - samples[:, 0] * (1.0 - cos_max)
        sin_theta = np.sqrt(np.maximum(1.0 - cos_theta**2, 0.0))
        phi = np.float32(2 * np.pi) * samples[:, 1]
        direction = tangent * (sin_theta * np.cos(phi))[:, None] + bitangent * (sin_theta * np.sin(phi))[:, None] \
            + axis * cos_theta[:, None]
        distance = center_distance * cos_theta - np.sqrt(np.maximum(radius**2 - (center_distance * sin_theta) ** 2, 0))
        return direction.astype(np.float32), distance.astype(np.float32), irradiance.astype(np.float32)
    assert kind == AREA
    if repeat > 1:
        points = np.repeat(points, repeat, axis=0)
    position = np.broadcast_to(position, points.shape)
    if samples is not None:
        if lights.shape[index] == ELLIPSE:
            x, y = concentric_disk(samples)
            x, y = 0.5 * x, 0.5 * y
        else:
            x, y = samples[:, 0] - 0.5, samples[:, 1] - 0.5
        position = position + (lights.axis_u[index] * (x * lights.size_u[index])[:, None]
                               + lights.axis_v[index] * (y * lights.size_v[index])[:, None])
    offset = position - points
    distance = np.maximum(_length(offset), np.float32(1e-30))
    direction = offset / distance[:, None]
    # Radiance S / (pi A) from a one-sided emitter facing local -Z; a patch of area A gives
    # E = L A cos_light / d^2 = S cos_light / (pi d^2).
    cos_light = np.maximum(-direction @ lights.direction[index], 0.0)
    irradiance = strength[None] * (cos_light / (np.float32(np.pi) * distance**2))[:, None]
    return direction.astype(np.float32), distance.astype(np.float32), irradiance.astype(np.float32)
