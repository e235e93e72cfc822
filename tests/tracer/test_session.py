"""tracer.session: a prepared scene kept between renders renders what a fresh render() does."""
import threading
import time

import numpy as np

from tracer import Lights, Materials, Mesh, Scene, Settings, World, light_row, material_row, render
from tracer.session import ObjectRows, Session
from tracer.shapes import box, look_at, merge, quad, sphere

SETTINGS = Settings(samples=1, env_samples=2, light_samples=1, glossy_samples=1, adaptive_threshold=0, threads=2)


def translation(x, y, z):
    matrix = np.eye(4)
    matrix[:3, 3] = (x, y, z)
    return matrix


def rotation_z(angle, center):
    cos, sin = np.cos(angle), np.sin(angle)
    matrix = np.eye(4)
    matrix[:2, :2] = [[cos, -sin], [sin, cos]]
    return translation(*center) @ matrix @ translation(*-np.asarray(center, float))


def placed(part, matrix):
    """A shapes part (vertices, triangles, normals, material, ...) transformed by matrix (4, 4)."""
    vertices, triangles, normals, material = part[:4]
    vertices = np.asarray(vertices, np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    normals = np.asarray(normals, np.float64) @ np.linalg.inv(matrix[:3, :3])
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    return (vertices, triangles, normals, material) + tuple(part[4:])


def scene_with(matrix, width=48, height=32):
    """A floor, a glass ball and a box placed by matrix; the objects of the merged mesh."""
    floor = quad((0, 0, 0), (8, 0, 0), (0, 8, 0), material=0)[:4]
    ball = sphere((-0.8, 0, 0.7), 0.7, material=1, segments=24, rings=12)
    cube = placed(box((0.9, 0.3, 0.5), (0.5, 0.5, 0.5), material=2), matrix)
    mesh = merge(floor, ball, cube)
    counts = [(len(part[0]), len(part[1])) for part in (floor, ball, cube)]
    objects, vertex, triangle = {}, 0, 0
    for name, (vertices, triangles) in zip(("floor", "ball", "cube"), counts):
        objects[name] = ObjectRows(vertex, vertices, triangle, triangles,
                                   matrix.copy() if name == "cube" else np.eye(4))
        vertex, triangle = vertex + vertices, triangle + triangles
    materials = Materials.make([material_row(diffuse_color=(0.7, 0.7, 0.7)),
                                material_row(transmission_weight=1.0, roughness=0.0, ior=1.45),
                                material_row(diffuse_color=(0.8, 0.2, 0.1))])
    camera = look_at((0.5, -5, 2.5), (0, 0, 0.5), width=width, height=height)
    lights = Lights.make([light_row("POINT", position=(2, -2, 4), strength=(800, 800, 800), radius=0.2)])
    return Scene(mesh, materials, camera, lights, World(color=(0.2, 0.25, 0.3))), objects


def test_a_session_renders_the_bits_a_fresh_render_does():
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    expected = render(scene, SETTINGS).combined
    first = session.render(SETTINGS).combined
    again = session.render(SETTINGS).combined
    np.testing.assert_array_equal(first, expected)
    np.testing.assert_array_equal(again, expected)
    assert session.counts["bvh_builds"] == 1 and session.counts["contexts"] == 1


def test_passes_with_different_salts_sample_differently_and_salt_zero_is_the_default():
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    zero = session.render(SETTINGS, salt=0).combined
    one = session.render(SETTINGS, salt=1).combined
    np.testing.assert_array_equal(zero, render(scene, SETTINGS).combined)
    assert np.abs(one - zero).max() > 0.01
    # pass 1 alone is as good an estimate as pass 0: same mean brightness within noise
    assert abs(float(one[..., :3].mean() - zero[..., :3].mean())) < 0.02


def test_a_moved_object_renders_where_a_fresh_export_puts_it(save_images):
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    session.render(SETTINGS)
    for matrix in (translation(0.3, 0.4, 0.0), rotation_z(0.6, (0.9, 0.3, 0.5)) @ translation(0.1, 0, 0.2)):
        assert session.move("cube", matrix)
        moved = session.render(SETTINGS).combined
        fresh_scene, _ = scene_with(matrix)
        fresh = render(fresh_scene, SETTINGS).combined
        difference = np.abs(moved - fresh)
        save_images(moved=moved, fresh=fresh, difference=difference * 10)
        # the moved box is traced in its own BVH with transformed rays: float32 round-off, not bits
        assert np.mean(difference.max(axis=2) > 1e-3) < 0.01, f"{np.mean(difference.max(axis=2) > 1e-3):.3%} differ"
        assert difference.mean() < 1e-3
    assert session.counts["bvh_builds"] == 1
    assert session.counts["instance_builds"] == 1
    assert session.counts["moves"] == 2


def test_moving_twice_starts_from_the_reference_pose_not_the_last_one():
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    before = scene.mesh.vertices.copy()
    for step in range(50):
        assert session.move("cube", rotation_z(0.1 * (step + 1), (0, 0, 0)))
    assert session.move("cube", np.eye(4))
    np.testing.assert_array_equal(session.scene.mesh.vertices, before)


def test_a_mirroring_move_is_refused_so_the_caller_merges_anew():
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    assert not session.move("cube", mirror)
    assert not session.move("nothing", np.eye(4))


def test_shadows_of_a_moved_object_move_with_it():
    # a box lit from straight above: its shadow on the floor follows it, the old one is gone
    floor = quad((0, 0, 0), (8, 0, 0), (0, 8, 0), material=0)[:4]
    cube = box((0, 0, 1.0), (0.5, 0.5, 0.5), material=0)
    mesh = merge(floor, cube)
    objects = {"cube": ObjectRows(len(floor[0]), len(cube[0]), len(floor[1]), len(cube[1]), np.eye(4))}
    camera = look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0), width=40, height=40, lens=20)
    lights = Lights.make([light_row("SUN", direction=(0, 0, -1), strength=(3, 3, 3))])
    scene = Scene(mesh, Materials.make([material_row()]), camera, lights, World(color=(0, 0, 0)))
    session = Session(scene, objects)
    assert session.move("cube", translation(2.0, 0, 0))
    moved = session.render(SETTINGS).combined
    fresh = render(Scene(merge(floor, placed(cube, translation(2.0, 0, 0))), scene.materials, camera, lights,
                         scene.world), SETTINGS).combined
    np.testing.assert_allclose(moved, fresh, atol=2e-3)


