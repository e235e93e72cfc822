"""Evaluated depsgraph -> tracer.Scene: meshes and their instances, camera, lights and world.

Everything comes from the depsgraph the engine is given (never bpy.context), and mesh data is read
with foreach_get into numpy: there is no Python loop per vertex, triangle or pixel.
"""
import math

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


def export_scene(depsgraph, report):
    """The whole scene seen by the depsgraph as a tracer.Scene (settings left at their defaults).

    report(level, message) receives user-facing problems; ExportError is raised for fatal ones.
    """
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
    Generated coordinates.
    """
    __slots__ = ("positions", "triangles", "corners", "triangle_polygons", "normals", "normals_domain", "uvs",
                 "material_slot", "texspace_location", "texspace_size", "_generated")

    @property
    def triangle_count(self):
        return len(self.triangles)

    def generated(self):
        """Generated coordinates per vertex (V, 3) float32, computed on first use."""
        if self._generated is None:
            self._generated = generated_coordinates(self.positions, self.texspace_location, self.texspace_size)
        return self._generated


def _attribute(mesh, name, domain, data_type, count, width=1):
    """The generic attribute `name` as a numpy array ((count,) or (count, width)), or None when the mesh has
    no such attribute on that domain. Attribute data is one contiguous block that foreach_get copies at
    once; the older RNA collections (vertices, loops, polygons) go element by element, 10-50x slower."""
    attribute = mesh.attributes.get(name)
    if attribute is None or attribute.domain != domain or attribute.data_type != data_type:
        return None
    dtype, field = (np.int32, "value") if data_type == "INT" else (np.float32, "vector")
    values = np.empty(count * width, dtype)
    attribute.data.foreach_get(field, values)
    return values.reshape(-1, width) if width > 1 else values


def _read(collection, field, count, dtype, width=1):
    """collection.foreach_get(field) into a new numpy array ((count,) or (count, width))."""
    values = np.empty(count * width, dtype)
    collection.foreach_get(field, values)
    return values.reshape(-1, width) if width > 1 else values


def read_mesh(mesh, texspace_mesh=None):
    """Read an evaluated bpy Mesh into a MeshData with foreach_get.

    texspace_mesh: the data-block whose texture space defines Generated coordinates (Cycles uses the
    original object's data); defaults to mesh itself.
    """
    data = MeshData()
    vertex_count, corner_count, polygon_count = len(mesh.vertices), len(mesh.loops), len(mesh.polygons)
    data.positions = _attribute(mesh, "position", "POINT", "FLOAT_VECTOR", vertex_count, 3)
    if data.positions is None:
        data.positions = _read(mesh.vertices, "co", vertex_count, np.float32, 3)
    corner_vertices = _attribute(mesh, ".corner_vert", "CORNER", "INT", corner_count)
    if corner_vertices is None:
        corner_vertices = _read(mesh.loops, "vertex_index", corner_count, np.int32)

    # Polygons are consecutive runs of corners of at least 3; 3 corners each means every polygon is
    # its own triangle (Blender's loop triangle t is corners 3t..3t+2): no loop_triangles to compute or read.
    if corner_count == 3 * polygon_count:
        data.corners = data.triangle_polygons = None
        data.triangles = corner_vertices.reshape(-1, 3)
    else:
        triangle_count = len(mesh.loop_triangles)
        data.corners = _read(mesh.loop_triangles, "loops", triangle_count, np.int32, 3)
        data.triangle_polygons = _read(mesh.loop_triangle_polygons, "value", triangle_count, np.int32)
        data.triangles = np.take(corner_vertices, data.corners)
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
    if uv_layer is not None and corner_count:
        data.uvs = _attribute(mesh, uv_layer.name, "CORNER", "FLOAT2", corner_count, 2)
        if data.uvs is None:
            data.uvs = _read(uv_layer.data, "uv", corner_count, np.float32, 2)

    data.texspace_location, data.texspace_size = texture_space(texspace_mesh or mesh)
    data._generated = None
    return data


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

    def get(self, key, read):
        entry = self._entries.get(key)
        if entry is None:
            entry = self._entries[key] = read()
            self.reads += 1
        return entry


# Rows per block where a step needs a temporary: bounds it to a few MB however large the mesh.
BLOCK = 1 << 18


class _Batch:
    """Meshes placed in the world, merged into one tracer.Mesh.

    add() only records each placement; mesh() allocates the merged arrays once and writes every
    placement straight into its rows, so no per-instance copy waits to be concatenated.
    """

    def __init__(self):
        self.placements = []
        self.vertex_count = self.triangle_count = 0
        self.any_uvs = False

    def add(self, data, matrix, slot_rows):
        """Place data transformed by matrix (4, 4); slot_rows (S,) int32 maps slots to material rows."""
        if data.triangle_count == 0:
            return
        determinant = np.linalg.det(matrix[:3, :3])
        if not np.isfinite(determinant) or abs(determinant) < 1e-30:
            return  # zero scale: the instance has no area and nothing to render
        self.placements.append((data, matrix, determinant, slot_rows))
        self.vertex_count += len(data.positions)
        self.triangle_count += data.triangle_count
        self.any_uvs |= data.uvs is not None

    def mesh(self, generated=True):
        """The merged tracer.Mesh; generated=False leaves out Generated coordinates (36 bytes a triangle)
        when no texture reads them."""
        if not self.placements:
            return tracer.Mesh.empty()
        count = self.triangle_count
        vertices = np.empty((self.vertex_count, 3), np.float32)
        triangles = np.empty((count, 3), np.int32)
        normals = np.empty((count, 3, 3), np.float32)
        material_index = np.empty(count, np.int32)
        # np.zeros maps untouched pages lazily: rows of meshes without UVs stay zero without costing memory.
        uvs = np.zeros((count, 3, 2), np.float32) if self.any_uvs else None
        coordinates = np.empty((count, 3, 3), np.float32) if generated else None
        first_vertex = first_triangle = 0
        for data, matrix, determinant, slot_rows in self.placements:
            rows = slice(first_triangle, first_triangle + data.triangle_count)
            _place(data, matrix, determinant, slot_rows, first_vertex, vertices[first_vertex:][:len(data.positions)],
                   triangles[rows], normals[rows], material_index[rows], None if uvs is None else uvs[rows],
                   None if coordinates is None else coordinates[rows])
            first_vertex += len(data.positions)
            first_triangle += data.triangle_count
        return tracer.Mesh(vertices=vertices, triangles=triangles, normals=normals, material_index=material_index,
                           uvs=uvs, generated=coordinates)


def _place(data, matrix, determinant, slot_rows, first_vertex, vertices, triangles, normals, material_index, uvs,
           generated):
    """Write one placement of data into the merged arrays' rows (vertices (V, 3), the others (T, ...))."""
    # float32 throughout (Embree traces in float32 anyway); the identity needs no arithmetic at all.
    normal_values = data.normals
    if np.array_equal(matrix, np.eye(4)):
        vertices[:] = data.positions
    else:
        linear, translation = matrix[:3, :3], matrix[:3, 3]
        np.matmul(data.positions, linear.T.astype(np.float32), out=vertices)
        vertices += translation.astype(np.float32)
        # Normals transform by the inverse transpose: n' = n @ inverse(linear), then renormalise. They are
        # transformed where Blender stores them (per vertex, say), before being spread over the corners.
        normal_values = data.normals @ np.linalg.inv(linear).astype(np.float32)
        length = np.sqrt(np.einsum("nd,nd->n", normal_values, normal_values))
        normal_values /= np.maximum(length, np.float32(1e-30))[:, None]
    np.add(data.triangles, first_vertex, out=triangles)
    _per_corner(data, normal_values, data.normals_domain, normals)
    if uvs is not None and data.uvs is not None:
        _per_corner(data, data.uvs, "CORNER", uvs)
    if generated is not None:
        _per_corner(data, data.generated(), "POINT", generated)
    if data.material_slot is None:
        material_index[:] = slot_rows[0]
    else:
        np.take(slot_rows, data.material_slot, out=material_index, mode="clip")   # clip: unknown slots -> last
    if determinant < 0:
        # A mirroring transform turns faces inside out; swap two corners so winding still agrees
        # with the shading normals (inside/outside of glass comes from the winding).
        for array in (triangles, normals, uvs if data.uvs is not None else None, generated):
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


def export_meshes(depsgraph, table, report, cache=None):
    """All visible geometry of the depsgraph merged into one world-space tracer.Mesh.

    table: a materials.MaterialTable that hands out material rows. cache: a MeshCache to reuse
    (its `reads` tells how many meshes were actually read).
    """
    cache = MeshCache() if cache is None else cache
    batch = _Batch()
    mesh_like = {}          # original object pointer -> (evaluated object, matrix) for the to_mesh fallback
    has_mesh_instance = set()
    for instance in depsgraph.object_instances:
        obj = instance.object
        if not instance.show_self:
            continue  # e.g. a particle emitter with "Show Emitter" off
        if instance.is_instance and instance.parent is not None and instance.parent.original == obj.original:
            has_mesh_instance.add(obj.original.as_pointer())
        data = obj.data
        if obj.type == "MESH" and isinstance(data, bpy.types.Mesh):
            if data.is_editmode:
                _add_to_mesh(obj, instance.matrix_world, depsgraph, batch, cache, table, report,
                             key=("edit", obj.original.as_pointer()))
                continue
            key = ("mesh", data.as_pointer())
            try:
                mesh_data = cache.get(key, lambda: read_mesh(data, _texspace_owner(obj, data)))
            except Exception as error:  # degenerate data in one object must not stop the render
                report("WARNING", f"Object '{obj.name}': cannot read its mesh ({error}); left out")
                continue
            batch.add(mesh_data, _matrix(instance.matrix_world), _slot_rows(obj, data, table))
        elif obj.type in MESH_LIKE and not instance.is_instance:
            mesh_like[obj.original.as_pointer()] = (obj, instance.matrix_world.copy())
    for pointer, (obj, matrix) in mesh_like.items():
        if pointer not in has_mesh_instance:
            _add_to_mesh(obj, matrix, depsgraph, batch, cache, table, report, key=("to_mesh", pointer))
    uses_generated = any(entry.get("coordinates") == tracer.scene.COORDS_GENERATED
                         for entry in table.texture_table.entries)
    return batch.mesh(generated=uses_generated)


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
    pixels = read_image(node.image, report, where)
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
    return tracer.World(color=(0, 0, 0), strength=strength, image=pixels[:, :, :3], rotation=rotation)
