"""Hit geometry: where a ray hit, which side, the normals the shading uses, and where rays leaving it start.

For each hit (a ray, a triangle and Embree's t, u, v, Ng): the point, the geometric normal facing the ray
(its side says whether the ray enters or leaves), the smooth shading normal from the corner normals, a
scale-aware offset for the rays that leave it, and near the shadow terminator the smooth surface those
rays start from.
"""
import math
from collections import namedtuple

import numpy as np

from . import bsdf, vector
from .jit import device, kernel

Geometry = namedtuple("Geometry", "vertices triangles normals material_index curved offset")
Geometry.__doc__ = """The scene's triangles as the kernels take them: tracer.Mesh's arrays (vertices (V, 3),
triangles (T, 3), per-corner normals (T, 3, 3), material_index (T,)), curved (T,) bool (curved_triangles) and
offset (T,) float32, the fixed part of the distance rays leaving each triangle start off it
(triangle_offsets). (The attributes material programs read are in their own tables, tracer.programs.)"""

HitBatch = namedtuple("HitBatch", "position geometric shading smooth cos_o front material triangle weights offset")
HitBatch.__doc__ = """A batch of hits, structure of arrays: position, geometric (facing the ray), shading (the
normal specular lobes use: the smooth one raised so that its mirror direction of the viewer is above the
facet, bsdf.valid_reflection_normal), smooth (the interpolated normal diffuse light uses) (n, 3)
float32; cos_o (n,) = wo.shading in [0, 1]; front (n,) bool: the ray arrived on the triangle's front;
material, triangle (n,) int32; weights (n, 3) barycentric (1 - u - v, u, v); offset (n,) the distance rays
leaving the hit start off the surface."""


def hit_batch(count):
    """An empty HitBatch of `count` rows."""
    return HitBatch(np.empty((count, 3), np.float32), np.empty((count, 3), np.float32),
                    np.empty((count, 3), np.float32), np.empty((count, 3), np.float32), np.empty(count, np.float32),
                    np.empty(count, np.bool_), np.empty(count, np.int32), np.empty(count, np.int32),
                    np.empty((count, 3), np.float32), np.empty(count, np.float32))


@kernel
def hit_points(geometry, origin, direction, rows, triangle, t, u, v, raw_normal, offset_relative, hits):
    """Fill hits[j] for the ray r = rows[j] (of origin, direction (n, 3)) that hit triangle[r] at t[r] with
    barycentrics u[r], v[r] and Embree's unnormalised geometric normal raw_normal[r]. The rays leaving a hit
    start geometry.offset[triangle] + offset_relative x its largest coordinate off the surface."""
    for j in range(len(rows)):
        r = rows[j]
        d = vector.load(direction, r)
        position = vector.madd(vector.load(origin, r), d, np.float64(t[r]))
        # the geometric normal towards the incoming ray; its side says entering or leaving
        geometric = vector.normalize(vector.load(raw_normal, r))
        front = vector.dot(d, geometric) < 0.0
        side = 1.0 if front else -1.0
        geometric = vector.scale(geometric, side)
        w0, w1, w2 = 1.0 - u[r] - v[r], np.float64(u[r]), np.float64(v[r])
        tri = triangle[r]
        normals = geometry.normals
        smooth = (w0 * normals[tri, 0, 0] + w1 * normals[tri, 1, 0] + w2 * normals[tri, 2, 0],
                  w0 * normals[tri, 0, 1] + w1 * normals[tri, 1, 1] + w2 * normals[tri, 2, 1],
                  w0 * normals[tri, 0, 2] + w1 * normals[tri, 1, 2] + w2 * normals[tri, 2, 2])
        if not (math.isfinite(smooth[0]) and math.isfinite(smooth[1]) and math.isfinite(smooth[2])):
            smooth = (0.0, 0.0, 0.0)
        smooth = vector.scale(vector.normalize(smooth), side)
        wo = vector.neg(d)
        # Diffuse light, world light and shadow offsets take the interpolated normal as it is, as Cycles'
        # diffuse closures do, also where it turns away from the viewer (silhouettes of smooth low-poly
        # meshes); only a missing one is replaced.
        if vector.dot(smooth, smooth) == 0.0:
            smooth = geometric
        # Specular lobes take it raised towards the geometric normal until its mirror direction of wo is
        # above the facet, as Cycles' specular closures do (Bump Map Correction, on by default), wherever
        # it differs from the geometric normal: a smooth-shaded flat cap's tilted normals, silhouettes
        shading = bsdf.valid_reflection_normal(geometric, wo, smooth)
        cos_o = vector.dot(wo, shading)
        if not cos_o > 1e-6:
            shading = geometric
            cos_o = vector.dot(wo, geometric)
        vector.store(hits.position, j, position)
        vector.store(hits.geometric, j, geometric)
        vector.store(hits.shading, j, shading)
        vector.store(hits.smooth, j, smooth)
        hits.cos_o[j] = min(max(cos_o, 0.0), 1.0)
        hits.front[j] = front
        hits.material[j] = geometry.material_index[tri]
        hits.triangle[j] = tri
        hits.weights[j, 0], hits.weights[j, 1], hits.weights[j, 2] = w0, w1, w2
        hits.offset[j] = ray_offset(geometry.offset, tri, offset_relative, position)


