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
                        textures=table.textures(), programs=table.programs())


# -- meshes ---------------------------------------------------------------------------------------

class MeshData:
    """One evaluated mesh read into numpy, in the object's local space, kept compact: values stay on the
    domain Blender stores them on (vertex, polygon or corner) and are expanded per triangle corner only
    when the mesh is placed, so a mesh used by many instances costs its own size once.

    positions (V, 3) float32; triangles (T, 3) int32 vertex indices; corners (T, 3) int32 the corners
    (loops) of each triangle, or None when triangle t is corners 3t, 3t+1, 3t+2 (a mesh of triangles
    only); triangle_polygons (T,) int32, or None when triangle t is polygon t; normals (N, 3) float32 on
    normals_domain (POINT / FACE / CORNER, as Mesh.normals_domain); attributes {key: (values, domain)}: what
    material programs read of it (key ("uv", name) (C, 2), ("attribute", name) (N, 4) on its domain,
    ("tangent", name) (C, 4) local tangent and bitangent sign, or (T, 3, 4) on domain TRIANGLE_CORNER);
    material_slot (T,) int32 or None (all slot 0); texspace_location, texspace_size (3,) float32 for
    Generated coordinates. in_rows: positions and triangles are the merged mesh's own rows (read there
    for the one instance of the mesh). notes: what the user should hear about (a fallback taken).
    """
    __slots__ = ("positions", "triangles", "corners", "triangle_polygons", "normals", "normals_domain", "attributes",
                 "material_slot", "texspace_location", "texspace_size", "_generated", "in_rows", "notes", "has_uvs")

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


