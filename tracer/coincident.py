"""Glass standing on an opaque surface: the opaque surface wins where the two coincide, as in Cycles.

Embree picks either of two coincident faces; a ray inside the glass that got the glass's bottom face would
refract out past the table (or reflect) and see what lies under it. Cycles shows the table there: its ray
leaves the glass onto the table at t ~ 0. So the opaque triangles that come within a few ray offsets of a
glass triangle get a second, small BVH (Embree cannot leave one face out of a query), and glass hits are
probed in it over a few ray offsets around the hit.
"""
import numpy as np

from . import vector
from .accel import Accelerator
from .hits import ray_offset
from .jit import kernel


# A probe reaches 2 ray offsets / max(cos, 0.05) from its hit (_probe_rays): at most 40 offsets, 10 margins
PROBE_REACH_MARGINS = 10


def opaque_near_glass(mesh, transmissive, triangle_offset, offset_relative):
    """(triangle ids (k,) int32, their Accelerator, probed (T,) bool) for the opaque triangles near glass ones,
    or (None, None, None). probed: the glass triangles whose hits are probed (prefer_opaque), those near
    enough one of the k that a probe from them could reach it; the others' probes would find nothing.

    transmissive (M,) bool: which materials are glass; triangle_offset (T,): the fixed part of each triangle's
    ray offset (hits.triangle_offsets), offset_relative its share of the hit point's magnitude."""
    if not mesh.triangle_count:
        return None, None, None
    glass_triangles = transmissive[mesh.material_index]
    if not glass_triangles.any() or glass_triangles.all():
        return None, None, None
    glass, opaque = np.flatnonzero(glass_triangles), np.flatnonzero(~glass_triangles)
    all_glass = glass
    glass_union = _vertex_bounds(mesh, glass)
    margin = np.float32(4 * (float(triangle_offset[glass].max())
                             + offset_relative * float(np.abs(glass_union).max())))
    # Only triangles near the other side's common bounds need their own bounds (per-vertex outcodes cut
    # the rest): a million-triangle glass on a small floor keeps the few glass triangles at the floor.
    opaque = opaque[_not_outside(mesh, opaque, glass_union[0] - margin, glass_union[1] + margin)]
    ids = np.zeros(0, np.int32)
    if len(opaque):
        opaque_low, opaque_high = _triangle_bounds(mesh, opaque)
        glass = glass[_not_outside(mesh, glass, opaque_low.min(axis=0) - margin, opaque_high.max(axis=0) + margin)]
        glass_low, glass_high = _triangle_bounds(mesh, glass)
        near = _boxes_touching((opaque_low, opaque_high), (glass_low - margin, glass_high + margin))
        ids = opaque[near].astype(np.int32)
    if not len(ids):
        return None, None, None
    # the glass triangles within a probe's reach of them (every point of a probe lies within
    # PROBE_REACH_MARGINS margins of its hit, on its glass triangle)
    reach = np.float32(PROBE_REACH_MARGINS) * margin
    ids_low, ids_high = _triangle_bounds(mesh, ids)
    probed_rows = all_glass[_not_outside(mesh, all_glass, ids_low.min(axis=0) - reach, ids_high.max(axis=0) + reach)]
    probed_low, probed_high = _triangle_bounds(mesh, probed_rows)
    probed = np.zeros(mesh.triangle_count, bool)
    probed[probed_rows[_boxes_touching((probed_low - reach, probed_high + reach), (ids_low, ids_high))]] = True
    # only the vertices these triangles use: embreex copies every vertex it is given, one by one (a few
    # opaque triangles under a million-triangle glass took 0.16 s to copy the glass's vertices too)
    used, corners = np.unique(mesh.triangles[ids], return_inverse=True)
    return ids, Accelerator(_TriangleSet(mesh.vertices[used], corners.reshape(-1, 3).astype(np.int32))), probed


