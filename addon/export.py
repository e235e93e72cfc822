"""Evaluated depsgraph -> tracer.Scene: meshes and their instances, camera, lights and world.

Everything comes from the depsgraph the engine is given (never bpy.context), and mesh data is read
with foreach_get into numpy: there is no Python loop per vertex, triangle or pixel.
"""
import math
import time

import bpy
import numpy as np

from .. import tracer
from . import compat
from .materials import MISSING_IMAGE, MaterialTable, follow_link, mapping_matrix, read_image


class ExportError(Exception):
    """A scene the user has to fix before it can render (e.g. no camera); the message says what to do."""


# Object types Blender turns into meshes. Since 3.0 their mesh arrives in object_instances as a MESH
# instance of the object itself; to_mesh() is only the fallback when it does not (older behaviour).
MESH_LIKE = {"CURVE", "FONT", "SURFACE", "META"}


# Blender builds parts of an evaluated mesh only when they are first read: a Subdivision modifier's result,
# the loop triangles, the normals. That time is Blender's own evaluation (Cycles waits for it too), not the
# conversion's: export_scene leaves it in last_export_stats["blender_evaluation_seconds"].
last_export_stats = {}
_evaluated = set()


def _evaluate(mesh):
    """Make Blender build what it builds lazily of an evaluated mesh (once per mesh and export), timed."""
    key = mesh.as_pointer()
    if key in _evaluated:
        return
    _evaluated.add(key)
    started = time.perf_counter()
    if len(mesh.vertices):
        if len(mesh.loops) != 3 * len(mesh.polygons) and len(mesh.loop_triangle_polygons):
            # the triangles' polygons, not the triangles: those of quads are split here (_split_quads)
            mesh.loop_triangle_polygons[0].value
        domain = getattr(mesh, "normals_domain", "CORNER")
        normals = getattr(mesh, {"POINT": "vertex_normals", "FACE": "polygon_normals"}.get(domain, "corner_normals"),
                          None)
        if normals is not None and len(normals):
            normals[0].vector[0]
    _add_evaluation_seconds(time.perf_counter() - started)


def _add_evaluation_seconds(seconds):
    last_export_stats["blender_evaluation_seconds"] = last_export_stats.get("blender_evaluation_seconds", 0.0) + seconds


def export_scene(depsgraph, report):
    """The whole scene seen by the depsgraph as a tracer.Scene (settings left at their defaults).

    report(level, message) receives user-facing problems; ExportError is raised for fatal ones.
    """
    last_export_stats.clear()
    last_export_stats["blender_evaluation_seconds"] = 0.0
    camera = export_camera(depsgraph, report)
    table = MaterialTable(report)
    mesh = export_meshes(depsgraph, table, report)
    lights = export_lights(depsgraph, report)
    world = export_world(depsgraph, report)
    return tracer.Scene(mesh=mesh, materials=table.materials(), camera=camera, lights=lights, world=world,
                        textures=table.textures())


# -- meshes ---------------------------------------------------------------------------------------

class MeshData:
    """One evaluated mesh read into numpy, in the object's local space, kept compact: values stay on the
    domain Blender stores them on (vertex, polygon or corner) and are expanded per triangle corner only
    when the mesh is placed, so a mesh used by many instances costs its own size once.

    positions (V, 3) float32; triangles (T, 3) int32 vertex indices; corners (T, 3) int32 the corners
    (loops) of each triangle, or None when triangle t is corners 3t, 3t+1, 3t+2 (a mesh of triangles
    only); triangle_polygons (T,) int32, or None when triangle t is polygon t; normals (N, 3) float32 on
    normals_domain (POINT / FACE / CORNER, as Mesh.normals_domain); uvs (C, 2) float32 or None;
    material_slot (T,) int32 or None (all slot 0); texspace_location, texspace_size (3,) float32 for
    Generated coordinates. in_rows: positions and triangles are the merged mesh's own rows (read there
    for the one instance of the mesh), uvs_in_rows: so are the UVs.
    """
    __slots__ = ("positions", "triangles", "corners", "triangle_polygons", "normals", "normals_domain", "uvs",
                 "material_slot", "texspace_location", "texspace_size", "_generated", "in_rows", "uvs_in_rows")

    @property
    def triangle_count(self):
        return len(self.triangles)

    def generated(self):
        """Generated coordinates per vertex (V, 3) float32, computed on first use."""
        if self._generated is None:
            self._generated = generated_coordinates(self.positions, self.texspace_location, self.texspace_size)
        return self._generated


def _attribute(mesh, name, domain, data_type, count, width=1, out=None):
    """The generic attribute `name` as a numpy array ((count,) or (count, width)), or None when the mesh has
    no such attribute on that domain. Attribute data is one contiguous block that foreach_get copies at
    once; the older RNA collections (vertices, loops, polygons) go element by element, 10-50x slower.
    out: a C-contiguous array of count * width values to read into instead of a new one."""
    attribute = mesh.attributes.get(name)
    if attribute is None or attribute.domain != domain or attribute.data_type != data_type:
        return None
    dtype, field = (np.int32, "value") if data_type == "INT" else (np.float32, "vector")
    values = np.empty(count * width, dtype) if out is None else out.reshape(-1)
    attribute.data.foreach_get(field, values)
    return values.reshape(-1, width) if width > 1 else values


