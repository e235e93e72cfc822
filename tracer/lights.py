"""Light in Cycles' units (FACTS.md), in one place: what each light delivers to a point, inside kernels."""
import math
from collections import namedtuple

import numpy as np

from . import vector
from .jit import device, kernel
from .scene import AREA, ELLIPSE, POINT, SPOT, SUN

LightTable = namedtuple("LightTable", "kind position direction axis_u axis_v strength radius spot_size spot_blend "
                                      "angle shape size_u size_v spot_scale visibility soft spot_cos_half "
                                      "sun_cos_half area radiance")
LightTable.__doc__ = """tracer.Lights as the kernels take it (C-contiguous arrays, one row per light), and derived
per light: soft (L,) bool, it has an extent to sample (is_soft); spot_cos_half (L,) float64 the cosine of a
spot's half cone angle, sun_cos_half of a sun's half angle; area (L,) float64 an area light's; radiance (L, 3)
float64 what a ray that meets a light with a size sees (sphere S / (4 pi^2 r^2), sun S / its solid angle,
area S / (pi A))."""


def is_soft(lights, index):
    """Whether the light has an extent to sample (soft shadows) or is a point / a parallel beam."""
    kind = lights.kind[index]
    if kind in (POINT, SPOT):
        return lights.radius[index] > 0
    if kind == SUN:
        return lights.angle[index] > 0
    return True


def light_table(lights):
    soft = np.array([is_soft(lights, index) for index in range(lights.count)], np.bool_)
    strength = lights.strength.astype(np.float64)
    radius, angle = lights.radius.astype(np.float64), lights.angle.astype(np.float64)
    area = lights.size_u.astype(np.float64) * lights.size_v * np.where(lights.shape == ELLIPSE, np.pi / 4, 1.0)
    sun_cos_half = np.cos(0.5 * angle)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_kind = np.select([(lights.kind == POINT) | (lights.kind == SPOT), lights.kind == SUN, lights.kind == AREA],
                             [1.0 / (4.0 * np.pi ** 2 * radius ** 2), 1.0 / (2.0 * np.pi * (1.0 - sun_cos_half)),
                              1.0 / (np.pi * area)], 0.0)
    radiance = np.where(soft[:, None], strength * np.where(np.isfinite(per_kind), per_kind, 0.0)[:, None], 0.0)
    return LightTable(*(np.ascontiguousarray(getattr(lights, name)) for name in LightTable._fields[:15]), soft,
                      np.cos(0.5 * lights.spot_size.astype(np.float64)), sun_cos_half, area,
                      np.ascontiguousarray(radiance))


@device
def smoothstep(x):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@device
def spot_attenuation(lights, index, to_point):
    """Cone falloff of spot `index` for the unit direction from the light to the point."""
    # The cone is measured in the light's frame; the object's x/y scale squashes it as in Cycles.
    x = vector.dot(to_point, vector.load(lights.axis_u, index)) / lights.spot_scale[index, 0]
    y = vector.dot(to_point, vector.load(lights.axis_v, index)) / lights.spot_scale[index, 1]
    z = vector.dot(to_point, vector.load(lights.direction, index))
    cos_theta = z / max(math.sqrt(x * x + y * y + z * z), 1e-30)
    cos_half = lights.spot_cos_half[index]
    blend = lights.spot_blend[index]
    if blend <= 0.0:
        return 1.0 if cos_theta > cos_half else 0.0
    return smoothstep((cos_theta - cos_half) / ((1.0 - cos_half) * blend))


@device
def concentric_disk(u, v):
    """Shirley's concentric map of the unit square onto the unit disk, keeping strata apart."""
    a, b = 2.0 * u - 1.0, 2.0 * v - 1.0
    if a == 0.0 and b == 0.0:
        return 0.0, 0.0
    if abs(a) > abs(b):
        radius, phi = a, math.pi / 4.0 * (b / a)
    else:
        radius, phi = b, math.pi / 2.0 - math.pi / 4.0 * (a / b)
    cos_phi, sin_phi = vector.turn(phi / (2.0 * math.pi) % 1.0)
    return radius * cos_phi, radius * sin_phi


@device
def _cone(axis, cos_max, u, v):
    """A direction uniform in solid angle inside the cone of half-angle acos(cos_max) about a unit axis."""
    cos_theta = 1.0 - u * (1.0 - cos_max)
    sin_theta = math.sqrt(max(1.0 - cos_theta * cos_theta, 0.0))
    cos_phi, sin_phi = vector.turn(v)
    return vector.to_world(axis, sin_theta * cos_phi, sin_theta * sin_phi, cos_theta), cos_theta


