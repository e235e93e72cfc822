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


def area_of(lights, index):
    area = lights.size_u[index] * lights.size_v[index]
    return area * (np.pi / 4 if lights.shape[index] == ELLIPSE else 1.0)


def illuminate(lights, index, points):
    """Light `index` seen from points (n, 3) float.

    Returns (direction (n, 3) unit vectors from the points towards the light, distance (n,) to it
    (inf for the sun), irradiance (n, 3) float32 on a surface facing the light). Soft lights are
    treated here as their centre; the integrator's light sampling spreads them.
    """
    kind = lights.kind[index]
    strength = lights.strength[index].astype(np.float64)
    if kind == SUN:
        direction = np.broadcast_to(-lights.direction[index].astype(np.float64), points.shape)
        distance = np.full(len(points), np.inf)
        return direction, distance, np.broadcast_to(strength, points.shape).astype(np.float32)
    offset = lights.position[index] - points
    distance = np.linalg.norm(offset, axis=1)
    direction = offset / np.maximum(distance, 1e-30)[:, None]
    if kind in (POINT, SPOT):
        # Radiant intensity S / (4 pi); a spot does not focus its power into the cone.
        irradiance = strength / (4 * np.pi) / np.maximum(distance, 1e-30)[:, None] ** 2
        if kind == SPOT:
            irradiance = irradiance * spot_attenuation(lights, index, -direction)[:, None]
        return direction, distance, irradiance.astype(np.float32)
    assert kind == AREA
    # Radiance S / (pi A) from a one-sided emitter facing local -Z; a small patch of area A gives
    # E = L A cos_light / d^2 = S cos_light / (pi d^2).
    cos_light = np.maximum(-direction @ lights.direction[index], 0.0)
    irradiance = strength / np.pi * (cos_light / np.maximum(distance, 1e-30) ** 2)[:, None]
    return direction, distance, irradiance.astype(np.float32)