def _vertex_bounds(mesh, rows):
    """(2, 3) float32: the common bounds (low, high) of triangles `rows` of mesh, from the vertices they use."""
    used = np.zeros(len(mesh.vertices), bool)
    used[mesh.triangles[rows].ravel()] = True
    points = mesh.vertices[used]
    return np.stack([points.min(axis=0), points.max(axis=0)])


def _not_outside(mesh, rows, low, high):
    """(len(rows),) bool: triangles `rows` not wholly on the far side of one face of the box (low, high),
    by Cohen-Sutherland outcodes of the vertices (a triangle whose three corners share an outside bit
    cannot touch the box; the others might)."""
    vertices = mesh.vertices
    code = np.zeros(len(vertices), np.uint8)
    for axis in range(3):
        code |= (vertices[:, axis] < low[axis]).astype(np.uint8) << np.uint8(2 * axis)
        code |= (vertices[:, axis] > high[axis]).astype(np.uint8) << np.uint8(2 * axis + 1)
    corners = mesh.triangles[rows]
    return (np.take(code, corners[:, 0]) & np.take(code, corners[:, 1]) & np.take(code, corners[:, 2])) == 0


def _triangle_bounds(mesh, rows, chunk=1 << 18):
    """Axis-aligned bounds (low (n, 3), high (n, 3)) of triangles `rows` of mesh."""
    low, high = np.empty((len(rows), 3), np.float32), np.empty((len(rows), 3), np.float32)
    for start in range(0, len(rows), chunk):
        corners = mesh.vertices[mesh.triangles[rows[start:start + chunk]]]
        low[start:start + chunk], high[start:start + chunk] = corners.min(axis=1), corners.max(axis=1)
    return low, high


def _boxes_touching(boxes, targets, max_big=256):
    """(n,) bool: which of boxes (low, high) (n, 3) overlap at least one of targets (low, high) (m, 3).

    Conservative and vectorised. Each side is first cut down to what overlaps the other's common bounds
    (a million-triangle glass standing on a two-triangle floor leaves only the glass triangles near the
    floor: the grid of the full sets took 1.4 s and 270 MB there); then targets and boxes no wider than
    two cells of a grid sized by the targets are matched through the cells they cover (8 per box at
    most), wider ones against every box (up to max_big of them) or, beyond that and for wide boxes,
    against the targets' common bounds.
    """
    low, high = boxes
    target_low, target_high = targets
    near = np.zeros(len(low), bool)
    if not len(low) or not len(target_low):
        return near
    candidates = np.flatnonzero(np.all((low <= target_high.max(axis=0)) & (high >= target_low.min(axis=0)), axis=1))
    if not len(candidates):
        return near
    candidate_low, candidate_high = low[candidates].min(axis=0), high[candidates].max(axis=0)
    kept = np.flatnonzero(np.all((target_low <= candidate_high) & (target_high >= candidate_low), axis=1))
    if len(kept):
        near[candidates] = _boxes_touching_grid((low[candidates], high[candidates]),
                                                (target_low[kept], target_high[kept]), max_big)
    return near