def _read(collection, field, count, dtype, width=1, out=None):
    """collection.foreach_get(field) into a new numpy array ((count,) or (count, width)), or into out."""
    values = np.empty(count * width, dtype) if out is None else out.reshape(-1)
    collection.foreach_get(field, values)
    return values.reshape(-1, width) if width > 1 else values


def mesh_size(mesh):
    """(vertices, triangles, has UVs) of an evaluated bpy Mesh as read_mesh will read it, without reading it."""
    _evaluate(mesh)
    corner_count, polygon_count = len(mesh.loops), len(mesh.polygons)
    triangle_count = polygon_count if corner_count == 3 * polygon_count else len(mesh.loop_triangles)
    has_uvs = corner_count > 0 and any(layer.active_render for layer in mesh.uv_layers)
    return len(mesh.vertices), triangle_count, has_uvs


def read_mesh(mesh, texspace_mesh=None, rows=None):
    """Read an evaluated bpy Mesh into a MeshData with foreach_get.

    texspace_mesh: the data-block whose texture space defines Generated coordinates (Cycles uses the
    original object's data); defaults to mesh itself. rows: a _Rows of the merged mesh sized by
    mesh_size(): positions, triangles (local indices) and, for meshes of triangles only, UVs are read
    straight into them, and the MeshData refers to them.
    """
    data = MeshData()
    vertex_count, corner_count, polygon_count = len(mesh.vertices), len(mesh.loops), len(mesh.polygons)
    only_triangles = corner_count == 3 * polygon_count
    positions_out = None if rows is None else rows.vertices
    data.positions = _attribute(mesh, "position", "POINT", "FLOAT_VECTOR", vertex_count, 3, out=positions_out)
    if data.positions is None:
        data.positions = _read(mesh.vertices, "co", vertex_count, np.float32, 3, out=positions_out)
    corners_out = rows.triangles if rows is not None and only_triangles else None
    corner_vertices = _attribute(mesh, ".corner_vert", "CORNER", "INT", corner_count, out=corners_out)
    if corner_vertices is None:
        corner_vertices = _read(mesh.loops, "vertex_index", corner_count, np.int32, out=corners_out)

    # Polygons are consecutive runs of corners of at least 3; 3 corners each means every polygon is
    # its own triangle (Blender's loop triangle t is corners 3t..3t+2): no loop_triangles to compute or read.
    if only_triangles:
        data.corners = data.triangle_polygons = None
        data.triangles = corner_vertices.reshape(-1, 3)
    else:
        triangle_count = len(mesh.loop_triangles)
        data.triangle_polygons = _read(mesh.loop_triangle_polygons, "value", triangle_count, np.int32)
        data.corners = _split_quads(data.positions, corner_vertices, data.triangle_polygons, polygon_count)
        if data.corners is None:    # n-gons: Blender's own triangulation (ear clipping, beautified)
            data.corners = _read(mesh.loop_triangles, "loops", triangle_count, np.int32, 3)
        data.triangles = np.take(corner_vertices, data.corners, out=None if rows is None else rows.triangles,
                                 mode="clip")
    del corner_vertices

    # Blender 4.1+ corner normals follow normals_domain, sharp faces/edges and custom normals; when the
    # domain is POINT or FACE they are copies of the vertex or polygon normals, read those instead.
    data.normals_domain = getattr(mesh, "normals_domain", "CORNER")
    if data.normals_domain == "POINT":
        data.normals = _read(mesh.vertex_normals, "vector", vertex_count, np.float32, 3)
    elif data.normals_domain == "FACE":
        data.normals = _read(mesh.polygon_normals, "vector", polygon_count, np.float32, 3)
    else:
        data.normals_domain = "CORNER"
        data.normals = _read(mesh.corner_normals, "vector", corner_count, np.float32, 3)

    # Material indices are the "material_index" attribute; a mesh without it uses slot 0 everywhere.
    polygon_material = _attribute(mesh, "material_index", "FACE", "INT", polygon_count)
    if polygon_material is not None and data.triangle_polygons is not None:
        polygon_material = polygon_material[data.triangle_polygons]
    data.material_slot = polygon_material

    uv_layer = next((layer for layer in mesh.uv_layers if layer.active_render), None)
    data.uvs = None
    data.uvs_in_rows = rows is not None and only_triangles and rows.uvs is not None
    # a mesh read into merged rows without UVs (no texture reads them) needs none either
    if uv_layer is not None and corner_count and (rows is None or rows.uvs is not None):
        uvs_out = rows.uvs if data.uvs_in_rows else None
        data.uvs = _attribute(mesh, uv_layer.name, "CORNER", "FLOAT2", corner_count, 2, out=uvs_out)
        if data.uvs is None:
            data.uvs = _read(uv_layer.data, "uv", corner_count, np.float32, 2, out=uvs_out)

    data.texspace_location, data.texspace_size = texture_space(texspace_mesh or mesh)
    data._generated = None
    data.in_rows = rows is not None
    return data


