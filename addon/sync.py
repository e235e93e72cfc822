"""The exported scene kept between depsgraph updates: the viewport and Persistent Data.

export.export_scene reads everything each time. SceneSync reads it once, keeps each object's mesh in its
local space (export.MeshData), and from then on reads only what `depsgraph.updates` says changed:

- a transform re-places the object's rows (tracer.session.Session.move), no mesh is read;
- a geometry edit re-reads that object's mesh only and merges the kept meshes anew;
- a material edit rebuilds the material table (same rows for the same materials), a light or world edit
  those alone, a camera edit the camera;
- objects added, removed, hidden or shown merge anew, reading only the new ones.

It runs on Blender's main thread (it reads bpy); what it finds is a list of changes, plain tracer data, that
the thread owning the Session applies (apply_changes): the viewport's worker, or the render itself.
"""
import time

import bpy
import numpy as np

from .. import tracer
from ..tracer.session import ObjectRows
from . import export
from .materials import MaterialTable


class Change:
    """One change for a Session: kind is mesh, move, materials, lights, world or camera."""
    __slots__ = ("kind", "args")

    def __init__(self, kind, *args):
        self.kind, self.args = kind, args

    def __repr__(self):
        return f"Change({self.kind})"


def apply_changes(session, changes):
    """Apply Changes to a tracer Session in order (on the thread that owns it). A move the session cannot
    make (a mirroring one) is left to the full mesh change that comes with it."""
    for change in changes:
        if change.kind == "mesh":
            session.set_mesh(*change.args)
        elif change.kind == "move":
            session.move(*change.args)
        elif change.kind == "materials":
            session.set_materials(*change.args)
        elif change.kind == "lights":
            session.set_lights(*change.args)
        elif change.kind == "world":
            session.set_world(*change.args)
        elif change.kind == "camera":
            session.set_camera(*change.args)


class _Placed:
    """One object instance as kept: its key, mesh (cache key), world matrix and material slots."""
    __slots__ = ("key", "mesh_key", "matrix", "materials", "name")

    def __init__(self, key, mesh_key, matrix, materials, name):
        self.key, self.mesh_key, self.matrix, self.materials, self.name = key, mesh_key, matrix, materials, name


def _instance_key(instance):
    """A key for an object instance that stays the same across depsgraph evaluations."""
    obj = instance.object
    if not instance.is_instance:
        return ("object", obj.original.name_full)
    parent = instance.parent
    return ("instance", parent.original.name_full if parent is not None else "", obj.original.name_full,
            tuple(instance.persistent_id))


def _mesh_key(instance):
    """(kind, owning object, mesh): a plain object has its own mesh (its modifiers make it); instances of one
    object share its mesh, and the meshes geometry nodes instance (whose object is the modifier's owner) are
    told apart by their data."""
    obj = instance.object
    if not instance.is_instance:
        return ("mesh", obj.original.name_full, None)
    return ("instance", obj.original.name_full, obj.data.name_full)


