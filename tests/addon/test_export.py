"""addon/export.py through the installed extension: depsgraph -> tracer.Scene, checked by numbers."""
import importlib
import math

import bpy
import numpy as np
import pytest

import blender_versions
from blender_versions import use_nodes


@pytest.fixture
def export(whitted):
    return importlib.import_module(whitted.__name__ + ".addon.export")


class Reports(list):
    def __call__(self, level, message):
        self.append((level, message))

    def warnings(self):
        return [message for level, message in self if level == "WARNING"]


def depsgraph():
    return bpy.context.evaluated_depsgraph_get()


def add_camera(scene, location=(0, -10, 0), rotation=(math.pi / 2, 0, 0)):
    data = bpy.data.cameras.new("Camera")
    camera = bpy.data.objects.new("Camera", data)
    camera.location, camera.rotation_euler = location, rotation
    scene.collection.objects.link(camera)
    scene.camera = camera
    return camera


def add_cube(name="Cube", location=(0, 0, 0), size=2.0):
    bpy.ops.mesh.primitive_cube_add(size=size, location=location)
    obj = bpy.context.object
    obj.name = name
    return obj


def meshes(export, reports=None, coordinates=None):
    """export_meshes of the current file. UVs are exported whether or not a texture reads them unless
    coordinates says otherwise (the export itself leaves unread ones out); Generated ones as the export does."""
    reports = Reports() if reports is None else reports
    from_table = export.MaterialTable(reports)
    cache = export.MeshCache()
    coordinates = {"uvs": True} if coordinates is None else coordinates
    mesh = export.export_meshes(depsgraph(), from_table, reports, cache=cache, coordinates=coordinates)
    return mesh, cache, from_table


def face_normals(mesh):
    corners = mesh.vertices[mesh.triangles]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


# -- whole scene ----------------------------------------------------------------------------------

def test_default_scene_exports(export, default_file):
    reports = Reports()
    scene = export.export_scene(depsgraph(), reports)
    assert scene.mesh.triangle_count == 12
    assert scene.lights.count == 1
    assert (scene.camera.width, scene.camera.height) == (1920, 1080)
    assert reports.warnings() == []


def test_no_camera_is_a_clear_error(export, fresh_file):
    add_cube()
    with pytest.raises(export.ExportError, match="no camera"):
        export.export_scene(depsgraph(), Reports())


# -- geometry -------------------------------------------------------------------------------------

def test_subdivided_cube_has_the_subdivided_triangle_count(export, fresh_file):
    cube = add_cube()
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 2
    mesh, cache, _ = meshes(export)
    assert mesh.triangle_count == 6 * 4 ** 2 * 2
    assert cache.reads == 1
    assert np.abs(mesh.vertices).max() <= 1.0 + 1e-6


def test_collection_instanced_nine_times_reads_the_mesh_once(export, fresh_file):
    scene = fresh_file
    member = add_cube("Member")
    member.modifiers.new("Subdivision", "SUBSURF").levels = 1
    collection = bpy.data.collections.new("Instanced")
    collection.objects.link(member)
    scene.collection.objects.unlink(member)
    locations = [(x * 5.0, y * 5.0, 0.0) for x in range(3) for y in range(3)]
    for index, location in enumerate(locations):
        empty = bpy.data.objects.new(f"Instance{index}", None)
        empty.instance_type, empty.instance_collection = "COLLECTION", collection
        empty.location = location
        scene.collection.objects.link(empty)
    mesh, cache, _ = meshes(export)
    per_instance = 6 * 4 * 2
    assert mesh.triangle_count == 9 * per_instance
    assert cache.reads == 1
    # each instance sits at its empty: centroids of consecutive blocks of triangles
    centroids = mesh.vertices[mesh.triangles].reshape(9, per_instance * 3, 3).mean(axis=1)
    assert sorted(map(tuple, np.round(centroids, 4))) == sorted(locations)


def test_geometry_nodes_instances_are_exported(export, fresh_file):
    source = add_cube("Source", location=(0, 0, 20), size=0.2)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=4, y_subdivisions=4)
    grid = bpy.context.object
    tree = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    group_in, group_out = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    on_points, info = tree.nodes.new("GeometryNodeInstanceOnPoints"), tree.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = source
    tree.links.new(group_in.outputs[0], on_points.inputs["Points"])
    tree.links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
    tree.links.new(on_points.outputs[0], group_out.inputs[0])
    grid.modifiers.new("Scatter", "NODES").node_group = tree
    points = len(grid.data.vertices)
    mesh, cache, _ = meshes(export)
    assert points == 25
    assert mesh.triangle_count == points * 12 + 12      # a cube per grid point + the source cube
    # read: the source object and geometry nodes' copy of it, not one per point (the grid's own mesh has no
    # faces left and is not read at all)
    assert cache.reads == 2