def _split_quads(positions, corner_vertices, triangle_polygons, polygon_count):
    """The corners (T, 3) int32 of Blender's loop triangles of a mesh of triangles and quads, or None when it
    has larger polygons.

    Reading mesh.loop_triangles goes through an RNA getter per triangle (0.11 s per million triangles);
    its polygons (loop_triangle_polygons) are one array. Polygon p's triangles are consecutive from
    triangle (its first corner) - 2p, so triangle t of polygon p starts at corner t + 2p (t + 2p - 1 for a
    quad's second). Blender splits a quad (corners 0..3) into (0, 1, 2) and (0, 2, 3), or into (0, 1, 3) and
    (1, 2, 3) where the 0-2 diagonal folds it (is_quad_flip_v3_first_third_fast:
    ((p1 - p0) x (p2 - p0)) . ((p3 - p0) x (p2 - p0)) > 0, in float32 as here).
    """
    count = len(triangle_polygons)
    if polygon_count == 0 or count == 0 or count > 2 * polygon_count:
        return None
    second = np.zeros(count, bool)          # a quad's second triangle
    np.equal(triangle_polygons[1:], triangle_polygons[:-1], out=second[1:])
    if count - np.count_nonzero(second) != polygon_count or (second[1:] & second[:-1]).any():
        return None                         # a polygon of 3 or more triangles: an n-gon
    start = np.arange(count, dtype=np.int32)
    start += triangle_polygons
    start += triangle_polygons
    start -= second
    corners = np.empty((count, 3), np.int32)
    corners[:, 0] = start
    np.add(start, 1, out=corners[:, 1])
    corners[:, 1] += second
    np.add(corners[:, 1], 1, out=corners[:, 2])
    quads = np.flatnonzero(second)          # each quad by its second triangle
    if len(quads):
        first = np.take(start, quads)       # the quad's corner 0
        p0, p1, p2, p3 = (np.take(positions, np.take(corner_vertices, first + k, mode="clip"), axis=0, mode="clip")
                          for k in range(4))
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (np.ascontiguousarray((p - p0).T) for p in (p1, p2, p3))
        # (a x b) . (c x b) with a, b, c = p1 - p0, p2 - p0, p3 - p0
        folded = ((ay * bz - az * by) * (cy * bz - cz * by) + (az * bx - ax * bz) * (cz * bx - cx * bz)
                  + (ax * by - ay * bx) * (cx * by - cy * bx)) > 0
        if folded.any():
            second_rows, first = quads[folded], first[folded]
            corners[second_rows - 1, 2] = first + 3
            corners[second_rows] = np.stack([first + 1, first + 2, first + 3], axis=1)
    return corners


def texture_space(owner):
    """(location, size), each (3,) float32, of a data-block's texture space; size 0 reads as 1."""
    location = np.array(getattr(owner, "texspace_location", (0, 0, 0)), np.float32)
    size = np.array(getattr(owner, "texspace_size", (1, 1, 1)), np.float32)
    return location, np.where(np.abs(size) > 1e-12, size, 1.0)


def generated_coordinates(positions, location, size):
    """Cycles' Generated coordinates: local positions (V, 3) mapped so the texture space box is [0, 1]^3."""
    generated = np.subtract(positions, location, dtype=np.float32)
    generated /= 2 * size
    generated += np.float32(0.5)
    return generated


class MeshCache:
    """Evaluated meshes read once, however many instances use them. `reads` counts actual reads."""

    def __init__(self):
        self._entries = {}
        self.reads = 0

    def __contains__(self, key):
        return key in self._entries

    def get(self, key, read):
        entry = self._entries.get(key)
        if entry is None:
            entry = self._entries[key] = read()
            self.reads += 1
        return entry


# Rows per block where a step needs a temporary: bounds it to a few MB however large the mesh.
BLOCK = 1 << 16


class _Rows:
    """One placement's rows of the merged arrays: vertices (V, 3), the others (T, ...); uvs, generated may be None."""
    __slots__ = ("vertices", "triangles", "normals", "material_index", "uvs", "generated")

    def __init__(self, **arrays):
        for name in self.__slots__:
            setattr(self, name, arrays.get(name))


class _Placement:
    """One instance of a mesh in the world and where it goes in the merged arrays."""
    __slots__ = ("data", "vertex_count", "triangle_count", "has_uvs", "matrix", "determinant", "slot_rows",
                 "first_vertex", "first_triangle", "failed", "wants_uvs", "wants_generated")

    def __init__(self, data, size, matrix, determinant, slot_rows):
        self.data, self.matrix, self.determinant, self.slot_rows = data, matrix, determinant, slot_rows
        self.vertex_count, self.triangle_count, self.has_uvs = size
        self.failed = False
        self.wants_uvs = self.wants_generated = True