def _boxes_touching_grid(boxes, targets, max_big):
    """_boxes_touching after the cut: the grid match."""
    low, high = boxes
    target_low, target_high = targets
    union_low, union_high = target_low.min(axis=0), target_high.max(axis=0)
    in_union = np.all((low <= union_high) & (high >= union_low), axis=1)
    size = float(np.median((target_high - target_low).max(axis=1)))
    cell = max(2.0 * size, float((union_high - union_low).max()) / 2 ** 20, 1e-30)

    def cells(lo, hi):
        first = np.floor((lo - union_low) / cell).astype(np.int64)
        last = np.floor((hi - union_low) / cell).astype(np.int64)
        return first, last, np.all(last - first <= 1, axis=1)

    def keys(first, last):
        """The up to 8 cells (as int64 keys) of boxes spanning at most 2 cells per axis: (8, n)."""
        ends = (first, last)
        out = []
        for corner in range(8):
            ix, iy, iz = (np.clip(ends[(corner >> axis) & 1][:, axis], -1, (1 << 21) - 2) + 1 for axis in range(3))
            out.append(ix | (iy << 21) | (iz << 42))
        return np.stack(out)

    t_first, t_last, t_small = cells(target_low, target_high)
    near = np.zeros(len(low), bool)
    big_targets = np.flatnonzero(~t_small)
    if len(big_targets) > max_big:
        return in_union
    for target in big_targets:
        near |= np.all((low <= target_high[target]) & (high >= target_low[target]), axis=1)
    b_first, b_last, b_small = cells(low, high)
    target_keys = np.unique(keys(t_first[t_small], t_last[t_small]))
    small = np.flatnonzero(b_small & in_union)
    near[small] |= np.isin(keys(b_first[small], b_last[small]), target_keys).any(axis=0)
    near[~b_small & in_union] = True
    return near


class _TriangleSet:
    """The part of a Mesh an Accelerator reads."""

    def __init__(self, vertices, triangles):
        self.vertices, self.triangles = vertices, triangles


@kernel
def _probe_rays(probed, triangle_offset, offset_relative, origin, direction, triangle, t, raw_normal,
                rows, start, toward, reach, first):
    """The probes of the rays that hit probed glass triangles (opaque_near_glass): from a few ray offsets before
    the hit (never behind the ray's origin) to as far beyond it. Fills rows, start, toward, reach, first
    [0, count) and returns count."""
    count = 0
    for r in range(len(triangle)):
        tri = triangle[r]
        if tri < 0 or not probed[tri]:
            continue
        d = vector.load(direction, r)
        o = vector.load(origin, r)
        point = vector.madd(o, d, t[r])
        offset = ray_offset(triangle_offset, tri, offset_relative, point)
        cos = abs(vector.dot(d, vector.normalize(vector.load(raw_normal, r))))
        around = 2.0 * offset / max(cos, 0.05)
        first[count] = max(t[r] - around, 0.0)
        rows[count] = r
        vector.store(start, count, vector.madd(o, d, np.float64(first[count])))
        vector.store(toward, count, d)
        reach[count] = t[r] + around - first[count]
        count += 1
    return count


@kernel
def _take_probe_hits(rows, first, count, found, found_t, found_u, found_v, found_normal, ids, triangle, t, u, v,
                     raw_normal):
    for i in range(count):
        if found[i] < 0:
            continue
        r = rows[i]
        triangle[r] = ids[found[i]]
        t[r] = first[i] + found_t[i]
        u[r], v[r] = found_u[i], found_v[i]
        raw_normal[r, 0], raw_normal[r, 1], raw_normal[r, 2] = found_normal[i, 0], found_normal[i, 1], found_normal[i, 2]


def prefer_opaque(ids, probe, probed, triangle_offset, offset_relative, origin, direction,
                  triangle, t, u, v, raw_normal):
    """Where a ray (origin, direction (n, 3)) hit glass with an opaque surface coincident with it, the opaque
    surface becomes the hit (in place, on intersect's results triangle, t, u, v, raw_normal). ids, probe,
    probed: opaque_near_glass's; triangle_offset, offset_relative: as for opaque_near_glass."""
    n = len(triangle)
    rows, first, reach = np.empty(n, np.int64), np.empty(n, np.float32), np.empty(n, np.float32)
    start, toward = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    count = _probe_rays(probed, triangle_offset, offset_relative, origin, direction, triangle, t,
                        raw_normal, rows, start, toward, reach, first)
    if not count:
        return
    found, found_t, found_u, found_v, found_normal = probe.intersect(start[:count], toward[:count], reach[:count])
    _take_probe_hits(rows, first, count, found, found_t, found_u, found_v, found_normal, ids, triangle, t, u, v,
                     raw_normal)