@device
def illuminate(lights, index, point, sampled, u, v):
    """Light `index` seen from a point (3-tuple).

    sampled: (u, v) in [0, 1) choose a point on the light's extent (radius, sun angle, area); else its
    centre. Returns (unit direction from the point towards the light sample, distance to it (inf for the
    sun), irradiance (3-tuple) on a surface facing that direction). Averaging over uniform samples gives
    the light's irradiance.
    """
    kind = lights.kind[index]
    strength = vector.load(lights.strength, index)
    if kind == SUN:
        toward = vector.neg(vector.load(lights.direction, index))
        if sampled and lights.angle[index] > 0.0:
            # uniform over the cone of the sun's angular diameter
            toward, _ = _cone(toward, math.cos(0.5 * lights.angle[index]), u, v)
        return toward, np.inf, strength
    position = vector.load(lights.position, index)
    if kind == POINT or kind == SPOT:
        radius = np.float64(lights.radius[index])
        offset = vector.sub(position, point)
        center_distance = max(vector.length(offset), 1e-30)
        axis = vector.scale(offset, 1.0 / center_distance)
        # radiant intensity S / (4 pi); a spot does not focus its power into the cone
        falloff = spot_attenuation(lights, index, vector.neg(axis)) if kind == SPOT else 1.0
        outside = center_distance > radius * 1.0001
        if not (sampled and radius > 0.0) or not outside:
            # a point light, and points inside a sphere light, which see it as a point
            irradiance = vector.scale(strength, falloff / (4.0 * math.pi * center_distance * center_distance))
            return axis, center_distance, irradiance
        # A sphere of radiance S / (4 pi^2 r^2): its cone sampled uniformly in solid angle; each sample
        # carries L * solid angle, which averages to the sphere's irradiance.
        sin_max = radius / center_distance
        cos_max = math.sqrt(max(1.0 - sin_max * sin_max, 0.0))
        solid_angle = 2.0 * math.pi * (1.0 - cos_max)
        irradiance = vector.scale(strength, solid_angle / (4.0 * math.pi * math.pi * radius * radius) * falloff)
        direction, cos_theta = _cone(axis, cos_max, u, v)
        sin_theta2 = max(1.0 - cos_theta * cos_theta, 0.0)
        distance = center_distance * cos_theta - math.sqrt(
            max(radius * radius - center_distance * center_distance * sin_theta2, 0.0))
        return direction, distance, irradiance
    # AREA: one-sided, radiance S / (pi A) towards local -Z; a patch of area A gives
    # E = L A cos_light / d^2 = S cos_light / (pi d^2)
    if sampled:
        if lights.shape[index] == ELLIPSE:
            x, y = concentric_disk(u, v)
            x, y = 0.5 * x, 0.5 * y
        else:
            x, y = u - 0.5, v - 0.5
        position = vector.madd(vector.madd(position, vector.load(lights.axis_u, index), x * lights.size_u[index]),
                               vector.load(lights.axis_v, index), y * lights.size_v[index])
    offset = vector.sub(position, point)
    distance = max(vector.length(offset), 1e-30)
    direction = vector.scale(offset, 1.0 / distance)
    cos_light = max(-vector.dot(direction, vector.load(lights.direction, index)), 0.0)
    return direction, distance, vector.scale(strength, cos_light / (math.pi * distance * distance))


@device
def light_pdf(lights, index, origin, direction, distance):
    """The solid-angle density with which illuminate() draws the direction from origin that meets light
    `index` (with a size) at distance: uniform in the cone of a sphere or the sun, uniform over an area."""
    kind = lights.kind[index]
    if kind == SUN:
        return 1.0 / (2.0 * math.pi * (1.0 - lights.sun_cos_half[index]))
    if kind == POINT or kind == SPOT:
        radius = np.float64(lights.radius[index])
        center_distance = vector.length(vector.sub(vector.load(lights.position, index), origin))
        if center_distance <= radius * 1.0001:
            return 0.0
        sin_max = radius / center_distance
        return 1.0 / (2.0 * math.pi * (1.0 - math.sqrt(max(1.0 - sin_max * sin_max, 0.0))))
    cos_light = abs(vector.dot(direction, vector.load(lights.direction, index)))
    return distance * distance / max(lights.area[index] * cos_light, 1e-30)