def test_a_cancelled_pass_stops_and_says_so():
    scene, objects = scene_with(np.eye(4), width=320, height=240)
    session = Session(scene, objects)
    session.render(SETTINGS)   # compiled and built
    stop = threading.Event()
    timer = threading.Timer(0.05, stop.set)
    timer.start()
    started = time.perf_counter()
    result = session.render(Settings(samples=4, env_samples=16, threads=2, tile_size=64), cancel=stop.is_set)
    timer.cancel()
    assert result.cancelled
    # the same context renders again afterwards, whole
    again = session.render(SETTINGS)
    assert not again.cancelled and time.perf_counter() > started


def test_a_view_that_moves_swaps_the_camera_into_the_kept_context():
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    session.render(SETTINGS, exact=False)
    moved = look_at((1.5, -4.5, 2.0), (0, 0, 0.5), width=48, height=32)
    swapped = session.render(SETTINGS, camera=moved, exact=False).combined
    assert session.counts["contexts"] == 1
    # the same image as a fresh render but for the ray offsets, which keep the first camera's scene size
    fresh = render(Scene(scene.mesh, scene.materials, moved, scene.lights, scene.world), SETTINGS).combined
    assert np.mean(np.abs(swapped - fresh).max(axis=2) > 1e-3) < 0.01


def test_a_coarse_preview_after_a_move_takes_the_context_from_before_it():
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    session.render(SETTINGS, exact=False)
    assert session.move("cube", translation(0.5, 0, 0))
    preview = session.render(SETTINGS, exact=False, preview=True).combined
    assert session.counts["contexts"] == 1
    refined = session.render(SETTINGS, exact=False).combined
    assert session.counts["contexts"] == 2
    # the box is where it moved to in both: the shared rows and BVHs; only copies (none here) lag
    np.testing.assert_array_equal(preview, refined)


def test_many_moved_objects_fold_back_into_one_base_bvh(monkeypatch):
    from tracer import session as session_module
    monkeypatch.setattr(session_module, "MOST_INSTANCES", 1)
    scene, objects = scene_with(np.eye(4))
    session = Session(scene, objects)
    session.render(SETTINGS)
    assert session.move("cube", translation(0.3, 0, 0))
    assert session.move("ball", translation(0, 0.2, 0))     # a second instance: the base is rebuilt first
    assert session.counts["bvh_builds"] == 2 and list(session.accel().instances) == ["ball"]
    moved = session.render(SETTINGS).combined
    fresh_scene, _ = scene_with(translation(0.3, 0, 0))
    ball = slice(objects["ball"].first_vertex, objects["ball"].first_vertex + objects["ball"].vertex_count)
    fresh_scene.mesh.vertices[ball] += np.float32([0, 0.2, 0])
    fresh = render(fresh_scene, SETTINGS).combined
    assert np.mean(np.abs(moved - fresh).max(axis=2) > 1e-3) < 0.01


def test_a_move_turns_the_tangents_and_the_object_matrix_of_the_object():
    scene, objects = scene_with(np.eye(4))
    mesh = scene.mesh
    count = mesh.triangle_count
    tangents = np.zeros((1, count, 3, 4), np.float32)
    tangents[..., 0], tangents[..., 3] = 1.0, -1.0         # +X tangents, bitangent sign -1
    cube = objects["cube"]
    object_index = np.zeros(count, np.int32)
    object_index[cube.first_triangle:cube.first_triangle + cube.triangle_count] = 1
    mesh = Mesh(mesh.vertices, mesh.triangles, mesh.normals, mesh.material_index,
                uvs=np.zeros((1, count, 3, 2), np.float32), tangents=tangents, tangent_uv=np.zeros(1, np.int32),
                object_index=object_index, object_matrix=np.tile(np.eye(4, dtype=np.float32)[:3], (2, 1, 1)))
    scene = Scene(mesh, scene.materials, scene.camera, scene.lights, scene.world)
    objects["cube"].object_row = 1
    session = Session(scene, objects)
    turn = rotation_z(np.pi / 2, (0, 0, 0))
    assert session.move("cube", turn)
    rows = slice(cube.first_triangle, cube.first_triangle + cube.triangle_count)
    np.testing.assert_allclose(session.scene.mesh.tangents[0, rows, :, :3], np.broadcast_to([0, 1, 0], (
        cube.triangle_count, 3, 3)), atol=1e-6)
    np.testing.assert_array_equal(session.scene.mesh.tangents[0, rows, :, 3], -1.0)
    np.testing.assert_array_equal(session.scene.mesh.tangents[0, :cube.first_triangle, :, 0], 1.0)
    np.testing.assert_allclose(session.scene.mesh.object_matrix[1], turn[:3], atol=1e-7)
    np.testing.assert_array_equal(session.scene.mesh.object_matrix[0], np.eye(4)[:3])