@device
def ray_offset(triangle_offset, tri, relative, point):
    """How far rays leaving triangle tri at point start off it: its fixed part (triangle_offsets) plus
    `relative` x the point's largest coordinate, for float32 rounding far from the origin."""
    return triangle_offset[tri] + relative * max(abs(point[0]), max(abs(point[1]), abs(point[2])))


def triangle_offsets(mesh, share, relative):
    """((T,) float32, (T,) float64): `share` x the size of each triangle (its bounding box's diagonal), the
    fixed part of the offset of the rays that leave it, and the least offset they get there (that plus
    `relative` x the triangle's largest coordinate). Per triangle, not per scene: a ground plane hundreds of
    metres wide must not push the rays leaving a small sphere on it millimetres off (their reflections would
    shift, light would leak in at the contact), and the error of a hit on a large triangle grows with its
    size. Non-finite corners give 0."""
    fixed = np.empty(mesh.triangle_count, np.float32)
    least = np.empty(mesh.triangle_count, np.float64)
    _offset_rows(mesh.vertices, mesh.triangles, float(share), float(relative), fixed, least)
    return fixed, least


@kernel
def _offset_rows(vertices, triangles, share, relative, fixed, least):
    for tri in range(len(triangles)):
        low, high = (np.inf, np.inf, np.inf), (-np.inf, -np.inf, -np.inf)
        for k in range(3):
            c = vector.load(vertices, np.int64(triangles[tri, k]))
            low = (min(low[0], c[0]), min(low[1], c[1]), min(low[2], c[2]))
            high = (max(high[0], c[0]), max(high[1], c[1]), max(high[2], c[2]))
        size = vector.length(vector.sub(high, low))
        magnitude = max(max(abs(low[0]), abs(high[0])), max(max(abs(low[1]), abs(high[1])),
                                                            max(abs(low[2]), abs(high[2]))))
        if not (math.isfinite(size) and math.isfinite(magnitude)):
            size, magnitude = 0.0, 0.0
        fixed[tri] = size * share
        least[tri] = np.float64(fixed[tri]) + relative * magnitude


@device
def corner(geometry, tri, k):
    return vector.load(geometry.vertices, np.int64(geometry.triangles[tri, k]))


@device
def corner_normal(geometry, tri, k, side):
    n = geometry.normals
    return n[tri, k, 0] * side, n[tri, k, 1] * side, n[tri, k, 2] * side


@device
def smooth_offset(geometry, tri, front, weights, position, geometric):
    """From the hit point to the smooth surface the corner normals describe (3-tuple).

    A flat facet of a smooth-shaded mesh lies inside the surface it stands for, so shadow rays just above
    the shading horizon would hit the facet itself (the shadow terminator). The height of a quadratic
    patch with the corners' normals is sum over edges w_i w_j (V_j - V_i).(N_j - N_i) / 2 (exact for a
    circle's chord to second order); as in Cycles it is kept no lower than half of that and no higher
    than the corners' tangent planes allow, along the interpolated normal.
    """
    side = 1.0 if front else -1.0
    height = 0.0
    for i in range(3):
        j = (i + 1) % 3
        edge = vector.sub(corner(geometry, tri, j), corner(geometry, tri, i))
        bend = vector.sub(corner_normal(geometry, tri, j, side), corner_normal(geometry, tri, i, side))
        height += weights[i] * weights[j] * 0.5 * vector.dot(edge, bend)
    # the tangent plane of each corner bounds how far above the facet the surface can be
    envelope = np.inf
    for i in range(3):
        c = corner(geometry, tri, i)
        n = corner_normal(geometry, tri, i, side)
        reach = max(max(vector.dot(vector.sub(corner(geometry, tri, (i + 1) % 3), c), n),
                        vector.dot(vector.sub(corner(geometry, tri, (i + 2) % 3), c), n)), 0.0)
        envelope = min(envelope, max(vector.dot(vector.sub(c, position), n) + reach, 0.0))
    height = max(envelope, 0.5 * height)
    normal = (0.0, 0.0, 0.0)
    for i in range(3):
        normal = vector.madd(normal, corner_normal(geometry, tri, i, side), np.float64(weights[i]))
    if not (vector.dot(normal, geometric) > 0.0 and math.isfinite(height)):
        return 0.0, 0.0, 0.0
    return vector.scale(normal, height)