def test_particle_instances_are_exported_and_the_hidden_emitter_is_not(export, fresh_file):
    source = add_cube("Source", location=(0, 0, 20), size=0.2)
    bpy.ops.mesh.primitive_plane_add()
    emitter = bpy.context.object
    settings = emitter.modifiers.new("Particles", "PARTICLE_SYSTEM").particle_system.settings
    settings.type, settings.count = "HAIR", 7
    settings.render_type, settings.instance_object = "OBJECT", source
    emitter.show_instancer_for_render = emitter.show_instancer_for_viewport = False
    mesh, cache, _ = meshes(export)
    assert mesh.triangle_count == 7 * 12 + 12
    assert cache.reads == 1


def test_curves_text_surfaces_and_metaballs_are_exported_once(export, fresh_file):
    counts = {}
    for name, add in (("curve", lambda: bpy.ops.curve.primitive_bezier_circle_add()),
                      ("text", lambda: bpy.ops.object.text_add()),
                      ("surface", lambda: bpy.ops.surface.primitive_nurbs_surface_sphere_add()),
                      ("metaball", lambda: bpy.ops.object.metaball_add())):
        bpy.ops.wm.read_homefile(use_empty=True)
        add()
        if name == "curve":
            bpy.context.object.data.bevel_depth = 0.1
        obj = bpy.context.object
        evaluated = obj.evaluated_get(depsgraph())
        reference = evaluated.to_mesh()
        try:
            reference.calc_loop_triangles()
            expected = len(reference.loop_triangles)
        finally:
            evaluated.to_mesh_clear()
        mesh, _, _ = meshes(export)
        counts[name] = (mesh.triangle_count, expected)
    assert all(actual == expected > 0 for actual, expected in counts.values()), counts


def test_viewport_hidden_objects_are_left_out(export, fresh_file):
    add_cube("Shown")
    add_cube("EyeHidden", location=(3, 0, 0)).hide_set(True)
    add_cube("MonitorHidden", location=(6, 0, 0)).hide_viewport = True
    excluded = bpy.data.collections.new("Excluded")
    fresh_file.collection.children.link(excluded)
    excluded.objects.link(bpy.data.objects.new("InExcluded", bpy.data.meshes["Cube"]))
    bpy.context.view_layer.layer_collection.children["Excluded"].exclude = True
    mesh, _, _ = meshes(export)
    assert mesh.triangle_count == 12


def test_final_render_leaves_out_render_disabled_objects(export, whitted, fresh_file):
    """The depsgraph of a real F12 render (through a probe engine) drops hide_render objects."""
    scene = fresh_file
    add_camera(scene)
    add_cube("Shown")
    add_cube("RenderHidden", location=(3, 0, 0)).hide_render = True
    add_cube("EyeHidden", location=(6, 0, 0)).hide_set(True)   # the eye only hides in the viewport
    scene.render.resolution_x, scene.render.resolution_y = 8, 8
    captured = {}

    class ExportProbe(bpy.types.RenderEngine):
        bl_idname = "WHITTED_EXPORT_PROBE"
        bl_label = "Export probe"

        def render(self, graph):
            captured["scene"] = export.export_scene(graph, Reports())
            result = self.begin_result(0, 0, 8, 8)
            self.end_result(result)

    bpy.utils.register_class(ExportProbe)
    try:
        scene.render.engine = "WHITTED_EXPORT_PROBE"
        bpy.ops.render.render()
    finally:
        scene.render.engine = "WHITTED"
        bpy.utils.unregister_class(ExportProbe)
    centres = captured["scene"].mesh.vertices.reshape(-1, 8, 3).mean(axis=1)[:, 0]
    assert sorted(np.round(centres, 4)) == [0.0, 6.0]


def vertex_normals(data):
    normals = np.empty(len(data.vertices) * 3, np.float32)
    data.vertex_normals.foreach_get("vector", normals)
    return normals.reshape(-1, 3)


def test_smooth_shading_interpolates_corner_normals(export, fresh_file):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=2)
    bpy.ops.object.shade_smooth()
    mesh, _, _ = meshes(export)
    # one object at the origin: exported vertices are the mesh's own, in order
    expected = vertex_normals(bpy.context.object.data)[mesh.triangles]
    assert np.abs(mesh.normals - expected).max() < 1e-5
    assert np.abs(mesh.normals - mesh.vertices[mesh.triangles] / 2).max() < 0.03      # close to radial
    assert np.abs(mesh.normals - face_normals(mesh)[:, None, :]).max() > 0.1          # and not flat


def test_flat_shading_gives_face_normals(export, fresh_file):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=2)
    bpy.ops.object.shade_flat()
    mesh, _, _ = meshes(export)
    faces = face_normals(mesh)
    assert np.abs(mesh.normals - faces[:, None, :]).max() < 1e-4


