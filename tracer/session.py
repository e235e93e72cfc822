"""A scene kept prepared between renders, for the interactive viewport and Persistent Data.

tracer.render builds Embree's scene and the shading tables on every call. A Session owns a Scene and the
Embree scene built over its mesh, takes changes part by part (mesh, materials, lights, world, camera) and
hands render() a context that reuses whatever the change left valid.

Embree through embreex can only build: its TriangleMesh copies the vertices in (no shared buffer, no
rtcUpdateGeometryBuffer), a committed scene cannot drop or disable a geometry, and there is no instancing.
So an object that moves keeps its old triangles in the base BVH, marked stale and stepped over, and gets
a small BVH of its own, built once in the pose it had when it first moved, that rays are transformed into
(instancing done here, a whole batch at a time): moving it again is a matrix. Meshes that change shape
are merged anew and the base BVH is rebuilt (tracer.Mesh is one merged array and Embree cannot update it).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from .accel import Accelerator
from .integrator import _Context, render
from .scene import SceneError

# A ray that hits a stale triangle goes on from just past it; at most this many times per query (then it
# counts as a miss there: an object folded on itself so often is not worth a stuck ray).
STALE_STEPS = 16
# Every moved object's BVH is one more query per batch of rays: past this many, the next render rebuilds the
# base BVH from the current rows instead (once), and the instances start again from none.
MOST_INSTANCES = 8


@dataclass
class ObjectRows:
    """Where one placed object lies in the merged tracer.Mesh, and the transform it was placed with."""
    first_vertex: int
    vertex_count: int
    first_triangle: int
    triangle_count: int
    matrix: np.ndarray              # (4, 4) float64 object-to-world
    object_row: int = -1            # its row of Mesh.object_matrix, or -1 when the mesh has none


class _Instance:
    """A moved object's own BVH, over its rows as they were when it first moved (the reference pose)."""

    def __init__(self, vertices, triangles, normals, tangents, rows, reference):
        self.reference_vertices = vertices          # (V, 3) float32, world space at the reference pose
        self.reference_normals = normals            # (T, 3, 3) float32
        self.reference_tangents = tangents          # (J, T, 3, 4) float32 (Mesh.tangents' rows)
        self.rows = rows                            # (T,) int32 rows of the merged mesh
        self.reference = reference                  # (4, 4) the object's matrix at the reference pose
        self.accel = Accelerator(_Triangles(vertices, triangles))
        self.set_transform(np.eye(4))

    def set_transform(self, transform):
        """transform (4, 4): reference pose -> current pose, in world space."""
        self.transform = np.asarray(transform, np.float64)
        self.inverse = np.linalg.inv(self.transform)
        linear = self.transform[:3, :3]
        # Embree's normal is (v1 - v0) x (v2 - v0): under a linear map A it becomes cof(A) n = det(A) A^-T n
        self.cofactor = (np.linalg.det(linear) * np.linalg.inv(linear).T).astype(np.float32)

    def local_rays(self, origins, directions):
        """Rays in the reference pose's space (directions not renormalised, so t stays the same)."""
        linear = self.inverse[:3, :3].astype(np.float32)
        origins = origins @ linear.T + self.inverse[:3, 3].astype(np.float32)
        return np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(directions @ linear.T, np.float32)


class _Triangles:
    """The part of a Mesh an Accelerator reads."""

    def __init__(self, vertices, triangles):
        self.vertices, self.triangles = vertices, triangles