@device
def shadow_origin(geometry, tri, front, weights, position, lifted, curved, geometric, smooth, direction):
    """Origin of a shadow or world ray leaving a hit (on triangle tri, its side, corner weights, position, the
    lifted point rays leave from) towards a unit direction.

    Near the terminator (the facet or the shading normal barely facing the light) the origin moves onto
    the smooth surface (smooth_offset, computed only there), fully once both cosines are below 0.1 (Cycles'
    shadow terminator geometry offset); elsewhere, and on triangles that are not curved, the lifted point.
    """
    if not curved:
        return lifted
    cutoff = 0.1
    cos_geometric = vector.dot(geometric, direction)
    cos_shading = vector.dot(smooth, direction)
    if cos_shading < cutoff:
        amount = min(max(2.0 - (cos_geometric + cos_shading) / cutoff, 0.0), 1.0)
    else:
        amount = min(max(1.0 - cos_geometric / cutoff, 0.0), 1.0)
    if amount <= 0.0:
        return lifted
    return vector.madd(lifted, smooth_offset(geometry, tri, front, weights, position, geometric), amount)


@kernel
def _curved_rows(vertices, triangles, normals, tolerance, curved):
    for tri in range(len(triangles)):
        bound = 0.0
        for i in range(3):
            c = vector.load(vertices, np.int64(triangles[tri, i]))
            n = (np.float64(normals[tri, i, 0]), np.float64(normals[tri, i, 1]), np.float64(normals[tri, i, 2]))
            for j in range(3):
                if i != j:
                    height = abs(vector.dot(vector.sub(vector.load(vertices, np.int64(triangles[tri, j])), c), n))
                    bound = max(bound, height) if math.isfinite(height) else np.inf
        # non-finite corners (dropped triangles) count as curved
        curved[tri] = not (2.0 * bound <= tolerance[tri])


def curved_triangles(mesh, tolerance):
    """(T,) bool: triangles whose smooth surface may lie more than `tolerance` (a length, or (T,) one per
    triangle) off the facet.

    With b = max over corners i != j of |(V_j - V_i).N_i|, the patch of smooth_offset is at most 2 b off
    the facet (the tangent-plane envelope bounds it by 2 b, the quadratic term by b / 6), so where
    2 b <= tolerance the offset cannot matter: flat faces (b = 0) and the facets of dense meshes, whose
    shadow rays then skip the patch entirely. Non-finite bounds count as curved.
    """
    curved = np.empty(mesh.triangle_count, np.bool_)
    tolerance = np.ascontiguousarray(np.broadcast_to(np.asarray(tolerance, np.float64), (mesh.triangle_count,)))
    _curved_rows(mesh.vertices, mesh.triangles, mesh.normals, tolerance, curved)
    return curved


@kernel
def _smooth_offset_rows(geometry, hits, count, out):
    for j in range(count):
        patch = (0.0, 0.0, 0.0)
        tri = hits.triangle[j]
        if geometry.curved[tri]:
            patch = smooth_offset(geometry, tri, hits.front[j], hits.weights[j], vector.load(hits.position, j),
                                  vector.load(hits.geometric, j))
        vector.store(out, j, patch)


def smooth_offsets(geometry, hits, count):
    """smooth_offset of hits [0, count) of a HitBatch, zero on triangles that are not curved: (count, 3)."""
    out = np.empty((count, 3), np.float64)
    _smooth_offset_rows(geometry, hits, count, out)
    return out