class _Batch:
    """Meshes placed in the world, merged into one tracer.Mesh without intermediate copies.

    First every placement is recorded with its size (add, add_mesh); then allocate() makes the merged
    arrays once. A mesh with one placement is then read straight into its rows (read_into, while the
    depsgraph is walked a second time, as its data is only safe to read during that walk); a mesh with
    several is read once (the cache) and each placement is transformed into its rows (mesh()).
    """

    def __init__(self, cache):
        self.cache = cache
        self.placements = []
        self.waiting = {}           # key -> the placement of a mesh seen once, read in the second walk
        self.vertex_count = self.triangle_count = 0
        self.arrays = None

    def add(self, data, matrix, slot_rows):
        """Place a read MeshData transformed by matrix (4, 4); slot_rows (S,) int32 maps slots to material rows."""
        return self._record(data, (len(data.positions), data.triangle_count, data.uvs is not None), matrix, slot_rows)

    def add_mesh(self, key, mesh, read, matrix, slot_rows):
        """Place the evaluated bpy Mesh under key; read() reads it into a MeshData when it is used again."""
        first = self.waiting.pop(key, None)
        if first is None and key not in self.cache:
            placement = self._record(None, mesh_size(mesh), matrix, slot_rows)
            if placement is not None:
                self.waiting[key] = placement
            return
        try:
            data = self.cache.get(key, read)
        except Exception:
            if first is not None:
                self.placements.remove(first)
                self._count(first, -1)
            raise
        if first is not None:
            first.data = data
        self.add(data, matrix, slot_rows)

    def _record(self, data, size, matrix, slot_rows):
        placement = _Placement(data, size, matrix, np.linalg.det(matrix[:3, :3]), slot_rows)
        if placement.triangle_count == 0:
            return None
        if not np.isfinite(placement.determinant) or abs(placement.determinant) < 1e-30:
            return None  # zero scale: the instance has no area and nothing to render
        self.placements.append(placement)
        self._count(placement, 1)
        return placement

    def _count(self, placement, sign):
        self.vertex_count += sign * placement.vertex_count
        self.triangle_count += sign * placement.triangle_count

    def allocate(self, generated=True, uvs=True, uv_materials=None, generated_materials=None):
        """Make the merged arrays; generated=False / uvs=False leave out Generated coordinates / UVs (36 / 24
        bytes a triangle) when no texture reads them. uv_materials / generated_materials: (M,) bool, the
        material rows whose textures read them; the rows of placements with none of those materials stay
        zero, never written (np.zeros pages cost no memory until touched). None: every placement's."""
        for placement in self.placements:
            if uv_materials is not None:
                placement.wants_uvs = bool(uv_materials[placement.slot_rows].any())
            if generated_materials is not None:
                placement.wants_generated = bool(generated_materials[placement.slot_rows].any())
        count = self.triangle_count
        any_uvs = uvs and any(placement.has_uvs and placement.wants_uvs for placement in self.placements)
        self.arrays = _Rows(
            vertices=np.empty((self.vertex_count, 3), np.float32), triangles=np.empty((count, 3), np.int32),
            normals=np.empty((count, 3, 3), np.float32), material_index=np.empty(count, np.int32),
            # np.zeros maps untouched pages lazily: rows of meshes without UVs stay zero without costing memory.
            uvs=np.zeros((count, 3, 2), np.float32) if any_uvs else None,
            generated=np.zeros((count, 3, 3), np.float32) if generated else None)
        first_vertex = first_triangle = 0
        for placement in self.placements:
            placement.first_vertex, placement.first_triangle = first_vertex, first_triangle
            first_vertex += placement.vertex_count
            first_triangle += placement.triangle_count

    def _rows(self, placement):
        vertices = slice(placement.first_vertex, placement.first_vertex + placement.vertex_count)
        triangles = slice(placement.first_triangle, placement.first_triangle + placement.triangle_count)
        arrays = self.arrays
        return _Rows(vertices=arrays.vertices[vertices], triangles=arrays.triangles[triangles],
                     normals=arrays.normals[triangles], material_index=arrays.material_index[triangles],
                     uvs=None if arrays.uvs is None or not placement.wants_uvs else arrays.uvs[triangles],
                     generated=None if arrays.generated is None or not placement.wants_generated
                     else arrays.generated[triangles])

    def read_into(self, key, mesh, texspace_mesh):
        """Read the mesh of a waiting placement straight into its rows and place it there."""
        placement = self.waiting.pop(key)
        try:
            if mesh_size(mesh) != (placement.vertex_count, placement.triangle_count, placement.has_uvs):
                raise RuntimeError(f"mesh {mesh.name!r} changed size between the two walks of the depsgraph")
            rows = self._rows(placement)
            _place(read_mesh(mesh, texspace_mesh, rows), placement, rows)
        except Exception:
            placement.failed = True
            raise
        finally:
            self.cache.reads += 1

    def mesh(self):
        """The merged tracer.Mesh (after allocate() and every read_into())."""
        if self.waiting:
            raise RuntimeError(f"{len(self.waiting)} meshes were not found again in the depsgraph")
        if not self.placements:
            return tracer.Mesh.empty()
        for placement in self.placements:
            if placement.data is not None:
                _place(placement.data, placement, self._rows(placement))
        failed = [placement for placement in self.placements if placement.failed]
        if failed:
            self._remove(failed)
        arrays = self.arrays
        return tracer.Mesh(vertices=arrays.vertices, triangles=arrays.triangles, normals=arrays.normals,
                           material_index=arrays.material_index, uvs=arrays.uvs, generated=arrays.generated)

    def _remove(self, failed):
        """Take the rows of placements whose mesh could not be read out of the merged arrays."""
        keep_vertex = np.ones(self.vertex_count, bool)
        keep_triangle = np.ones(self.triangle_count, bool)
        for placement in failed:
            keep_vertex[placement.first_vertex:placement.first_vertex + placement.vertex_count] = False
            keep_triangle[placement.first_triangle:placement.first_triangle + placement.triangle_count] = False
        renumber = (np.cumsum(keep_vertex) - 1).astype(np.int32)
        arrays = self.arrays
        arrays.vertices = arrays.vertices[keep_vertex]
        arrays.triangles = renumber[arrays.triangles[keep_triangle]]
        for name in ("normals", "material_index", "uvs", "generated"):
            if getattr(arrays, name) is not None:
                setattr(arrays, name, getattr(arrays, name)[keep_triangle])