class LayeredAccelerator:
    """Accelerator's interface over a base BVH with stale rows plus the BVHs of moved objects."""

    def __init__(self, mesh):
        self.base = Accelerator(mesh)
        self.triangle_count = mesh.triangle_count
        self.dropped = self.base.dropped
        self.stale = None                           # (T,) bool rows whose base triangles are outdated
        self.instances = {}                         # object key -> _Instance
        finite = mesh.vertices[np.all(np.isfinite(mesh.vertices), axis=1)] if len(mesh.vertices) else None
        size = float(np.abs(finite).max()) if finite is not None and len(finite) else 1.0
        # the step past a stale hit: far below any ray offset of the tracer (2e-5 of the scene)
        self.step = max(size, 1e-30) * 1e-6

    @property
    def empty(self):
        return self.base.empty and not self.instances

    @property
    def layers(self):
        return [self.base] + [instance.accel for instance in self.instances.values()]

    @property
    def build_seconds(self):
        return sum(layer.build_seconds for layer in self.layers)

    @property
    def seconds(self):
        return sum(layer.seconds for layer in self.layers)

    @property
    def rays(self):
        return sum(layer.rays for layer in self.layers)

    def thread_seconds(self):
        return sum(layer.thread_seconds() for layer in self.layers)

    def add_instance(self, key, instance):
        self.instances[key] = instance
        if self.stale is None:
            self.stale = np.zeros(self.triangle_count, bool)
        self.stale[instance.rows] = True

    def _base_hits(self, origins, directions, tfar):
        """The base BVH's closest hits, stepping past stale triangles."""
        triangle, t, u, v, normal = self.base.intersect(origins, directions, tfar)
        if self.stale is None:
            return triangle, t, u, v, normal
        stuck = np.flatnonzero((triangle >= 0) & self.stale[np.minimum(np.maximum(triangle, 0), len(self.stale) - 1)])
        for _ in range(STALE_STEPS):
            if not len(stuck):
                return triangle, t, u, v, normal
            # t is the distance from the original origin: go on from just past the stale hit
            travelled = t[stuck] + np.float32(self.step)
            start = origins[stuck] + travelled[:, None] * directions[stuck]
            reach = np.asarray(tfar, np.float32)[stuck] - travelled
            go = reach > 0
            triangle[stuck[~go]] = -1
            t[stuck[~go]] = np.asarray(tfar, np.float32)[stuck[~go]]
            stuck, travelled, start, reach = stuck[go], travelled[go], start[go], reach[go]
            found, found_t, found_u, found_v, found_normal = self.base.intersect(start, directions[stuck], reach)
            triangle[stuck], u[stuck], v[stuck], normal[stuck] = found, found_u, found_v, found_normal
            t[stuck] = np.where(found >= 0, found_t + travelled, np.asarray(tfar, np.float32)[stuck])
            stuck = stuck[(found >= 0) & self.stale[np.maximum(found, 0)]]
        triangle[stuck] = -1
        t[stuck] = np.asarray(tfar, np.float32)[stuck]
        return triangle, t, u, v, normal

    def intersect(self, origins, directions, tfar):
        """As Accelerator.intersect: the closest hit over every layer, triangles as rows of the merged mesh."""
        origins = np.ascontiguousarray(origins, np.float32)
        directions = np.ascontiguousarray(directions, np.float32)
        triangle, t, u, v, normal = self._base_hits(origins, directions, tfar)
        for instance in self.instances.values():
            if not len(origins):
                break
            local_origins, local_directions = instance.local_rays(origins, directions)
            # the hit so far is the far end: only closer hits come back
            found, found_t, found_u, found_v, found_normal = instance.accel.intersect(local_origins,
                                                                                       local_directions, t)
            closer = np.flatnonzero(found >= 0)
            triangle[closer] = instance.rows[found[closer]]
            t[closer], u[closer], v[closer] = found_t[closer], found_u[closer], found_v[closer]
            normal[closer] = found_normal[closer] @ instance.cofactor.T
        return triangle, t, u, v, normal

    def occluded(self, origins, directions, tfar):
        """As Accelerator.occluded, over every layer."""
        origins = np.ascontiguousarray(origins, np.float32)
        directions = np.ascontiguousarray(directions, np.float32)
        blocked = self.base.occluded(origins, directions, tfar)
        if self.stale is not None:
            # blocked by the base may be blocked by a stale triangle only: ask again, stepping past those
            check = np.flatnonzero(blocked)
            if len(check):
                blocked[check] = self._base_hits(origins[check], directions[check],
                                                 np.asarray(tfar, np.float32)[check])[0] >= 0
        for instance in self.instances.values():
            open_rows = np.flatnonzero(~blocked)
            if not len(open_rows):
                break
            local_origins, local_directions = instance.local_rays(origins[open_rows], directions[open_rows])
            blocked[open_rows] = instance.accel.occluded(local_origins, local_directions,
                                                         np.asarray(tfar, np.float32)[open_rows])
        return blocked