class SceneSync:
    """The kept export of one depsgraph's scene. counts: what was read, for tests and benchmarks."""

    def __init__(self, report):
        self.report = report
        self.meshes = {}            # mesh key -> (export.MeshData, [material original or None])
        self.placed = []            # [_Placed] in merge order
        self.material_order = []    # material originals in row order of the last table
        self.table = None
        self.wanted = None          # what the materials read at the last merge (_reads)
        self.counts = dict(mesh_reads=0, merges=0, material_tables=0, light_exports=0, world_exports=0,
                           camera_exports=0, moves=0, full_exports=0)
        self.timings = {}

    # -- the first export -------------------------------------------------------------------------
    def full(self, depsgraph, with_camera=True):
        """Everything, read anew: returns (tracer.Scene, {key: ObjectRows})."""
        started = time.perf_counter()
        self.counts["full_exports"] += 1
        self.meshes.clear()
        self.table, self.material_order = MaterialTable(self.report), []
        self.placed = self._walk(depsgraph, read=True)
        mesh, objects = self._merge(fresh_table=False)
        camera = export.export_camera(depsgraph, self.report) if with_camera else tracer.Camera()
        scene = tracer.Scene(mesh=mesh, materials=self.table.materials(), camera=camera,
                             lights=export.export_lights(depsgraph, self.report),
                             world=export.export_world(depsgraph, self.report), textures=self.table.textures(),
                             programs=self.table.programs())
        self.timings["full_seconds"] = time.perf_counter() - started
        return scene, objects

    def _walk(self, depsgraph, read):
        """The visible mesh instances of depsgraph as _Placed, reading meshes not kept yet (read=True) into
        self.meshes. Material rows are handed out in first-use order, as export does."""
        placed = []
        for instance in depsgraph.object_instances:
            obj = instance.object
            # curves, text and metaballs arrive as MESH instances of their object (Blender 3.0+)
            if not instance.show_self or obj.type != "MESH" or not isinstance(obj.data, bpy.types.Mesh):
                continue
            mesh_key = _mesh_key(instance)
            if mesh_key not in self.meshes:
                if not read:
                    return None     # a mesh we do not have: the caller reads anew
                entry = self._read(obj, depsgraph)
                if entry is None:
                    continue
                self.meshes[mesh_key] = entry
            data, materials, _ = self.meshes[mesh_key]
            placed.append(_Placed(_instance_key(instance), mesh_key,
                                  np.array(instance.matrix_world, np.float64).reshape(4, 4), materials, obj.name))
        return placed

    def _read(self, obj, depsgraph):
        """(MeshData in local space, material originals of its slots, the attributes read), or None when it
        has no mesh. Its materials are compiled first: the mesh reads what they read (UV maps, tangents,
        attributes), as export does. Edit-mode meshes go through to_mesh(), as in export."""
        self.counts["mesh_reads"] += 1
        data = obj.data
        through_to_mesh = data.is_editmode
        try:
            mesh = obj.to_mesh(preserve_all_data_layers=True, depsgraph=depsgraph) if through_to_mesh else data
            try:
                if mesh is None:
                    return None
                materials = [slot.material for slot in obj.material_slots] or list(mesh.materials) or [None]
                materials = [None if material is None else material.original for material in materials]
                self._material_rows(materials)
                wanted = export._wanted(self.table)
                mesh_data = export.read_mesh(mesh, export._texspace_owner(obj, mesh), wanted=wanted)
            finally:
                if through_to_mesh:
                    obj.to_mesh_clear()
        except Exception as error:  # degenerate data in one object must not stop the render
            self.report("WARNING", f"Object '{obj.name}': cannot read its mesh ({error}); left out")
            return None
        return mesh_data, materials, frozenset(wanted)

    def _material_rows(self, materials):
        """Rows of the current table for a slot list, recording materials met for the first time in order."""
        rows = []
        for material in materials:
            known = len(self.table.rows)
            rows.append(self.table.row_index(material))
            if len(self.table.rows) > known:
                self.material_order.append(material)
        return np.array(rows, np.int32)

    def _merge(self, fresh_table=True):
        """Merge the kept meshes as placed into one tracer.Mesh, with a fresh material table (or the one the
        walk just filled): (mesh, {key: ObjectRows})."""
        started = time.perf_counter()
        self.counts["merges"] += 1
        if fresh_table:
            self.counts["material_tables"] += 1
            self.table, self.material_order = MaterialTable(self.report), []
        batch = export._Batch(export.MeshCache())
        records = []
        for placed in self.placed:
            data = self.meshes[placed.mesh_key][0]
            records.append((placed, batch.add(data, placed.matrix, self._material_rows(placed.materials))))
        self.wanted = self._reads()
        batch.allocate(self.table)
        mesh = batch.mesh()
        for note in dict.fromkeys(batch.notes):
            self.report("WARNING", note)
        objects = {}
        for placed, placement in records:
            if placement is not None and not placement.failed:
                objects[placed.key] = ObjectRows(
                    placement.first_vertex, placement.vertex_count, placement.first_triangle,
                    placement.triangle_count, placed.matrix.copy(),
                    placement.index if len(mesh.object_matrix) else -1)
        self.timings["merge_seconds"] = time.perf_counter() - started
        return mesh, objects

    def _reads(self):
        """What the current table's programs read, per row and by name: the merged mesh's layout."""
        table = self.table
        return (tuple(frozenset(table.reads(row)) for row in range(len(table.rows))), tuple(table.uv_names),
                tuple(table.tangent_names), tuple(table.attribute_names))

    def _materials_change(self):
        return Change("materials", self.table.materials(), self.table.textures(), self.table.programs())

    # -- updates ----------------------------------------------------------------------------------
    def update(self, depsgraph, with_camera=True):
        """The Changes since the last export or update, from depsgraph.updates; None when everything has to
        be read anew (call full())."""
        if self.table is None:
            return None
        started = time.perf_counter()
        geometry, moved = set(), set()
        materials = lights = world = camera = structure = False
        updates = list(depsgraph.updates)
        # A material edit flags the objects using it as geometry too (their Mesh only as shading): such an
        # object counts as reshaped only when its mesh itself was, or when no material changed.
        reshaped = {update.id.original.name_full for update in updates
                    if isinstance(update.id, bpy.types.Mesh) and update.is_updated_geometry}
        material_edit = any(isinstance(update.id, bpy.types.Material) for update in updates)
        for update in updates:
            block = update.id
            if isinstance(block, bpy.types.Object):
                name = block.original.name_full
                touched = update.is_updated_transform or update.is_updated_geometry
                if block.type == "LIGHT":
                    lights = lights or touched
                elif block.type == "CAMERA":
                    camera = camera or touched
                elif update.is_updated_geometry:
                    data = getattr(block.original, "data", None)
                    if not material_edit or (data is not None and data.name_full in reshaped):
                        geometry.add(name)
                if update.is_updated_transform and block.type not in ("LIGHT", "CAMERA"):
                    moved.add(name)
            elif isinstance(block, bpy.types.Material):
                materials = True
            elif isinstance(block, bpy.types.Image):
                materials = world = True
            elif isinstance(block, bpy.types.World):
                world = True
            elif isinstance(block, bpy.types.Light):
                lights = True
            elif isinstance(block, bpy.types.Camera):
                camera = True
            elif isinstance(block, (bpy.types.Collection, bpy.types.Scene)):
                structure = True    # objects linked, unlinked, hidden: the walk below tells
        if reshaped and not geometry:
            # a Mesh reshaped without an update of its objects (data shared by several): those objects
            for obj in depsgraph.objects:
                data = getattr(obj.original, "data", None)
                if obj.type == "MESH" and data is not None and data.name_full in reshaped:
                    geometry.add(obj.original.name_full)
        changes = []
        for key in [key for key in self.meshes if key[1] in geometry]:
            del self.meshes[key]
        current = self._walk(depsgraph, read=True) if (geometry or structure or moved) else self.placed
        if current is None:
            return None
        merge = bool(geometry) or [p.key for p in current] != [p.key for p in self.placed]
        if not merge:
            for old, new in zip(self.placed, current):
                if old.mesh_key != new.mesh_key or old.materials != new.materials:
                    merge = True    # material slots reassigned: that object's rows change
                    break
        moves = [] if merge else [new for old, new in zip(self.placed, current)
                                  if not np.array_equal(old.matrix, new.matrix)]
        if any(np.linalg.det(old.matrix[:3, :3]) * np.linalg.det(new.matrix[:3, :3]) <= 0
               for old, new in zip(self.placed, current) if new in moves):
            merge = True            # mirrored (or flattened): the winding flips, Session.move cannot
        if materials and not merge:
            # the same rows for the same materials, so the merged mesh's material_index stays valid
            order, self.table, self.material_order = self.material_order, MaterialTable(self.report), []
            self._material_rows(order)
            self.counts["material_tables"] += 1
            if self._reads() != self.wanted:
                # the programs read other attributes now: the merged layout changes, and meshes read without
                # one of them are read again
                merge = True
                for placed in current:
                    read_with = self.meshes[placed.mesh_key][2] if placed.mesh_key in self.meshes else frozenset()
                    needs = set().union(*(self.table.reads(self.table.row_index(m)) for m in placed.materials))
                    if {key for key in needs if key[0] in ("uv", "tangent", "attribute")} - read_with:
                        self.meshes.pop(placed.mesh_key, None)
                current = self._walk(depsgraph, read=True)
        if merge:
            self.placed = current
            mesh, objects = self._merge()
            changes += [Change("mesh", mesh, objects), self._materials_change()]
        else:
            for new in moves:
                changes.append(Change("move", new.key, new.matrix.copy()))
            self.counts["moves"] += len(moves)
            self.placed = current
            if materials:
                changes.append(self._materials_change())
        if lights:
            self.counts["light_exports"] += 1
            changes.append(Change("lights", export.export_lights(depsgraph, self.report)))
        if world:
            self.counts["world_exports"] += 1
            changes.append(Change("world", export.export_world(depsgraph, self.report)))
        if camera and with_camera:
            self.counts["camera_exports"] += 1
            changes.append(Change("camera", export.export_camera(depsgraph, self.report)))
        self.timings["update_seconds"] = time.perf_counter() - started
        return changes