def test_sharp_faces_keep_flat_normals_beside_smooth_ones(export, fresh_file):
    cube = add_cube()
    bpy.ops.object.shade_smooth()
    sharp = np.zeros(6, bool)
    sharp[0] = True
    cube.data.attributes.new("sharp_face", "BOOLEAN", "FACE").data.foreach_set("value", sharp)
    cube.data.update()
    mesh, _, _ = meshes(export)
    faces = face_normals(mesh)
    is_flat = np.abs(mesh.normals - faces[:, None, :]).max(axis=(1, 2)) < 1e-5
    assert is_flat.sum() == 2               # the two triangles of the sharp face
    # smooth corners average the faces of their smooth fan: 3 faces (1/sqrt 3) or, beside the sharp face, 2
    largest = np.abs(mesh.normals[~is_flat]).max(axis=2)
    assert np.all(np.isclose(largest, 1 / math.sqrt(3), atol=1e-5) | np.isclose(largest, 1 / math.sqrt(2), atol=1e-5))
    assert np.isclose(largest, 1 / math.sqrt(2), atol=1e-5).any()


def test_custom_normals_are_honoured(export, fresh_file):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    data = bpy.context.object.data
    data.normals_split_custom_set_from_vertices([(0.0, 0.0, 1.0)] * len(data.vertices))
    mesh, _, _ = meshes(export)
    assert np.abs(mesh.normals - np.array([0, 0, 1.0])).max() < 1e-4


def per_triangle_rna(data):
    """What Blender's loop_triangles say, element by element: (vertices (T, 3), normals (T, 3, 3), uvs (T, 3, 2)
    of the active render UV map, material slot (T,))."""
    count, corners = len(data.loop_triangles), len(data.loops)
    vertices, loops = np.empty(count * 3, np.int32), np.empty(count * 3, np.int32)
    data.loop_triangles.foreach_get("vertices", vertices)
    data.loop_triangles.foreach_get("loops", loops)
    normals, uvs = np.empty(corners * 3, np.float32), np.empty(corners * 2, np.float32)
    data.corner_normals.foreach_get("vector", normals)
    next(layer for layer in data.uv_layers if layer.active_render).data.foreach_get("uv", uvs)
    slots = np.empty(count, np.int32)
    data.loop_triangles.foreach_get("material_index", slots)
    return (vertices.reshape(-1, 3), normals.reshape(-1, 3)[loops].reshape(-1, 3, 3),
            uvs.reshape(-1, 2)[loops].reshape(-1, 3, 2), slots)


@pytest.mark.parametrize("shape", ["smooth", "flat", "sharp_edges", "custom_normals", "triangles_only"])
def test_compact_reads_equal_blenders_per_triangle_data(export, fresh_file, shape):
    """read_mesh reads vertex / polygon normals, attributes and, for meshes of triangles only, the corners
    themselves instead of loop_triangles: the exported values must be Blender's own, bit for bit."""
    bpy.ops.mesh.primitive_cylinder_add(vertices=12)     # quads and two 12-gons
    obj = bpy.context.object
    if shape == "smooth":
        bpy.ops.object.shade_smooth()
    elif shape == "sharp_edges":
        bpy.ops.object.shade_smooth_by_angle()
    elif shape == "custom_normals":
        obj.data.normals_split_custom_set_from_vertices([(0.0, 0.6, 0.8)] * len(obj.data.vertices))
    elif shape == "triangles_only":
        bpy.ops.object.shade_smooth()
        obj.modifiers.new("Triangulate", "TRIANGULATE")
    for name in ("First", "Second", "Third"):
        obj.data.materials.append(bpy.data.materials.new(name))
    slots = (np.arange(len(obj.data.polygons)) % 3).astype(np.int32)
    obj.data.polygons.foreach_set("material_index", slots)
    obj.data.update()
    evaluated = obj.evaluated_get(depsgraph()).data
    expected_domain = {"smooth": "POINT", "flat": "FACE", "triangles_only": "POINT"}.get(shape, "CORNER")
    assert evaluated.normals_domain == expected_domain
    assert (len(evaluated.loops) == 3 * len(evaluated.polygons)) == (shape == "triangles_only")
    mesh, _, table = meshes(export)
    vertices, normals, uvs, triangle_slots = per_triangle_rna(evaluated)
    # one object at the origin: exported vertices and normals are the mesh's own
    assert np.array_equal(mesh.triangles, vertices)
    assert np.array_equal(mesh.normals, normals)
    assert np.array_equal(mesh.uvs[0], uvs)
    names = table.materials().names[mesh.material_index]
    assert list(names) == list(np.array(["First", "Second", "Third"])[triangle_slots])