def _place(data, placement, rows):
    """Write data transformed by the placement into its rows (a _Rows)."""
    if rows.generated is not None:
        generated = data.generated()    # from local positions: before they are transformed in place below
        _per_corner(data, generated, "POINT", rows.generated)
        del generated
    # float32 throughout (Embree traces in float32 anyway); the identity needs no arithmetic at all.
    normal_values = data.normals
    matrix = placement.matrix
    if not np.array_equal(matrix, np.eye(4)):
        linear, translation = matrix[:3, :3], matrix[:3, 3].astype(np.float32)
        transpose, inverse = linear.T.astype(np.float32), np.linalg.inv(linear).astype(np.float32)
        # Normals transform by the inverse transpose: n' = n @ inverse(linear), then renormalise. They are
        # transformed where Blender stores them (per vertex, say), before being spread over the corners.
        if not data.in_rows:
            normal_values = np.empty_like(data.normals)
        for start in range(0, max(len(data.positions), len(normal_values)), BLOCK):
            block = slice(start, start + BLOCK)
            np.matmul(data.positions[block], transpose, out=rows.vertices[block])
            rows.vertices[block] += translation
            normals = data.normals[block] @ inverse
            length = np.sqrt(np.einsum("nd,nd->n", normals, normals))
            normals /= np.maximum(length, np.float32(1e-30))[:, None]
            normal_values[block] = normals
    elif not data.in_rows:
        rows.vertices[:] = data.positions
    _per_corner(data, normal_values, data.normals_domain, rows.normals)
    if rows.uvs is not None and data.uvs is not None and not data.uvs_in_rows:
        _per_corner(data, data.uvs, "CORNER", rows.uvs)
    if data.material_slot is None:
        rows.material_index[:] = placement.slot_rows[0]
    else:   # clip: unknown slots -> the last one
        np.take(placement.slot_rows, data.material_slot, out=rows.material_index, mode="clip")
    # Last of the gathers by vertex: data.triangles may be these very rows (read in place).
    np.add(data.triangles, placement.first_vertex, out=rows.triangles)
    if placement.determinant < 0:
        # A mirroring transform turns faces inside out; swap two corners so winding still agrees
        # with the shading normals (inside/outside of glass comes from the winding).
        for array in (rows.triangles, rows.normals, rows.uvs if data.uvs is not None else None, rows.generated):
            if array is not None:
                _swap_last_two_corners(array)


def _per_corner(data, values, domain, out):
    """out (T, 3, k) = values (rows of domain POINT, FACE or CORNER, k wide) at each triangle corner."""
    if domain == "POINT":
        np.take(values, data.triangles, axis=0, out=out, mode="clip")  # clip: no buffered copy of out
    elif domain == "CORNER":
        if data.corners is None:
            out[:] = values.reshape(out.shape)
        else:
            np.take(values, data.corners, axis=0, out=out, mode="clip")
    else:
        for start in range(0, len(out), BLOCK):
            block = slice(start, start + BLOCK)
            out[block] = (values[block] if data.triangle_polygons is None
                          else values[data.triangle_polygons[block]])[:, None, :]


def _swap_last_two_corners(array):
    """Swap corners 1 and 2 of every triangle of array (T, 3, ...) in place, a block at a time."""
    for start in range(0, len(array), BLOCK):
        block = array[start:start + BLOCK]
        block[:, [1, 2]] = block[:, [2, 1]]


def _matrix(matrix_world):
    """A mathutils Matrix (copied by numpy) as a (4, 4) float64 array."""
    return np.array(matrix_world, dtype=np.float64).reshape(4, 4)