class Session:
    """A Scene with its Embree scene kept between renders. Not thread-safe: one thread uses it at a time
    (the viewport's worker; the render thread with Persistent Data).

    objects: {key: ObjectRows} of the placed objects that move() may move; counts: what was (re)built.
    """

    def __init__(self, scene, objects=None):
        self.scene = scene
        self.objects = dict(objects or {})
        self._accel = None
        self._context = None
        self._context_key = None
        self._view_contexts = {}        # settings -> context, for context(..., exact=False)
        self._moved_contexts = {}       # the same from before the last moves, for context(..., preview=True)
        self.counts = dict(bvh_builds=0, bvh_seconds=0.0, instance_builds=0, instance_seconds=0.0, moves=0,
                           contexts=0, context_seconds=0.0)

    # -- changes ---------------------------------------------------------------------------------
    def _changed(self):
        self._context = self._context_key = None
        self._view_contexts.clear()
        self._moved_contexts.clear()

    def set_mesh(self, mesh, objects=None):
        """A new merged mesh (shapes changed, objects added or removed): the BVH is rebuilt on next use."""
        self.scene = dataclasses.replace(self.scene, mesh=mesh)
        self.objects = dict(objects or {})
        self._accel = None
        self._changed()

    def set_materials(self, materials, textures=None, programs=None):
        """New material rows (the same rows for the same materials: the mesh's material_index stays), with
        their textures and programs."""
        changes = dict(materials=materials)
        if textures is not None:
            changes["textures"] = textures
        if programs is not None:
            changes["programs"] = programs
        self.scene = dataclasses.replace(self.scene, **changes)
        self._changed()

    def set_lights(self, lights):
        self.scene = dataclasses.replace(self.scene, lights=lights)
        self._changed()

    def set_world(self, world):
        self.scene = dataclasses.replace(self.scene, world=world)
        self._changed()

    def set_camera(self, camera):
        self.scene = dataclasses.replace(self.scene, camera=camera)
        self._changed()

    def move(self, key, matrix):
        """Re-place object `key` with object-to-world `matrix` (4, 4) without rebuilding the base BVH.

        Returns False when it cannot (unknown object, a mirroring change, a singular matrix): the caller
        then merges the mesh anew (set_mesh)."""
        entry = self.objects.get(key)
        matrix = np.asarray(matrix, np.float64)
        if entry is None or not np.all(np.isfinite(matrix)):
            return False
        if np.array_equal(matrix, entry.matrix):
            return True
        accel = self.accel()
        mesh = self.scene.mesh
        vertex_rows = slice(entry.first_vertex, entry.first_vertex + entry.vertex_count)
        triangle_rows = slice(entry.first_triangle, entry.first_triangle + entry.triangle_count)
        instance = accel.instances.get(key)
        if instance is None and len(accel.instances) >= MOST_INSTANCES:
            # rows already hold every moved object where it is: a new base BVH over them has no stale rows
            self._accel = None
            accel = self.accel()
        if instance is None:
            determinant = np.linalg.det(entry.matrix[:3, :3])
            if not np.isfinite(determinant) or abs(determinant) < 1e-30:
                return False
            started = time.perf_counter()
            instance = _Instance(mesh.vertices[vertex_rows].copy(),
                                 np.ascontiguousarray(mesh.triangles[triangle_rows] - entry.first_vertex),
                                 mesh.normals[triangle_rows].copy(), mesh.tangents[:, triangle_rows].copy(),
                                 np.arange(entry.first_triangle, entry.first_triangle + entry.triangle_count,
                                           dtype=np.int32), entry.matrix.copy())
            accel.add_instance(key, instance)
            self.counts["instance_builds"] += 1
            self.counts["instance_seconds"] += time.perf_counter() - started
        transform = matrix @ np.linalg.inv(instance.reference)
        linear = transform[:3, :3]
        determinant = np.linalg.det(linear)
        if not np.isfinite(determinant) or determinant <= 1e-30:
            return False    # mirrored against the reference pose: the winding would have to flip
        instance.set_transform(transform)
        # the merged rows follow, for the shading (normals, smooth patches, emitters, the glass probe)
        mesh.vertices[vertex_rows] = (instance.reference_vertices @ linear.T.astype(np.float32)
                                      + transform[:3, 3].astype(np.float32))
        normals = instance.reference_normals @ np.linalg.inv(linear).astype(np.float32)
        normals /= np.maximum(np.linalg.norm(normals, axis=2, keepdims=True), np.float32(1e-30))
        mesh.normals[triangle_rows] = normals
        if mesh.tangents.shape[0]:
            # tangents are directions: by the linear part, renormalised; the bitangent sign stays (no mirror)
            tangents = instance.reference_tangents.copy()
            direction = tangents[..., :3] @ linear.T.astype(np.float32)
            direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), np.float32(1e-30))
            tangents[..., :3] = direction
            mesh.tangents[:, triangle_rows] = tangents
        if 0 <= entry.object_row < len(mesh.object_matrix):
            mesh.object_matrix[entry.object_row] = matrix[:3].astype(np.float32)
        entry.matrix = matrix.copy()
        self.counts["moves"] += 1
        # The contexts from before the move share the moved rows (updated in place) and the accelerator;
        # only what they copied of the mesh (emitting triangles, the glass probe) and their offsets are
        # older: good for a coarse preview, not for the passes that refine.
        moved = {**self._moved_contexts, **self._view_contexts}
        self._changed()
        self._moved_contexts = moved
        return True

    # -- rendering -------------------------------------------------------------------------------
    def accel(self):
        """The LayeredAccelerator over the current mesh, built on first use after set_mesh."""
        if self._accel is None:
            started = time.perf_counter()
            self._accel = LayeredAccelerator(self.scene.mesh)
            self.counts["bvh_builds"] += 1
            self.counts["bvh_seconds"] += time.perf_counter() - started
        return self._accel

    def context(self, settings, camera=None, exact=True, preview=False):
        """The render context for settings (and camera, else the scene's), rebuilt only after a change.

        exact=False (the interactive view): a camera that moved swaps the camera alone into the context kept
        for these settings, so a view change costs no rebuild; the ray offsets keep the scene size (which
        counts the camera's position) of that context's build. exact=True renders what render() would.
        preview=True (a coarse pass) also takes a context kept from before objects moved, as it is."""
        if not exact:
            key = repr(settings)
            contexts = self._view_contexts
            if key not in contexts and preview and key in self._moved_contexts:
                contexts = self._moved_contexts     # kept apart: never used by the passes that refine
            kept = contexts.get(key)
            if kept is None:
                kept = contexts[key] = self.context(settings, camera)
                return kept
            if camera is None or _camera_key(camera) == _camera_key(kept.scene.camera):
                return kept
            kept = contexts[key] = kept.with_camera(camera)
            return kept
        scene = self.scene if camera is None else dataclasses.replace(self.scene, camera=camera)
        key = (repr(settings), _camera_key(scene.camera))
        if self._context is None or self._context_key != key:
            accel = self.accel()
            started = time.perf_counter()
            self._context = _Context(scene, settings, accel=accel)
            self._context_key = key
            self.counts["contexts"] += 1
            self.counts["context_seconds"] += time.perf_counter() - started
        return self._context

    def render(self, settings=None, camera=None, exact=True, preview=False, **kwargs):
        """tracer.render of the session's scene (with camera, if given) through the kept context (see
        context() for exact and preview)."""
        settings = settings or self.scene.settings
        context = self.context(settings, camera, exact, preview)
        if not isinstance(context.accel, LayeredAccelerator):
            raise SceneError("session context without its accelerator")
        return render(context.scene, settings, context=context, **kwargs)


def _camera_key(camera):
    return tuple((name, value.tobytes() if isinstance(value, np.ndarray) else value)
                 for name, value in dataclasses.asdict(camera).items())