@pytest.mark.parametrize("shape", ["uv_sphere", "folded_quads", "triangles_and_a_pentagon"])
def test_quads_are_split_as_blender_splits_them(export, fresh_file, shape):
    """Meshes of triangles and quads are triangulated by the export (_split_quads), n-gons by Blender: the
    triangles must be Blender's loop triangles, diagonal for diagonal. A UV sphere (quads, triangle fans at
    the poles); random quads, about half of which fold along their 0-2 diagonal and so are split 1-3; and
    triangles beside one pentagon (fewer triangles than two per polygon, yet an n-gon: Blender's)."""
    if shape == "triangles_and_a_pentagon":
        angles = np.linspace(0, 2 * np.pi, 6)[:-1]
        ring = np.stack([np.cos(angles), np.sin(angles), np.zeros(5)], axis=1)
        points = np.concatenate([ring, ring[:3] + (0, 0, 1), ring[:3] + (0, 0, 2)])
        data = bpy.data.meshes.new("Pentagon")
        data.from_pydata(points.tolist(), [], [(0, 1, 2, 3, 4), (5, 6, 7), (8, 9, 10), (5, 7, 9), (6, 8, 10)])
        obj = bpy.data.objects.new("Pentagon", data)
        bpy.context.collection.objects.link(obj)
        assert len(data.loop_triangles) <= 2 * len(data.polygons)
    elif shape == "uv_sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
        obj = bpy.context.object
        bpy.ops.object.shade_smooth()
    else:
        rng = np.random.default_rng(7)
        corners = rng.uniform(-1, 1, (400, 4, 3))
        data = bpy.data.meshes.new("Folded")
        data.from_pydata(corners.reshape(-1, 3).tolist(), [], np.arange(1600).reshape(400, 4).tolist())
        obj = bpy.data.objects.new("Folded", data)
        bpy.context.collection.objects.link(obj)
        d12, d13, d14 = (corners[:, k] - corners[:, 0] for k in (1, 2, 3))
        folded = np.einsum("nd,nd->n", np.cross(d12, d13), np.cross(d14, d13)) > 0
        assert 100 < folded.sum() < 300
    evaluated = obj.evaluated_get(depsgraph()).data
    sizes = np.bincount(np.array([len(p.vertices) for p in evaluated.polygons]))
    assert {"uv_sphere": (sizes[3] > 0 and sizes[4] > 0 and len(sizes) == 5), "folded_quads": len(sizes) == 5,
            "triangles_and_a_pentagon": len(sizes) == 6}[shape]
    mesh, _, _ = meshes(export)
    vertices, normals, _, _ = per_triangle_rna(evaluated) if evaluated.uv_layers else (None,) * 4
    if vertices is None:
        vertices = np.empty(3 * len(evaluated.loop_triangles), np.int32)
        evaluated.loop_triangles.foreach_get("vertices", vertices)
        vertices = vertices.reshape(-1, 3)
    assert np.array_equal(mesh.triangles, vertices)
    if normals is not None:
        assert np.array_equal(mesh.normals, normals)


@pytest.mark.parametrize("instances", [1, 3])
def test_a_mesh_that_cannot_be_read_is_left_out_with_a_warning(export, fresh_file, monkeypatch, instances):
    """One placement is read straight into the merged arrays, several through the cache: either way the
    rows set aside for the broken mesh are taken out and the cubes around it keep their own vertices."""
    add_cube("Before", location=(-5, 0, 0))
    broken_mesh = add_cube("Broken 0", location=(5, 0, 0)).data
    broken_mesh.name = "Broken"
    for index in range(1, instances):
        add_cube(f"Broken {index}", location=(5 + 3 * index, 0, 0)).data = broken_mesh
    add_cube("After")
    read_mesh = export.read_mesh

    def failing_read(mesh, *args, **kwargs):
        if mesh.name == "Broken":
            raise ValueError("bad data")
        return read_mesh(mesh, *args, **kwargs)

    monkeypatch.setattr(export, "read_mesh", failing_read)
    reports = Reports()
    mesh, _, _ = meshes(export, reports)
    assert mesh.triangle_count == 24 and len(mesh.vertices) == 16
    centres = sorted(mesh.vertices[mesh.triangles].reshape(2, 36, 3).mean(axis=1)[:, 0].round(4))
    assert centres == [-5.0, 0.0]
    assert [w for w in reports.warnings() if "cannot read its mesh (bad data)" in w]


def test_meshes_without_uvs_get_zero_uvs_beside_one_with_them(export, fresh_file):
    add_cube("With UVs")
    without = add_cube("Without UVs", location=(5, 0, 0))
    without.data.uv_layers.remove(without.data.uv_layers[0])
    without.data.update()
    mesh, _, _ = meshes(export)
    has_uvs = mesh.vertices[mesh.triangles[:, 0], 0] < 2.5
    assert has_uvs.sum() == 12 and mesh.uvs.shape == (1, 24, 3, 2)
    assert np.all(mesh.uvs[0][~has_uvs] == 0) and np.any(mesh.uvs[0][has_uvs] != 0)


def test_transforms_apply_the_inverse_transpose_and_mirrors_keep_winding(export, fresh_file):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    sphere.scale = (3.0, 1.0, -0.5)             # negative determinant: a mirror
    sphere.rotation_euler = (0.3, 0.2, 0.1)
    sphere.location = (1, 2, 3)
    mesh, _, _ = meshes(export)
    # normals transform by the inverse transpose of the object's 3x3
    matrix = np.array(sphere.matrix_world)
    inverse = np.linalg.inv(matrix[:3, :3])
    local_vertices = (mesh.vertices - matrix[:3, 3]) @ inverse.T
    local_normals = vertex_normals(sphere.data)
    order = np.argmin(np.linalg.norm(local_vertices[:, None] - np.array(
        [v.co for v in sphere.data.vertices])[None], axis=2), axis=1)
    expected = local_normals[order][mesh.triangles] @ inverse
    expected /= np.linalg.norm(expected, axis=2, keepdims=True)
    assert np.abs(mesh.normals - expected).max() < 1e-3
    assert np.allclose(np.linalg.norm(mesh.normals, axis=2), 1, atol=1e-5)
    # winding still agrees with the shading normals (outward)
    assert np.all(np.einsum("td,td->t", face_normals(mesh), mesh.normals.mean(axis=1)) > 0)