def _slot_rows(obj, mesh, table):
    """Material rows for the object's material slots (object- or data-linked, as evaluated)."""
    materials = [slot.material for slot in obj.material_slots]
    if not materials:
        materials = list(mesh.materials)
    if not materials:
        materials = [None]
    return np.array([table.row_index(material) for material in materials], np.int32)


def export_meshes(depsgraph, table, report, cache=None, coordinates=None):
    """All visible geometry of the depsgraph merged into one world-space tracer.Mesh.

    table: a materials.MaterialTable that hands out material rows. cache: a MeshCache to reuse
    (its `reads` tells how many meshes were actually read). UVs and Generated coordinates (24 and 36
    bytes a triangle) are exported only when a texture reads them; coordinates={"uvs": True,
    "generated": True} exports them regardless.
    """
    try:
        return _export_meshes(depsgraph, table, report, cache, coordinates)
    finally:
        _evaluated.clear()      # mesh pointers are only meaningful within one export


def _export_meshes(depsgraph, table, report, cache, coordinates):
    cache = MeshCache() if cache is None else cache
    batch = _Batch(cache)
    mesh_like = {}          # original object pointer -> (evaluated object, matrix) for the to_mesh fallback
    has_mesh_instance = set()
    for instance in depsgraph.object_instances:
        obj = instance.object
        if not instance.show_self:
            continue  # e.g. a particle emitter with "Show Emitter" off
        if instance.is_instance and instance.parent is not None and instance.parent.original == obj.original:
            has_mesh_instance.add(obj.original.as_pointer())
        data = _mesh_of(obj)
        if data is not None:
            if data.is_editmode:
                _add_to_mesh(obj, instance.matrix_world, depsgraph, batch, cache, table, report,
                             key=("edit", obj.original.as_pointer()))
                continue
            try:
                batch.add_mesh(("mesh", data.as_pointer()), data, lambda: read_mesh(data, _texspace_owner(obj, data)),
                               _matrix(instance.matrix_world), _slot_rows(obj, data, table))
            except Exception as error:  # degenerate data in one object must not stop the render
                report("WARNING", f"Object '{obj.name}': cannot read its mesh ({error}); left out")
        elif obj.type in MESH_LIKE and not instance.is_instance:
            mesh_like[obj.original.as_pointer()] = (obj, instance.matrix_world.copy())
    for pointer, (obj, matrix) in mesh_like.items():
        if pointer not in has_mesh_instance:
            _add_to_mesh(obj, matrix, depsgraph, batch, cache, table, report, key=("to_mesh", pointer))
    # which material rows' textures read UVs / Generated coordinates (a loop over materials, not geometry)
    entries = table.texture_table.entries
    reads = [entries[row["texture"]].get("coordinates") if row.get("texture", -1) >= 0 else None for row in table.rows]
    by_material = {kind: np.array([read == kind for read in reads] or [False], bool)
                   for kind in (tracer.scene.COORDS_UV, tracer.scene.COORDS_GENERATED)}
    forced = coordinates or {}
    batch.allocate(generated=forced.get("generated", bool(by_material[tracer.scene.COORDS_GENERATED].any())),
                   uvs=forced.get("uvs", bool(by_material[tracer.scene.COORDS_UV].any())),
                   uv_materials=None if forced.get("uvs") else by_material[tracer.scene.COORDS_UV],
                   generated_materials=None if forced.get("generated") else by_material[tracer.scene.COORDS_GENERATED])
    # Second walk: meshes with a single placement are read straight into their rows.
    if batch.waiting:
        for instance in depsgraph.object_instances:
            obj = instance.object
            data = _mesh_of(obj) if instance.show_self else None
            key = None if data is None else ("mesh", data.as_pointer())
            if key in batch.waiting:
                try:
                    batch.read_into(key, data, _texspace_owner(obj, data))
                except Exception as error:  # degenerate data in one object must not stop the render
                    report("WARNING", f"Object '{obj.name}': cannot read its mesh ({error}); left out")
                if not batch.waiting:
                    break
    return batch.mesh()


def _mesh_of(obj):
    """The evaluated bpy Mesh of a MESH object, or None. The first access of a Subdivision modifier's result
    makes Blender build it: that time goes to last_export_stats["blender_evaluation_seconds"]."""
    started = time.perf_counter()
    data = obj.data
    _add_evaluation_seconds(time.perf_counter() - started)
    return data if obj.type == "MESH" and isinstance(data, bpy.types.Mesh) else None


def _texspace_owner(obj, data):
    """Cycles' Generated coordinates use the original object's texture space."""
    original = getattr(obj.original, "data", None)
    return original if hasattr(original, "texspace_location") else data


def _add_to_mesh(obj, matrix_world, depsgraph, batch, cache, table, report, key):
    """Geometry through obj.to_mesh() (edit-mode meshes, curves on Blenders without mesh instances)."""
    def read():
        mesh = obj.to_mesh(preserve_all_data_layers=True, depsgraph=depsgraph)
        try:
            if mesh is None:
                return None
            return read_mesh(mesh, _texspace_owner(obj, mesh)), _slot_rows(obj, mesh, table)
        finally:
            obj.to_mesh_clear()
    try:
        entry = cache.get(key, read)
    except Exception as error:
        report("WARNING", f"Object '{obj.name}': cannot convert it to a mesh ({error}); left out")
        return
    if entry is not None:
        batch.add(entry[0], _matrix(matrix_world), entry[1])


