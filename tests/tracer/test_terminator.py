"""The shadow-terminator offset (Cycles' geometry offset): shadow and world rays near the terminator of a
smooth low-poly mesh start on the smooth surface the corner normals describe, not on the flat facet."""
import numpy as np

from tracer import Lights, Materials, Scene, Settings, World, material_row
from tracer.hits import curved_triangles, hit_batch, hit_points, smooth_offsets
from tracer.integrator import _Context
from tracer.shapes import look_at, merge, sphere


def _sphere_scene(segments, rings, smooth=True, distance=6):
    mesh = merge(sphere((0, 0, 0), 1.0, 0, segments, rings, smooth))
    camera = look_at((0, -distance, 0), (0, 0, 0), width=8, height=8)
    return Scene(mesh, Materials.make([material_row(name="white")]), camera, Lights.make([]), World(color=(1, 1, 1)))


def _hits_from_outside(ctx, count=4000, seed=1):
    """(HitBatch, smooth offsets (n, 3)) of rays shot at the unit sphere's centre from every direction."""
    rng = np.random.default_rng(seed)
    outward = rng.normal(size=(count, 3))
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    origin = (3 * outward).astype(np.float32)
    direction = (-outward).astype(np.float32)
    triangle, t, u, v, normal = ctx.accel.intersect(origin, direction, np.full(count, np.inf, np.float32))
    assert np.all(triangle >= 0)
    hits = hit_batch(count)
    hit_points(ctx.tables.geometry, origin, direction, np.arange(count), triangle, t, u, v, normal,
               ctx.offset_relative, hits)
    return hits, smooth_offsets(ctx.tables.geometry, hits, count)


def test_the_offset_moves_facet_points_of_a_low_poly_sphere_onto_the_sphere():
    # 12 x 6 sphere: a facet's centre sags up to 1 - cos(15 deg) ~ 3.4% of the radius below the sphere.
    ctx = _Context(_sphere_scene(12, 6), Settings())
    assert ctx.tables.geometry.curved.all()
    hits, offset = _hits_from_outside(ctx)
    radius_facet = np.linalg.norm(hits.position, axis=1)
    radius_smooth = np.linalg.norm(hits.position + offset, axis=1)
    sag = 1 - radius_facet
    assert sag.mean() > 0.01
    # As in Cycles the height is the corners' tangent-plane envelope where that exceeds half the quadratic
    # patch: on a convex mesh every point leaves the facet for the sphere or a little above it (never
    # inside), and no higher than the facets sag.
    assert radius_smooth.min() > 1 - 0.02 * sag.mean()
    assert radius_smooth.max() - 1 < sag.max()
    # the bound curved_triangles relies on: |offset| <= 2 max |(V_j - V_i).N_i| of the hit's triangle
    mesh = ctx.scene.mesh
    corners = mesh.vertices[mesh.triangles[hits.triangle]]
    normals = mesh.normals[hits.triangle]
    bound = np.max([np.abs(np.einsum("nd,nd->n", corners[:, j] - corners[:, i], normals[:, i]))
                    for i in range(3) for j in range(3) if i != j], axis=0)
    assert np.all(np.linalg.norm(offset, axis=1) <= 2 * bound * (1 + 1e-5) + 1e-7)


def test_flat_faces_need_no_offset_and_dense_ones_do_wherever_the_camera_is():
    flat = _Context(_sphere_scene(12, 6, smooth=False), Settings())
    assert not flat.tables.geometry.curved.any()
    _, offset = _hits_from_outside(flat, 500)
    assert np.all(offset == 0)
    # A 1024 x 512 unit sphere: its corner normals tilt ~2e-5 radii out of a facet's plane (b), so the patch
    # stays within 2 b = 4e-5. Its rays start a share of each facet's size and of the hit's coordinates off
    # it, ~4e-6, and 5% of that (the tolerance) is 2e-7: every facet takes the patch, the camera 6 or 100
    # radii away alike (with an offset from the scene's size, 100 radii away made it 2e-3 and none did).
    for distance in (6, 100):
        assert _Context(_sphere_scene(1024, 512, distance=distance), Settings()).tables.geometry.curved.all()
    # the flag is exactly the bound against the tolerance
    mesh = _sphere_scene(40, 20).mesh
    assert curved_triangles(mesh, 1e-3).all() and not curved_triangles(mesh, 1.0).any()