def test_active_render_uv_map_is_exported(export, fresh_file):
    bpy.ops.mesh.primitive_plane_add(size=2)
    data = bpy.context.object.data
    mesh, _, _ = meshes(export)
    positions = mesh.vertices[mesh.triangles]
    assert np.abs(mesh.uvs[0] - (positions[:, :, :2] + 1) / 2).max() < 1e-6
    second = data.uv_layers.new(name="Second")
    values = np.full(len(data.loops) * 2, 0.25, np.float32)
    second.data.foreach_set("uv", values)
    second.active_render = True
    mesh, _, _ = meshes(export)
    assert np.allclose(mesh.uvs[0], 0.25)


@pytest.mark.parametrize("instances", [1, 2])
def test_uvs_are_exported_only_when_a_texture_reads_them(export, fresh_file, instances):
    # one placement is read straight into the merged rows, two through the mesh cache
    cubes = [add_cube("Cube 0")]
    for index in range(1, instances):
        cubes.append(add_cube(f"Cube {index}", location=(3 * index, 0, 0)))
        cubes[-1].data = cubes[0].data
    mesh, _, _ = meshes(export, coordinates={})
    assert len(mesh.uvs) == 0                   # no texture: 24 bytes a triangle saved
    material = bpy.data.materials.new("Textured")
    use_nodes(material)
    image = bpy.data.images.new("Texture", 2, 2)
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")   # UV is its default vector
    texture.image = image
    material.node_tree.links.new(texture.outputs["Color"],
                                 material.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    cubes[0].data.materials.append(material)
    mesh, _, _ = meshes(export, coordinates={})
    forced, _, _ = meshes(export)
    assert mesh.uvs.shape == (1, 12 * instances, 3, 2) and np.any(mesh.uvs != 0)
    assert np.array_equal(mesh.uvs, forced.uvs)


def test_coordinates_are_written_only_for_meshes_whose_textures_read_them(export, fresh_file):
    # a checker (Generated) on one cube, an image (UV) on another, nothing on the third: each cube's rows
    # hold only what its own material reads; the rest stay zero (np.zeros pages never touched)
    cubes = [add_cube(name, location=(4 * i, 0, 0)) for i, name in enumerate(("Checker", "Image", "Plain"))]
    for cube, node_type in zip(cubes, ("ShaderNodeTexChecker", "ShaderNodeTexImage")):
        material = bpy.data.materials.new(cube.name)
        use_nodes(material)
        texture = material.node_tree.nodes.new(node_type)
        if node_type == "ShaderNodeTexImage":
            texture.image = bpy.data.images.new("Texture", 2, 2)
        material.node_tree.links.new(texture.outputs["Color"],
                                     material.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
        cube.data.materials.append(material)
    mesh, _, _ = meshes(export, coordinates={})
    forced, _, _ = meshes(export, coordinates={"uvs": True, "generated": True})
    which = np.round(mesh.vertices[mesh.triangles].mean(axis=1)[:, 0] / 4).astype(int)
    assert np.bincount(which).tolist() == [12, 12, 12]
    assert np.array_equal(mesh.generated[which == 0], forced.generated[which == 0])
    assert np.all(mesh.generated[which != 0] == 0) and np.any(forced.generated[which != 0] != 0)
    assert np.array_equal(mesh.uvs[0][which == 1], forced.uvs[0][which == 1])
    assert np.all(mesh.uvs[0][which != 1] == 0) and np.any(forced.uvs[0][which != 1] != 0)


def test_generated_coordinates_span_the_texture_space(export, fresh_file):
    cube = add_cube(size=4.0)
    cube.location = (10, 0, 0)
    mesh, _, _ = meshes(export)
    # no texture reads Generated coordinates: they are left out (36 bytes a triangle)
    assert len(mesh.generated) == 0
    material = bpy.data.materials.new("Checker")
    use_nodes(material)
    checker = material.node_tree.nodes.new("ShaderNodeTexChecker")       # Generated is its default vector
    material.node_tree.links.new(checker.outputs["Color"],
                                 material.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    cube.data.materials.append(material)
    mesh, _, _ = meshes(export)
    local = mesh.vertices[mesh.triangles] - np.array([10, 0, 0])
    assert np.abs(mesh.generated - (local + 2) / 4).max() < 1e-6


def test_material_indices_map_slots_to_rows(export, fresh_file):
    cube = add_cube()
    red, blue = bpy.data.materials.new("Red"), bpy.data.materials.new("Blue")
    cube.data.materials.append(red)
    cube.data.materials.append(blue)
    polygon_slots = np.array([0, 1, 1, 0, 1, 0], np.int32)
    cube.data.polygons.foreach_set("material_index", polygon_slots)
    cube.data.update()
    other = add_cube("Other", location=(5, 0, 0))
    other.data = cube.data
    other.material_slots[1].link = "OBJECT"
    green = bpy.data.materials.new("Green")
    other.material_slots[1].material = green
    mesh, _, table = meshes(export)
    names = table.materials().names[mesh.material_index]
    first = names[:12]
    second = names[12:]
    if mesh.vertices[mesh.triangles[0, 0], 0] > 2.5:
        first, second = second, first
    triangle_slots = np.repeat(polygon_slots, 2)
    assert list(first) == list(np.where(triangle_slots == 0, "Red", "Blue"))
    assert list(second) == list(np.where(triangle_slots == 0, "Red", "Green"))


def test_objects_without_materials_get_default_grey(export, fresh_file):
    add_cube()
    mesh, _, table = meshes(export)
    materials = table.materials()
    assert np.allclose(materials.diffuse_color[mesh.material_index], 0.8)


def test_edit_mode_mesh_is_exported_with_its_modifiers(export, fresh_file):
    cube = add_cube()
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 1
    bpy.context.view_layer.objects.active = cube
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        mesh, cache, _ = meshes(export)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    assert mesh.triangle_count == 48 and cache.reads == 1


def test_a_large_smooth_grid_exports_every_triangle_with_unit_normals(export, fresh_file):
    """About 400k triangles (export speed itself is measured by `make bench`, not asserted here)."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=450, y_subdivisions=450)
    bpy.ops.object.shade_smooth()
    mesh = export.export_meshes(depsgraph(), export.MaterialTable(Reports()), Reports())
    assert mesh.triangle_count == 450 * 450 * 2
    assert np.allclose(np.linalg.norm(mesh.normals, axis=2), 1, atol=1e-5)


# -- camera ---------------------------------------------------------------------------------------

def test_camera_landscape_frame(export, fresh_file):
    scene = fresh_file
    camera = add_camera(scene, location=(1, -8, 2))
    camera.scale = (2, 2, 2)                     # rendered unscaled
    data = camera.data
    data.lens, data.sensor_width, data.sensor_fit = 35.0, 32.0, "HORIZONTAL"
    data.shift_x, data.shift_y, data.clip_start, data.clip_end = 0.1, -0.2, 0.5, 250.0
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 1920, 1080, 50
    scene.render.pixel_aspect_x = 2.0
    result = export.export_camera(depsgraph())
    assert (result.width, result.height) == (960, 540)
    assert result.projection == 0 and result.sensor_fit == 1
    assert (result.lens, result.sensor_width, result.shift_x, result.shift_y) == pytest.approx((35, 32, 0.1, -0.2))
    assert (result.clip_start, result.clip_end, result.pixel_aspect_x) == pytest.approx((0.5, 250, 2))
    assert np.allclose(np.linalg.norm(result.matrix[:3, :3], axis=0), 1)
    assert np.allclose(result.matrix[:3, 3], (1, -8, 2))
    assert np.allclose(result.matrix[:3, 2], (0, -1, 0), atol=1e-6)      # looks along +Y (local -Z)


def test_camera_portrait_orthographic_frame(export, fresh_file):
    scene = fresh_file
    data = add_camera(scene).data
    data.type, data.ortho_scale, data.sensor_fit, data.sensor_height = "ORTHO", 12.5, "VERTICAL", 30.0
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 1080, 1920, 25
    result = export.export_camera(depsgraph())
    assert (result.width, result.height) == (270, 480)
    assert result.projection == 1 and result.sensor_fit == 2
    assert (result.ortho_scale, result.sensor_height) == pytest.approx((12.5, 30.0))


def test_depth_of_field_aperture_and_focus(export, fresh_file):
    scene = fresh_file
    camera = add_camera(scene, location=(0, 0, 5), rotation=(0, 0, 0))
    data = camera.data
    assert export.export_camera(depsgraph()).aperture_radius == 0          # off: a pinhole
    data.dof.use_dof, data.dof.aperture_fstop, data.dof.focus_distance, data.lens = True, 2.0, 3.5, 50.0
    result = export.export_camera(depsgraph())
    assert result.aperture_radius == pytest.approx(0.05 / 4) and result.focus_distance == pytest.approx(3.5)
    # a focus object counts by its distance along the view axis (the camera looks down -Z here)
    target = bpy.data.objects.new("Target", None)
    scene.collection.objects.link(target)
    target.location = (1.0, 2.0, 1.0)
    data.dof.focus_object = target
    assert export.export_camera(depsgraph()).focus_distance == pytest.approx(4.0)


def test_panoramic_camera_warns_and_falls_back(export, fresh_file):
    add_camera(fresh_file).data.type = "PANO"
    reports = Reports()
    result = export.export_camera(depsgraph(), reports)
    assert result.projection == 0
    assert len(reports.warnings()) == 1 and "panoramic" in reports.warnings()[0]


# -- lights ---------------------------------------------------------------------------------------

def add_light(scene, kind, **settings):
    data = bpy.data.lights.new(kind.title(), kind)
    for key, value in settings.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(kind.title(), data)
    scene.collection.objects.link(obj)
    return obj


def light_rows(export):
    return export.export_lights(depsgraph(), Reports())


def test_point_light_power_is_the_strength(export, fresh_file):
    light = add_light(fresh_file, "POINT", energy=1000.0, shadow_soft_size=0.25)
    light.location = (1, 2, 3)
    lights = light_rows(export)
    assert lights.kind.tolist() == [0]
    assert np.allclose(lights.strength, 1000.0)
    assert np.allclose(lights.position, (1, 2, 3))
    assert lights.radius[0] == pytest.approx(0.25)


def test_light_colour(export, fresh_file):
    add_light(fresh_file, "POINT", energy=100.0, color=(1.0, 0.5, 0.25))
    assert np.allclose(light_rows(export).strength, (100, 50, 25))


@blender_versions.needs_light_exposure_and_temperature
def test_light_exposure_and_temperature(export, fresh_file):
    light = add_light(fresh_file, "POINT", energy=100.0, color=(1.0, 0.5, 0.25))
    light.data.exposure = 1.0
    assert np.allclose(light_rows(export).strength, (200, 100, 50))
    light.data.exposure = 0.0
    light.data.use_temperature, light.data.temperature = True, 3000.0
    expected = np.array((100, 50, 25)) * np.array(light.data.temperature_color)
    assert np.allclose(light_rows(export).strength, expected, rtol=1e-5)


def test_spot_light_cone_direction_and_scale(export, fresh_file):
    light = add_light(fresh_file, "SPOT", energy=500.0, spot_size=math.radians(60), spot_blend=0.3)
    light.rotation_euler = (math.pi / 2, 0, 0)      # local -Z points to +Y
    light.scale = (2.0, 1.0, 0.5)
    lights = light_rows(export)
    assert lights.kind.tolist() == [1]
    assert np.allclose(lights.strength, 500)
    assert lights.spot_size[0] == pytest.approx(math.radians(60))
    assert lights.spot_blend[0] == pytest.approx(0.3)
    assert np.allclose(lights.direction[0], (0, 1, 0), atol=1e-6)
    assert np.allclose(lights.spot_scale[0], (4.0, 2.0))


def test_sun_light_strength_and_angle(export, fresh_file):
    light = add_light(fresh_file, "SUN", energy=3.0, angle=math.radians(2))
    light.rotation_euler = (0, math.pi / 2, 0)      # local -Z points to -X
    lights = light_rows(export)
    assert lights.kind.tolist() == [2]
    assert np.allclose(lights.strength, 3.0)
    assert lights.angle[0] == pytest.approx(math.radians(2))
    assert np.allclose(lights.direction[0], (-1, 0, 0), atol=1e-6)


def test_area_light_shapes_with_object_scale(export, fresh_file):
    rectangle = add_light(fresh_file, "AREA", energy=200.0, shape="RECTANGLE", size=2.0, size_y=1.0)
    rectangle.scale = (2.0, 3.0, 1.0)
    disk = add_light(fresh_file, "AREA", energy=50.0, shape="DISK", size=0.5)
    disk.location = (0, 0, 5)
    lights = light_rows(export)
    order = np.argsort(lights.position[:, 2])
    assert lights.kind.tolist() == [3, 3]
    assert (lights.size_u[order].tolist(), lights.size_v[order].tolist()) == ([4.0, 0.5], [3.0, 0.5])
    assert lights.shape[order].tolist() == [0, 1]
    assert np.allclose(lights.strength[order, 0], (200, 50))
    assert np.allclose(lights.direction, (0, 0, -1))


@blender_versions.needs_light_normalize
def test_unnormalized_area_light_is_not_divided_by_its_area(export, fresh_file):
    light = add_light(fresh_file, "AREA", energy=10.0, shape="RECTANGLE", size=2.0, size_y=0.5)
    light.data.normalize = False
    lights = light_rows(export)
    # the tracer divides by the area; without normalisation Cycles does not, so the strength carries it
    assert np.allclose(lights.strength, 10.0 * 2.0 * 0.5)


def test_instanced_lights_are_exported(export, fresh_file):
    scene = fresh_file
    light = add_light(scene, "POINT", energy=10.0)
    collection = bpy.data.collections.new("Lights")
    collection.objects.link(light)
    scene.collection.objects.unlink(light)
    for index in range(3):
        empty = bpy.data.objects.new(f"Lamp{index}", None)
        empty.instance_type, empty.instance_collection = "COLLECTION", collection
        empty.location = (index, 0, 0)
        scene.collection.objects.link(empty)
    lights = light_rows(export)
    assert sorted(lights.position[:, 0].tolist()) == [0, 1, 2]


# -- world ----------------------------------------------------------------------------------------

def test_no_world_is_black(export, fresh_file):
    fresh_file.world = None
    world = export.export_world(depsgraph(), Reports())
    assert np.allclose(world.color * world.strength, 0)


def test_world_background_colour_and_strength(export, fresh_file):
    world = bpy.data.worlds.new("World")
    fresh_file.world = world
    use_nodes(world)
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1)
    background.inputs["Strength"].default_value = 2.5
    result = export.export_world(depsgraph(), Reports())
    assert np.allclose(result.color, (0.1, 0.2, 0.3)) and result.strength == pytest.approx(2.5)
    assert not result.has_image


def test_export_reads_no_deprecated_use_nodes(export, fresh_file):
    """From Blender 5.0 node trees are always used and reading Material/World.use_nodes only warns (it goes
    in 6.0): the export of a material and a world must not touch it."""
    import warnings
    world = bpy.data.worlds.new("World")
    fresh_file.world = world
    use_nodes(world)
    add_cube().data.materials.append(bpy.data.materials.new("Paint"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        export.export_world(depsgraph(), Reports())
        assert meshes(export)
    assert not [w for w in caught if "use_nodes" in str(w.message)], [str(w.message) for w in caught]


@pytest.mark.parametrize("space", ["Linear Rec.709", "sRGB"])
def test_world_environment_image(export, whitted, fresh_file, space):
    """Float images are scene-linear in image.pixels; in an sRGB space they are exported sRGB-encoded and
    flagged, so that the tracer interpolates them encoded as Cycles does (measured on make compare's sky)."""
    world = bpy.data.worlds.new("World")
    fresh_file.world = world
    use_nodes(world)
    tree = world.node_tree
    image = bpy.data.images.new("Sky", 8, 4, float_buffer=True)
    image.colorspace_settings.name = space
    pixels = np.random.default_rng(1).random((4, 8, 4), dtype=np.float32) * 4
    pixels[0, 0, :3] = (1.8, 0.18, 0.0)
    image.pixels.foreach_set(pixels.ravel())
    environment = tree.nodes.new("ShaderNodeTexEnvironment")
    environment.image = image
    tree.links.new(environment.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    result = export.export_world(depsgraph(), Reports())
    assert result.has_image
    assert result.image_srgb == (space == "sRGB")
    if space == "sRGB":
        assert np.allclose(result.image[0, 0], (1.29277, 0.46136, 0.0), atol=1e-5)  # 1.055 x^(1/2.4) - 0.055
        textures = importlib.import_module(whitted.__name__ + ".tracer.textures")
        assert np.allclose(textures.linear_world_image(result), pixels[:, :, :3], rtol=1e-5, atol=1e-6)
    else:
        assert np.allclose(result.image, pixels[:, :, :3])


def test_world_environment_mapping_and_missing_image(export, fresh_file):
    world = bpy.data.worlds.new("World")
    fresh_file.world = world
    use_nodes(world)
    tree = world.node_tree
    environment = tree.nodes.new("ShaderNodeTexEnvironment")
    mapping = tree.nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0, 0, math.pi / 2)
    tree.links.new(mapping.outputs["Vector"], environment.inputs["Vector"])
    tree.links.new(environment.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    image = bpy.data.images.new("Sky", 4, 2, float_buffer=True)
    environment.image = image
    result = export.export_world(depsgraph(), Reports())
    assert np.allclose(result.rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    # Cycles' World > Settings: Automatic (the default) maps every texel, Manual its Map Resolution, None as Automatic
    assert world.cycles.sampling_method == "AUTOMATIC" and result.map_resolution == 0
    world.cycles.sampling_method, world.cycles.sample_map_resolution = "MANUAL", 256
    assert export.export_world(depsgraph(), Reports()).map_resolution == 256
    world.cycles.sampling_method = "NONE"
    assert export.export_world(depsgraph(), Reports()).map_resolution == 0
    # Ray Visibility: every ray by default; each flag off clears its bit
    scene = importlib.import_module(export.__name__.rsplit(".", 2)[0] + ".tracer.scene")
    assert result.visibility == scene.VISIBLE_ALL
    for flag, bit in (("camera", scene.VISIBLE_CAMERA), ("diffuse", scene.VISIBLE_DIFFUSE),
                      ("glossy", scene.VISIBLE_GLOSSY), ("transmission", scene.VISIBLE_TRANSMISSION)):
        setattr(world.cycles_visibility, flag, False)
        assert export.export_world(depsgraph(), Reports()).visibility == scene.VISIBLE_ALL & ~bit, flag
        setattr(world.cycles_visibility, flag, True)
    image.filepath, image.source = "/nonexistent/sky.exr", "FILE"
    image.reload()
    reports = Reports()
    result = export.export_world(depsgraph(), reports)
    assert np.allclose(result.color, (1, 0, 1)) and not result.has_image
    assert len(reports.warnings()) == 1 and "Sky" in reports.warnings()[0]


def test_unreadable_world_tree_warns_and_uses_viewport_colour(export, fresh_file):
    world = bpy.data.worlds.new("World")
    fresh_file.world = world
    use_nodes(world)
    world.color = (0.3, 0.2, 0.1)
    tree = world.node_tree
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(emission.outputs[0], tree.nodes["World Output"].inputs["Surface"])
    reports = Reports()
    result = export.export_world(depsgraph(), reports)
    assert np.allclose(result.color, (0.3, 0.2, 0.1))
    assert len(reports.warnings()) == 1 and "Emission" in reports.warnings()[0]