# -- camera ---------------------------------------------------------------------------------------

def render_resolution(render):
    """Full-frame pixel size as Blender computes it: resolution * percentage / 100 (integer)."""
    width = max(1, render.resolution_x * render.resolution_percentage // 100)
    height = max(1, render.resolution_y * render.resolution_percentage // 100)
    return width, height


def _without_scale(matrix):
    """Camera-to-world (4, 4) with each axis normalised (Blender renders a scaled camera unscaled)."""
    matrix = matrix.copy()
    lengths = np.linalg.norm(matrix[:3, :3], axis=0)
    matrix[:3, :3] /= np.where(lengths > 1e-30, lengths, 1.0)
    return matrix


def export_camera(depsgraph, report=None):
    """The scene camera as a tracer.Camera; ExportError when the scene has none."""
    scene = depsgraph.scene_eval
    camera_object = scene.camera
    if camera_object is None:
        raise ExportError(f"Scene '{scene.name}' has no camera: add one, or set Scene Properties > Camera")
    camera_object = camera_object.evaluated_get(depsgraph)
    data = camera_object.data
    if camera_object.type != "CAMERA":
        raise ExportError(f"Scene camera '{camera_object.name}' is not a camera object")
    projection = tracer.scene.PERSPECTIVE
    if data.type == "ORTHO":
        projection = tracer.scene.ORTHOGRAPHIC
    elif data.type == "PANO" and report is not None:
        report("WARNING", f"Camera '{camera_object.name}': panoramic cameras are not supported; "
                          "rendering it as perspective")
    width, height = render_resolution(scene.render)
    fits = {"AUTO": tracer.scene.FIT_AUTO, "HORIZONTAL": tracer.scene.FIT_HORIZONTAL,
            "VERTICAL": tracer.scene.FIT_VERTICAL}
    matrix = _without_scale(_matrix(camera_object.matrix_world))
    aperture_radius, focus_distance = depth_of_field(data, matrix, depsgraph)
    return tracer.Camera(
        aperture_radius=aperture_radius, focus_distance=focus_distance, matrix=matrix, projection=projection,
        lens=data.lens,
        ortho_scale=data.ortho_scale, sensor_width=data.sensor_width, sensor_height=data.sensor_height,
        sensor_fit=fits.get(data.sensor_fit, tracer.scene.FIT_AUTO), shift_x=data.shift_x, shift_y=data.shift_y,
        clip_start=data.clip_start, clip_end=data.clip_end, width=width, height=height,
        pixel_aspect_x=scene.render.pixel_aspect_x, pixel_aspect_y=scene.render.pixel_aspect_y)


def depth_of_field(data, matrix, depsgraph):
    """(aperture radius in m, focus distance in m) of a camera, as Cycles reads them (FACTS.md).

    Radius (lens / 1000) / (2 f-stop); the focus object, when set, is projected onto the view axis.
    Off (or an f-stop of 0): a pinhole, (0, focus distance).
    """
    dof = data.dof
    distance = float(dof.focus_distance)
    if dof.focus_object is not None:
        target = dof.focus_object.evaluated_get(depsgraph).matrix_world.translation
        distance = float(np.dot(np.array(target) - matrix[:3, 3], -matrix[:3, 2]))
    distance = max(distance, 1e-6)
    if not dof.use_dof or dof.aperture_fstop <= 0:
        return 0.0, distance
    return (data.lens / 1000.0) / (2.0 * dof.aperture_fstop), distance


# -- lights ---------------------------------------------------------------------------------------

def light_strength(light):
    """Cycles' strength S of a light (FACTS.md): colour x power [x temperature colour] x 2**exposure.

    Returns (3,) float64: W for point/spot/area, W/m^2 for the sun.
    """
    strength = np.array(light.color, np.float64) * float(light.energy)
    use_temperature, _kelvin = compat.light_temperature(light)
    if use_temperature:
        strength *= np.array(getattr(light, "temperature_color", (1.0, 1.0, 1.0)), np.float64)
    return strength * 2.0 ** compat.light_exposure(light)


def light_row_from_blender(light, matrix):
    """One tracer light row from a bpy Light and its world matrix (4, 4)."""
    axes = matrix[:3, :3]
    scale = np.linalg.norm(axes, axis=0)
    safe_scale = np.where(scale > 1e-30, scale, 1.0)
    unit = axes / safe_scale
    row = dict(kind=light.type, position=matrix[:3, 3], direction=-unit[:, 2], axis_u=unit[:, 0],
               axis_v=unit[:, 1], strength=light_strength(light))
    radius = float(getattr(light, "shadow_soft_size", 0.0))
    # Blender 4.5+ "normalize" off: the power is not divided by the emitter's area.
    normalize = bool(getattr(light, "normalize", True))
    if light.type in ("POINT", "SPOT"):
        row["radius"] = radius
        if not normalize and radius > 0:
            row["strength"] = row["strength"] * (math.pi * radius * radius)
    if light.type == "SPOT":
        row["spot_size"] = light.spot_size
        row["spot_blend"] = light.spot_blend
        # Cycles divides the local direction by the object's scale: only x/y relative to z matter.
        row["spot_scale"] = (safe_scale[0] / safe_scale[2], safe_scale[1] / safe_scale[2])
    elif light.type == "SUN":
        row["angle"] = float(getattr(light, "angle", 0.0))
    elif light.type == "AREA":
        shape = light.shape
        size_x = float(light.size)
        size_y = float(light.size_y) if shape in ("RECTANGLE", "ELLIPSE") else size_x
        row["shape"] = tracer.scene.ELLIPSE if shape in ("DISK", "ELLIPSE") else tracer.scene.RECTANGLE
        row["size_u"] = size_x * scale[0]
        row["size_v"] = size_y * scale[1]
        if not normalize:
            area = row["size_u"] * row["size_v"] * (math.pi / 4 if row["shape"] == tracer.scene.ELLIPSE else 1.0)
            row["strength"] = row["strength"] * area
    return row


def export_lights(depsgraph, report=None):
    """Every light of the depsgraph (instanced ones too) in Cycles' units."""
    rows = []
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type != "LIGHT" or not instance.show_self:
            continue
        light = obj.data
        if light.type not in tracer.scene.LIGHT_KINDS:
            if report is not None:
                report("WARNING", f"Light '{obj.name}': type {light.type} is not supported; left out")
            continue
        rows.append(light_row_from_blender(light, _matrix(instance.matrix_world)))
    return tracer.Lights.make(rows)


# -- world ---------------------------------------------------------------------------------------

def export_world(depsgraph, report):
    """The world as tracer.World: Background colour x strength, or an equirectangular image.

    No world renders black; a tree we cannot read warns and uses the world's viewport colour.
    """
    world = depsgraph.scene_eval.world
    black = tracer.World(color=(0, 0, 0), strength=1.0)
    if world is None:
        return black
    fallback = tracer.World(color=tuple(world.color), strength=1.0)
    if not compat.uses_nodes(world):
        return fallback
    output = compat.active_output(world.node_tree, "OUTPUT_WORLD")
    if output is None:
        return black
    surface = follow_link(output.inputs["Surface"])
    if surface.output is None:
        return black
    node = surface.output.node
    if node.type != "BACKGROUND":
        report("WARNING", f"World '{world.name}': node '{node.name}' ({node.bl_label}) on Surface is not "
                          "supported (use a Background node); using the world's viewport colour")
        return fallback
    where = f"World '{world.name}', node '{node.name}'"
    strength_source = follow_link(node.inputs["Strength"], surface.stack)
    strength = float(strength_source.socket.default_value)
    if strength_source.output is not None:
        if strength_source.output.node.type == "VALUE":
            strength = float(strength_source.output.default_value)
        else:
            report("WARNING", f"{where}: Strength from '{strength_source.output.node.name}' is not supported; "
                              "using the socket's value")
    color_source = follow_link(node.inputs["Color"], surface.stack)
    default_color = tuple(color_source.socket.default_value)[:3]
    if color_source.output is None:
        return tracer.World(color=default_color, strength=strength)
    color_node = color_source.output.node
    if color_node.type == "RGB":
        return tracer.World(color=tuple(color_source.output.default_value)[:3], strength=strength)
    if color_node.type == "TEX_ENVIRONMENT" and color_source.output.name == "Color":
        return _environment_world(world, color_node, color_source.stack, strength, report)
    report("WARNING", f"{where}: '{color_node.name}' ({color_node.bl_label}) feeding the Background colour is "
                      "not supported; using the socket's colour")
    return tracer.World(color=default_color, strength=strength)


def _environment_world(world, node, stack, strength, report):
    where = f"World '{world.name}', node '{node.name}'"
    if node.projection != "EQUIRECTANGULAR":
        report("WARNING", f"{where}: {node.projection} projection is not supported; treating it as "
                          "equirectangular")
    pixels, srgb = read_image(node.image, report, where)
    if pixels is None:
        return tracer.World(color=MISSING_IMAGE, strength=strength)
    rotation = np.eye(3)
    vector = follow_link(node.inputs["Vector"], stack)
    if vector.output is not None:
        vector_node = vector.output.node
        if vector_node.type == "MAPPING":
            affine = mapping_matrix(vector_node, report, where)
            if affine is not None:
                rotation = affine[:, :3]
            # what feeds the Mapping node is assumed to be the view direction (Generated / nothing)
        elif not (vector_node.type == "TEX_COORD" and vector.output.name == "Generated"):
            report("WARNING", f"{where}: Vector from '{vector_node.name}' is not supported; using the default")
    return tracer.World(color=(0, 0, 0), strength=strength, image=pixels[:, :, :3], rotation=rotation,
                        image_srgb=srgb)