def read_mesh(mesh, texspace_mesh=None, rows=None, wanted=()):
    """Read an evaluated bpy Mesh into a MeshData with foreach_get.

    texspace_mesh: the data-block whose texture space defines Generated coordinates (Cycles uses the
    original object's data); defaults to mesh itself. rows: a _Rows of the merged mesh sized by
    mesh_size(): positions and triangles (local indices) are read straight into them, and the MeshData
    refers to them. wanted: the attribute keys material programs read (MaterialTable.reads).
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

    data.attributes, data.notes = {}, []
    data.has_uvs = corner_count > 0 and any(layer.active_render for layer in mesh.uv_layers)
    for key in sorted(wanted, key=str):
        value = _read_attribute(mesh, data, key, corner_count) if corner_count else None
        if value is not None:
            data.attributes[key] = value

    data.texspace_location, data.texspace_size = texture_space(texspace_mesh or mesh)
    data._generated = None
    data.in_rows = rows is not None
    return data


def _uv_layer(mesh, name):
    """The UV map called name ("" = the active render one), or None."""
    if name:
        return mesh.uv_layers.get(name)
    return next((layer for layer in mesh.uv_layers if layer.active_render), None)


def _read_attribute(mesh, data, key, corner_count):
    """(values, domain) of one attribute key of read_mesh's, or None when the mesh has no such data (the
    merged rows then stay zero, as Cycles reads a missing attribute)."""
    kind = key[0]
    if kind in ("generated", "object"):
        return None         # from positions and the placement, not read here
    if kind == "uv":
        layer = _uv_layer(mesh, key[1])
        if layer is None:
            return None
        uvs = _attribute(mesh, layer.name, "CORNER", "FLOAT2", corner_count, 2)
        return (_read(layer.data, "uv", corner_count, np.float32, 2) if uvs is None else uvs), "CORNER"
    if kind == "tangent":
        layer = _uv_layer(mesh, key[1])
        if layer is None:
            data.notes.append(f"Mesh '{mesh.name}': no UV map {key[1] or '(active)'} for a normal map's tangents; "
                              "the normal map is flat there")
            return None
        return _tangents(mesh, data, layer, corner_count)
    return _named_attribute(mesh, key[1], data, corner_count)


def _tangents(mesh, data, layer, corner_count):
    """MikkTSpace tangents and bitangent signs of a UV map (Blender's calc_tangents, what Cycles computes):
    (C, 4) on CORNER; meshes with n-gons, which calc_tangents refuses, get one tangent per triangle from its
    UV gradient (TRIANGLE_CORNER (T, 3, 4))."""
    try:
        mesh.calc_tangents(uvmap=layer.name)
    except RuntimeError:
        data.notes.append(f"Mesh '{mesh.name}': has n-gons, so a normal map's tangents are per triangle "
                          "(triangulate it for Blender's)")
        return _triangle_tangents(data, _read(layer.data, "uv", corner_count, np.float32, 2)), "TRIANGLE_CORNER"
    try:
        values = np.empty((corner_count, 4), np.float32)
        values[:, :3] = _read(mesh.loops, "tangent", corner_count, np.float32, 3)
        values[:, 3] = _read(mesh.loops, "bitangent_sign", corner_count, np.float32)
    finally:
        mesh.free_tangents()
    return values, "CORNER"


def _triangle_tangents(data, uvs):
    """(T, 3, 4) tangent (dP/du) and bitangent sign per triangle, the same at its three corners."""
    corners = data.corners if data.corners is not None else np.arange(3 * len(data.triangles)).reshape(-1, 3)
    p = data.positions[data.triangles].astype(np.float64)
    t = uvs[corners].astype(np.float64)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    safe = np.where(np.abs(det) > 1e-20, det, 1.0)
    tangent = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / safe[:, None]
    bitangent = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) / safe[:, None]
    normal = np.cross(e1, e2)
    length = np.linalg.norm(tangent, axis=1, keepdims=True)
    out = np.zeros((len(p), 3, 4), np.float32)
    out[:, :, :3] = (tangent / np.maximum(length, 1e-30))[:, None]
    out[:, :, 3] = np.where(np.einsum("td,td->t", np.cross(normal, tangent), bitangent) < 0, -1.0, 1.0)[:, None]
    return out


def _named_attribute(mesh, name, data, corner_count):
    """A colour attribute (linear RGBA) or another attribute by name as (N, 4) (x, y, z, 1) on its domain
    (POINT / FACE / CORNER); "" = the default colour attribute (what an unnamed Color Attribute reads)."""
    if not name:
        colors = getattr(mesh, "color_attributes", None)
        name = getattr(colors, "default_color_name", "") if colors is not None else ""
        if not name:
            return None
    attribute = mesh.attributes.get(name)
    if attribute is None or attribute.domain not in ("POINT", "FACE", "CORNER"):
        layer = mesh.uv_layers.get(name) if attribute is None else None
        if layer is None:
            return None
        uvs = _read(layer.data, "uv", corner_count, np.float32, 2)
        return np.concatenate([uvs, np.zeros((len(uvs), 1), np.float32), np.ones((len(uvs), 1), np.float32)],
                              axis=1), "CORNER"
    count = len(attribute.data)
    kind = attribute.data_type
    values = np.ones((count, 4), np.float32)
    if kind in ("FLOAT_COLOR", "BYTE_COLOR"):
        attribute.data.foreach_get("color", values.reshape(-1))
    elif kind == "FLOAT_VECTOR":
        values[:, :3] = _read(attribute.data, "vector", count, np.float32, 3)
    elif kind == "FLOAT2":
        values[:, :2], values[:, 2] = _read(attribute.data, "vector", count, np.float32, 2), 0.0
    elif kind in ("FLOAT", "INT", "BOOLEAN", "INT8"):
        values[:, :3] = _read(attribute.data, "value", count, np.float32)[:, None]
    else:
        return None
    return values, attribute.domain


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
    """One placement's rows of the merged arrays: vertices (V, 3), the others (T, ...); generated and
    object_index may be None; attributes {key: rows (T, 3, k)} of the attributes material programs read."""
    __slots__ = ("vertices", "triangles", "normals", "material_index", "generated", "attributes", "object_index")

    def __init__(self, **arrays):
        for name in self.__slots__:
            setattr(self, name, arrays.get(name))
        if self.attributes is None:
            self.attributes = {}


class _Placement:
    """One instance of a mesh in the world and where it goes in the merged arrays."""
    __slots__ = ("data", "vertex_count", "triangle_count", "has_uvs", "matrix", "determinant", "slot_rows",
                 "first_vertex", "first_triangle", "failed", "wants", "index")

    def __init__(self, data, size, matrix, determinant, slot_rows):
        self.data, self.matrix, self.determinant, self.slot_rows = data, matrix, determinant, slot_rows
        self.vertex_count, self.triangle_count, self.has_uvs = size
        self.failed = False
        self.wants = set()      # the attribute keys its materials' programs read
        self.index = 0          # its row of Mesh.object_matrix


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
        self.keys = {}
        self.notes = []         # (mesh name, what a reader of the render log should know)

    def add(self, data, matrix, slot_rows):
        """Place a read MeshData transformed by matrix (4, 4); slot_rows (S,) int32 maps slots to material rows."""
        return self._record(data, (len(data.positions), data.triangle_count, data.has_uvs), matrix, slot_rows)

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

    def allocate(self, table):
        """Make the merged arrays, with the attributes the materials' programs read (MaterialTable: UV maps,
        tangents, named attributes, Generated and Object coordinates; 24, 48, 48, 36 and 4 bytes a triangle
        each) and only for them: rows of placements whose materials read none of an attribute stay zero,
        never written (np.zeros pages cost no memory until touched)."""
        for index, placement in enumerate(self.placements):
            placement.wants = set().union(*(table.reads(row) for row in placement.slot_rows))
            placement.index = index
        wanted = set().union(*(placement.wants for placement in self.placements)) if self.placements else set()
        count = self.triangle_count
        self.keys = {("uv", name): index for index, name in enumerate(table.uv_names)}
        self.keys.update({("tangent", name): index for index, name in enumerate(table.tangent_names)})
        self.keys.update({("attribute", name): index for index, name in enumerate(table.attribute_names)})
        self.arrays = _Rows(
            vertices=np.empty((self.vertex_count, 3), np.float32), triangles=np.empty((count, 3), np.int32),
            normals=np.empty((count, 3, 3), np.float32), material_index=np.empty(count, np.int32),
            generated=np.zeros((count, 3, 3), np.float32) if ("generated",) in wanted else None,
            object_index=np.zeros(count, np.int32) if ("object",) in wanted else None)
        self.uvs = np.zeros((len(table.uv_names), count, 3, 2), np.float32)
        self.tangents = np.zeros((len(table.tangent_names), count, 3, 4), np.float32)
        self.colors = np.zeros((len(table.attribute_names), count, 3, 4), np.float32)
        self.tangent_uv = np.array([table.uv_names.index(name) for name in table.tangent_names], np.int32)
        self.uv_names, self.attribute_names = list(table.uv_names), list(table.attribute_names)
        first_vertex = first_triangle = 0
        for placement in self.placements:
            placement.first_vertex, placement.first_triangle = first_vertex, first_triangle
            first_vertex += placement.vertex_count
            first_triangle += placement.triangle_count

    def wanted(self):
        """Every attribute key some placement reads (what a mesh read once for several placements reads)."""
        return set(self.keys) | {("generated",), ("object",)}

    def _rows(self, placement):
        vertices = slice(placement.first_vertex, placement.first_vertex + placement.vertex_count)
        triangles = slice(placement.first_triangle, placement.first_triangle + placement.triangle_count)
        arrays = self.arrays
        stores = {"uv": self.uvs, "tangent": self.tangents, "attribute": self.colors}
        attributes = {key: stores[key[0]][index, triangles] for key, index in self.keys.items()
                      if key in placement.wants}
        return _Rows(vertices=arrays.vertices[vertices], triangles=arrays.triangles[triangles],
                     normals=arrays.normals[triangles], material_index=arrays.material_index[triangles],
                     generated=None if arrays.generated is None or ("generated",) not in placement.wants
                     else arrays.generated[triangles],
                     object_index=None if arrays.object_index is None or ("object",) not in placement.wants
                     else arrays.object_index[triangles], attributes=attributes)

    def read_into(self, key, mesh, texspace_mesh):
        """Read the mesh of a waiting placement straight into its rows and place it there."""
        placement = self.waiting.pop(key)
        try:
            if mesh_size(mesh) != (placement.vertex_count, placement.triangle_count, placement.has_uvs):
                raise RuntimeError(f"mesh {mesh.name!r} changed size between the two walks of the depsgraph")
            rows = self._rows(placement)
            data = read_mesh(mesh, texspace_mesh, rows, placement.wants)
            self.notes.extend(data.notes)
            _place(data, placement, rows)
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
                self.notes.extend(placement.data.notes)
                _place(placement.data, placement, self._rows(placement))
        failed = [placement for placement in self.placements if placement.failed]
        if failed:
            self._remove(failed)
        arrays = self.arrays
        matrices = np.array([placement.matrix[:3] for placement in self.placements], np.float32).reshape(-1, 3, 4)
        object_index = np.zeros(0, np.int32) if arrays.object_index is None else arrays.object_index
        return tracer.Mesh(vertices=arrays.vertices, triangles=arrays.triangles, normals=arrays.normals,
                           material_index=arrays.material_index, generated=arrays.generated, uvs=self.uvs,
                           uv_names=self.uv_names, tangents=self.tangents, tangent_uv=self.tangent_uv,
                           colors=self.colors, color_names=self.attribute_names, object_index=object_index,
                           object_matrix=matrices if len(object_index) else np.zeros((0, 3, 4), np.float32))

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
        for name in ("normals", "material_index", "generated", "object_index"):
            if getattr(arrays, name) is not None:
                setattr(arrays, name, getattr(arrays, name)[keep_triangle])
        self.uvs, self.tangents, self.colors = (values[:, keep_triangle] for values in (self.uvs, self.tangents,
                                                                                        self.colors))
        self.placements = [placement for placement in self.placements if not placement.failed]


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
    for key, out in rows.attributes.items():
        if key in data.attributes:
            values, domain = data.attributes[key]
            _per_corner(data, values, domain, out)
            if key[0] == "tangent":
                _transform_tangents(out, matrix, placement.determinant)
    if rows.object_index is not None:
        rows.object_index[:] = placement.index
    if data.material_slot is None:
        rows.material_index[:] = placement.slot_rows[0]
    else:   # clip: unknown slots -> the last one
        np.take(placement.slot_rows, data.material_slot, out=rows.material_index, mode="clip")
    # Last of the gathers by vertex: data.triangles may be these very rows (read in place).
    np.add(data.triangles, placement.first_vertex, out=rows.triangles)
    if placement.determinant < 0:
        # A mirroring transform turns faces inside out; swap two corners so winding still agrees
        # with the shading normals (inside/outside of glass comes from the winding).
        for array in (rows.triangles, rows.normals, rows.generated, *rows.attributes.values()):
            if array is not None:
                _swap_last_two_corners(array)


def _transform_tangents(tangents, matrix, determinant):
    """World-space tangents (T, 3, 4) in place: directions by the placement's 3x3, renormalised; a mirror
    flips the bitangent sign (B = sign x cross(N, T) with both turned)."""
    if not np.array_equal(matrix, np.eye(4)):
        linear = matrix[:3, :3].T.astype(np.float32)
        for start in range(0, len(tangents), BLOCK):
            block = tangents[start:start + BLOCK]
            direction = block[:, :, :3] @ linear
            direction /= np.maximum(np.linalg.norm(direction, axis=2, keepdims=True), np.float32(1e-30))
            block[:, :, :3] = direction
    if determinant < 0:
        tangents[:, :, 3] *= -1


def _per_corner(data, values, domain, out):
    """out (T, 3, k) = values (rows of domain POINT, FACE, CORNER or TRIANGLE_CORNER, k wide) at each
    triangle corner."""
    if domain == "TRIANGLE_CORNER":
        out[:] = values
    elif domain == "POINT":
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
    (its `reads` tells how many meshes were actually read). The attributes material programs read (UV
    maps, tangents, colour attributes, Generated and Object coordinates) are exported only for the
    meshes whose materials read them; coordinates={"uvs": True, "generated": True} exports the active
    UV map and Generated coordinates regardless.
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
                slot_rows = _slot_rows(obj, data, table)
                batch.add_mesh(("mesh", data.as_pointer()), data,
                               lambda: read_mesh(data, _texspace_owner(obj, data), wanted=_wanted(table)),
                               _matrix(instance.matrix_world), slot_rows)
            except Exception as error:  # degenerate data in one object must not stop the render
                report("WARNING", f"Object '{obj.name}': cannot read its mesh ({error}); left out")
        elif obj.type in MESH_LIKE and not instance.is_instance:
            mesh_like[obj.original.as_pointer()] = (obj, instance.matrix_world.copy())
    for pointer, (obj, matrix) in mesh_like.items():
        if pointer not in has_mesh_instance:
            _add_to_mesh(obj, matrix, depsgraph, batch, cache, table, report, key=("to_mesh", pointer))
    # the attributes the materials' programs read (a loop over materials, not geometry); forced ones for all
    forced = coordinates or {}
    if forced.get("uvs"):
        table.require(("uv", ""))
    if forced.get("generated"):
        table.require(("generated",))
    batch.allocate(table)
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
    mesh = batch.mesh()
    for note in dict.fromkeys(batch.notes):
        report("WARNING", note)
    return mesh


def _wanted(table):
    """Every attribute key the materials compiled so far read: what a mesh read once for several
    placements reads (each placement then writes what its own materials read)."""
    return ({("uv", name) for name in table.uv_names} | {("tangent", name) for name in table.tangent_names}
            | {("attribute", name) for name in table.attribute_names})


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
            slot_rows = _slot_rows(obj, mesh, table)
            return read_mesh(mesh, _texspace_owner(obj, mesh), wanted=_wanted(table)), slot_rows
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


def light_row_from_blender(light, matrix, obj=None):
    """One tracer light row from a bpy Light and its world matrix (4, 4); obj, its object (its ray visibility)."""
    axes = matrix[:3, :3]
    scale = np.linalg.norm(axes, axis=0)
    safe_scale = np.where(scale > 1e-30, scale, 1.0)
    unit = axes / safe_scale
    row = dict(kind=light.type, position=matrix[:3, 3], direction=-unit[:, 2], axis_u=unit[:, 0],
               axis_v=unit[:, 1], strength=light_strength(light))
    if obj is not None:
        # Object > Visibility > Ray Visibility: which rays see a light with a size (Cycles' defaults: not the
        # camera, glossy and transmission rays)
        row["visibility"] = ((tracer.scene.VISIBLE_CAMERA if obj.visible_camera else 0)
                             | (tracer.scene.VISIBLE_GLOSSY if obj.visible_glossy else 0)
                             | (tracer.scene.VISIBLE_TRANSMISSION if obj.visible_transmission else 0))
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
        rows.append(light_row_from_blender(light, _matrix(instance.matrix_world), obj))
    return tracer.Lights.make(rows)


# -- world ---------------------------------------------------------------------------------------

def export_world(depsgraph, report):
    """The world as tracer.World: Background colour x strength, or an equirectangular image, seen by the rays
    its Ray Visibility names (world_visibility).

    No world renders black; a tree we cannot read warns and uses the world's viewport colour.
    """
    world = depsgraph.scene_eval.world
    if world is None:
        return tracer.World(color=(0, 0, 0), strength=1.0)
    shaded = _world_shading(world, report)
    shaded.visibility = world_visibility(world)
    return shaded


def world_visibility(world):
    """tracer VISIBLE_* bits from Cycles' World > Ray Visibility (Camera, Diffuse, Glossy, Transmission): all
    without the Cycles add-on."""
    scene = tracer.scene
    flags = _cycles_settings(world, "cycles_visibility")
    if flags is None:
        return scene.VISIBLE_ALL
    return ((scene.VISIBLE_CAMERA if getattr(flags, "camera", True) else 0)
            | (scene.VISIBLE_DIFFUSE if getattr(flags, "diffuse", True) else 0)
            | (scene.VISIBLE_GLOSSY if getattr(flags, "glossy", True) else 0)
            | (scene.VISIBLE_TRANSMISSION if getattr(flags, "transmission", True) else 0))


def _world_shading(world, report):
    """export_world's world without its visibility."""
    black = tracer.World(color=(0, 0, 0), strength=1.0)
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
                        image_srgb=srgb, map_resolution=world_map_resolution(world))


def _cycles_settings(world, name):
    """The Cycles add-on's property group `name` of the world, or None without the add-on: the original
    world's, as add-on properties need not reach the evaluated copy before the depsgraph updates it."""
    return getattr(getattr(world, "original", None) or world, name, None)


def world_map_resolution(world):
    """The width of the image's importance map as Cycles' World > Settings give it: Manual, its Map
    Resolution; Automatic (the default) and None, 0 (a cell per texel, as Cycles' Automatic sizes its map by
    the image; an image world is always importance-sampled here). 0 as well without the Cycles add-on."""
    settings = _cycles_settings(world, "cycles")
    if settings is None or getattr(settings, "sampling_method", "AUTOMATIC") != "MANUAL":
        return 0
    return max(int(getattr(settings, "sample_map_resolution", 0)), 0)