@device
def meet_light(lights, index, origin, direction, tmax):
    """Where a ray meets light `index` with a size before tmax: (met, distance, radiance 3-tuple). A sphere
    (point and spot lights with a radius; a spot's cone seen from the ray's origin), the sun's disc (rays
    that escape, within its angle), an area light's emitting side (a rectangle or an ellipse)."""
    none = (False, 0.0, (0.0, 0.0, 0.0))
    if not lights.soft[index]:
        return none
    kind = lights.kind[index]
    radiance = vector.load(lights.radiance, index)
    if kind == SUN:
        if tmax < np.inf or vector.dot(direction, vector.neg(vector.load(lights.direction, index))) < \
                lights.sun_cos_half[index]:
            return none
        return True, np.inf, radiance
    position = vector.load(lights.position, index)
    if kind == POINT or kind == SPOT:
        radius = np.float64(lights.radius[index])
        to_center = vector.sub(position, origin)
        along = vector.dot(to_center, direction)
        miss2 = vector.dot(to_center, to_center) - along * along
        if miss2 > radius * radius:
            return none
        t = along - math.sqrt(radius * radius - miss2)
        if t <= 0.0 or t >= tmax:
            return none
        if kind == SPOT:
            radiance = vector.scale(radiance, spot_attenuation(lights, index, vector.normalize(vector.neg(to_center))))
        return True, t, radiance
    axis = vector.load(lights.direction, index)
    facing = vector.dot(direction, axis)
    if facing >= 0.0:       # one-sided: it emits along its axis (local -Z), towards the ray
        return none
    t = vector.dot(vector.sub(position, origin), axis) / facing
    if t <= 0.0 or t >= tmax:
        return none
    local = vector.sub(vector.madd(origin, direction, t), position)
    x = vector.dot(local, vector.load(lights.axis_u, index)) / lights.size_u[index]
    y = vector.dot(local, vector.load(lights.axis_v, index)) / lights.size_v[index]
    inside = 4.0 * (x * x + y * y) <= 1.0 if lights.shape[index] == ELLIPSE else abs(x) <= 0.5 and abs(y) <= 0.5
    if not inside:
        return none
    return True, t, radiance


@kernel
def _illuminate_rows(lights, index, points, samples, sampled, directions, distances, irradiances):
    for i in range(len(points)):
        direction, distances[i], irradiance = illuminate(lights, index, vector.load(points, i), sampled,
                                                         samples[i, 0], samples[i, 1])
        vector.store(directions, i, direction)
        vector.store(irradiances, i, irradiance)


def illuminate_rows(lights, index, points, samples=None):
    """illuminate over points (n, 3), with samples (n, 2) or the light's centre (None), for tests:
    (directions (n, 3), distances (n,), irradiance (n, 3)), float64."""
    points = np.ascontiguousarray(points, np.float64)
    n = len(points)
    sampled = samples is not None
    samples = np.zeros((n, 2)) if samples is None else np.ascontiguousarray(samples, np.float64)
    directions, distances, irradiances = np.empty((n, 3)), np.empty(n), np.empty((n, 3))
    _illuminate_rows(light_table(lights), index, points, samples, sampled, directions, distances, irradiances)
    return directions, distances, irradiances


# -- emissive triangles as lights ---------------------------------------------------------------------------

EmitterTable = namedtuple("EmitterTable", "triangle material origin edge_u edge_v normal radiance cdf")
EmitterTable.__doc__ = """The triangles of emissive materials as lights (Cycles samples emissive meshes as lights),
one row each: triangle, material (E,) int32 (rows of the mesh and the materials); origin, edge_u, edge_v
(E, 3) float32 its first corner and the edges from it; normal (E, 3) float32 unit; radiance (E, 3) float32
emitted (x alpha); cdf (E,) float64 the cumulative distribution by power (area x luminance of the
untextured radiance) the samples pick them by. No rows when nothing emits."""


@device
def emitter_point(emitters, u, v):
    """A point drawn on the emitters for uniform numbers u, v: the first picks the triangle by power and,
    rescaled inside its interval, places the point with the second. Returns (row, point, (s, t)) with s, t
    the point's coordinates along the edges (barycentric (1 - s, s (1 - t), s t))."""
    cdf = emitters.cdf
    low, high = 0, len(cdf)
    while low < high:
        middle = (low + high) >> 1
        if cdf[middle] <= u:
            low = middle + 1
        else:
            high = middle
    chosen = min(low, len(cdf) - 1)
    start = cdf[chosen - 1] if chosen > 0 else 0.0
    within = min(max((u - start) / max(cdf[chosen] - start, 1e-300), 0.0), 1.0)
    root = math.sqrt(within)
    point = vector.madd(vector.madd(vector.load(emitters.origin, chosen), vector.load(emitters.edge_u, chosen),
                                    root * (1.0 - v)), vector.load(emitters.edge_v, chosen), root * v)
    return chosen, point, root, v
