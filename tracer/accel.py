"""The one place that imports embreex: builds the BVH and answers ray queries in batches."""
import threading
import time

import numpy as np

try:
    from embreex import mesh_construction, rtcore_scene
except ImportError as error:  # pragma: no cover - reported to the user by the caller
    raise ImportError(f"Whitted needs the embreex package (Embree for Python): {error}") from error


# Triangles per block in valid_triangles: its temporaries stay near 20 MB however large the mesh.
BLOCK = 1 << 18


def valid_triangles(vertices, triangles):
    """Mask (T,) of triangles with finite vertices and non-zero area.

    vertices (V, 3) float, triangles (T, 3) int; checked a block of triangles at a time.
    """
    keep = np.zeros(len(triangles), bool)
    if len(triangles) == 0:
        return keep
    finite = np.all(np.isfinite(vertices), axis=1)
    for start in range(0, len(triangles), BLOCK):
        block = triangles[start:start + BLOCK]
        corners = vertices[block]
        with np.errstate(invalid="ignore", over="ignore"):
            cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
            area2 = np.einsum("ij,ij->i", cross, cross)
        keep[start:start + BLOCK] = np.all(finite[block], axis=1) & (area2 > 0) & np.isfinite(area2)
    return keep


class Accelerator:
    """Embree BVH over the scene's valid triangles.

    Triangles with NaN or infinite vertices or zero area are dropped (counted in `dropped`); the primitive
    ids handed back are rows of the original Mesh.triangles. Queries are thread-safe: call them from
    several threads at once (embreex releases the GIL while it traces).
    """

    def __init__(self, mesh, robust=False):
        keep = valid_triangles(mesh.vertices, mesh.triangles)
        self.dropped = int(len(keep) - np.count_nonzero(keep))
        # Embree copies what it is given, so a mesh without bad triangles goes in as it is (no
        # copies of the scene's arrays) and primitive ids are already rows of Mesh.triangles.
        self.triangle_ids = np.flatnonzero(keep).astype(np.int32) if self.dropped else None
        self.empty = len(keep) == self.dropped
        del keep
        self._lock = threading.Lock()
        self._local = threading.local()   # this thread's share of `seconds`
        self.seconds = 0.0
        self.build_seconds = 0.0
        self.rays = 0
        if self.empty:
            return
        triangles = np.ascontiguousarray(mesh.triangles if self.triangle_ids is None
                                         else mesh.triangles[self.triangle_ids], np.int32)
        vertices = np.ascontiguousarray(mesh.vertices, np.float32)
        if not np.all(np.isfinite(vertices)):
            vertices = np.where(np.isfinite(vertices), vertices, np.float32(0))
        # Building the BVH (Embree's own threads) is time inside embreex too: build_seconds, apart from
        # `seconds`, the thread-seconds of the queries.
        start = time.perf_counter()
        self._scene = rtcore_scene.EmbreeScene(robust=robust)
        self._mesh = mesh_construction.TriangleMesh(self._scene, vertices, triangles)
        # embreex commits the scene on its first query: do it here, once, before threads share it.
        self._scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), dists=np.ones(1, np.float32))
        self.build_seconds = time.perf_counter() - start

    def _account(self, start, count):
        seconds = time.perf_counter() - start
        self._local.seconds = self.thread_seconds() + seconds
        with self._lock:
            self.seconds += seconds
            self.rays += count

    def thread_seconds(self):
        """Seconds the calling thread has spent in this accelerator's queries so far."""
        return getattr(self._local, "seconds", 0.0)

    def intersect(self, origins, directions, tfar):
        """Closest hits. origins, directions (n, 3) float32; tfar (n,) float32.

        Returns (triangle (n,) int32 row of Mesh.triangles or -1, t (n,) float32, u (n,), v (n,),
        geometric normal (n, 3) float32, not normalised; Embree's orientation, (v1-v0) x (v2-v0)).
        """
        n = len(origins)
        if self.empty or n == 0:
            return (np.full(n, -1, np.int32), np.asarray(tfar, np.float32).copy(), np.zeros(n, np.float32),
                    np.zeros(n, np.float32), np.zeros((n, 3), np.float32))
        start = time.perf_counter()
        hit = self._scene.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(directions, np.float32),
                              dists=np.array(tfar, np.float32), output=1)
        self._account(start, n)
        primitive = hit["primID"]
        rows = primitive if self.triangle_ids is None else self.triangle_ids[np.maximum(primitive, 0)]
        triangle = np.where(primitive >= 0, rows, -1).astype(np.int32)
        return triangle, hit["tfar"], hit["u"], hit["v"], hit["Ng"]

    def occluded(self, origins, directions, tfar):
        """(n,) bool: something lies between each origin and origin + tfar * direction."""
        n = len(origins)
        if self.empty or n == 0:
            return np.zeros(n, bool)
        start = time.perf_counter()
        result = self._scene.run(np.ascontiguousarray(origins, np.float32),
                                 np.ascontiguousarray(directions, np.float32),
                                 dists=np.array(tfar, np.float32), query="OCCLUDED")
        self._account(start, n)
        return result >= 0
