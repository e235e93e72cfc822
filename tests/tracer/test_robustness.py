"""Scale invariance, determinism, cancelling, bad geometry and shading-normal leaks."""
import subprocess
import sys
import time

import numpy as np
import pytest

from tracer import (Lights, Materials, Mesh, Scene, SceneError, Settings, Textures, World, checker_texture,
                    light_row, material_row, render)
from tracer.programs import texture_programs
from tracer.shapes import look_at, merge, quad, sphere


def classic_scene(scale=1.0, width=96, height=64, extra=()):
    """Glass and mirror spheres over a checkerboard, sun light and a blue world; lengths times scale; extra:
    more (vertices, triangles, normals, material) parts."""
    rows = [material_row(name="floor", diffuse_color=(1, 1, 1)),
            material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1, ior=1.5, roughness=0),
            material_row(name="mirror", diffuse_color=(0, 0, 0), mirror_color=(0.9, 0.9, 0.9), roughness=0)]
    materials = Materials.make(rows)
    textures = Textures.build([checker_texture((0.9, 0.9, 0.9), (0.1, 0.1, 0.1), scale=8, coordinates=0)])
    floor_program = texture_programs(rows, textures, {0: (0, ["diffuse_color"])})
    mesh = merge(quad((0, 0, 0), (4, 0, 0), (0, 4, 0), 0), sphere((-0.8, 0, 1), 1, 1, 48, 24),
                 sphere((1.5, 1, 1), 1, 2, 48, 24), *extra)
    mesh.vertices *= scale
    camera = look_at(np.array((0, -8, 3)) * scale, np.array((0, 0, 0.8)) * scale, width=width, height=height,
                     clip_start=0.1 * scale, clip_end=100 * scale)
    lights = Lights.make([light_row(kind="SUN", direction=(-0.4, 0.3, -0.866), strength=3.0)])
    return Scene(mesh, materials, camera, lights, World(color=(0.3, 0.4, 0.6)), textures, programs=floor_program)


def test_scale_invariance(save_images):
    reference = render(classic_scene(1.0), Settings(samples=2)).combined
    for scale in (1e-3, 1e3):
        image = render(classic_scene(scale), Settings(samples=2)).combined
        difference = np.abs(image - reference)
        if difference.mean() > 1e-4:
            save_images(reference=reference, scaled=image, difference=difference[..., :3] * 10)
        # float32 rounding moves a few hit points by a hair; the pictures agree to 1e-4 on average and
        # no pixel differs by more than 2 % of white
        assert difference.mean() < 1e-4, scale
        assert np.percentile(difference, 99.9) < 0.02, scale
        assert not np.any(np.isnan(image))


def test_far_away_geometry_moves_no_reflection_or_shadow(save_images):
    # A speck 10 km away (a 1 cm triangle: it covers no pixel and no reflection) makes the scene 17,000 x
    # larger. Rays leaving a hit start off it by a share of that triangle's size, not of the scene's: with
    # the scene's, they started 0.35 m off the 1 m spheres, and reflections, refractions and shadows moved.
    reference = render(classic_scene(), Settings(samples=2)).combined
    far = np.array([[1e4, 1e4, 1e4], [1e4 + 0.01, 1e4, 1e4], [1e4, 1e4 + 0.01, 1e4]], np.float32)
    speck = (far, np.array([[0, 1, 2]], np.int32), np.tile(np.float32([0, 0, 1]), (1, 3, 1)), 0)
    image = render(classic_scene(extra=[speck]), Settings(samples=2)).combined
    difference = np.abs(image - reference)
    if difference.max() > 1e-3:
        save_images(reference=reference, with_speck=image, difference=difference[..., :3] * 10)
    # float32 rounding in another BVH moves a hit point by a hair, no more
    assert difference.mean() < 1e-5
    assert difference.max() < 1e-3


def test_same_scene_renders_to_the_same_bits_whatever_the_threads():
    scene = classic_scene()
    one = render(scene, Settings(samples=2, threads=1, tile_size=16)).combined
    two = render(scene, Settings(samples=2, threads=2, tile_size=16)).combined
    again = render(scene, Settings(samples=2, threads=2, tile_size=16)).combined
    assert one.tobytes() == two.tobytes() == again.tobytes()


def test_a_region_renders_the_same_pixels_as_the_full_frame_whatever_the_tiles():
    scene = classic_scene(width=80, height=48)
    scene.lights = Lights.make([light_row(position=(3, -3, 6), strength=2000, radius=0.3)])
    full = render(scene, Settings(samples=2, tile_size=64)).combined
    region = (13, 7, 61, 40)
    part = render(scene, Settings(samples=2, tile_size=16), region=region).combined
    assert part.tobytes() == full[7:40, 13:61].tobytes()


@pytest.mark.parametrize("tile_size, width, height, threads, expected", [
    (128, 960, 540, 2, 128),     # 8 x 5 = 40 tiles: 20 per thread
    (128, 480, 270, 2, 64),      # 4 x 3 = 12 tiles of 128 would leave threads idle; 8 x 5 of 64
    (256, 1920, 1080, 2, 256),   # 8 x 5 = 40
    (512, 1920, 1080, 4, 256),   # 4 x 3 = 12 tiles of 512 for 4 threads; 8 x 5 = 40 of 256
    (128, 300, 200, 8, 64),      # never below 64
    (32, 480, 270, 2, 32),       # 64 and below: as set
])
def test_tile_size_keeps_enough_tiles_per_thread(tile_size, width, height, threads, expected):
    from tracer import integrator
    region = (0, 0, width, height)
    size = integrator.tile_size_for(Settings(tile_size=tile_size, threads=threads), region)
    tiles = len(integrator.tiles_of(region, size))
    assert size == expected
    assert size == tile_size or size == 64 or tiles >= integrator.TILES_PER_THREAD * threads
    if size < tile_size and size > 64:
        assert len(integrator.tiles_of(region, size * 2)) < integrator.TILES_PER_THREAD * threads


def test_large_tiles_and_adaptive_batches_render_the_same_bits(monkeypatch):
    """Tiles of 128 (8 of them for one thread) give the pixels tiles of 64 give; adaptive supersampling
    traced in batches of a few pixels gives what one batch per tile gives."""
    from tracer import integrator
    scene = classic_scene(width=512, height=256)
    settings = Settings(samples=1, threads=1, tile_size=128)
    assert integrator.tile_size_for(settings, (0, 0, 512, 256)) == 128
    large = render(scene, settings).combined
    small = render(scene, Settings(samples=1, threads=1, tile_size=64)).combined
    assert large.tobytes() == small.tobytes()
    scene = classic_scene(width=64, height=48)
    whole = render(scene, Settings(samples=2, tile_size=32))
    monkeypatch.setattr(integrator, "ADAPTIVE_BATCH", 64 * 7)
    batched = render(scene, Settings(samples=2, tile_size=32))
    assert whole.stats["refined_pixels"] > 7
    assert whole.combined.tobytes() == batched.combined.tobytes()


def test_stats_split_the_tiles_time_between_the_camera_samples_and_adaptive_supersampling():
    scene = classic_scene(width=64, height=48)
    stats = render(scene, Settings(samples=2, tile_size=16, threads=2)).stats
    # every adaptive camera ray is also a primary ray, with the rays it spawns among all the rays
    # (refined pixels take 8 x 8, their neighbours across an edge 6 x 6)
    assert stats["refined_pixels"] > 0 and stats["edge_neighbour_pixels"] > 0
    assert stats["adaptive_primary_rays"] == stats["refined_pixels"] * 8 * 8 + stats["edge_neighbour_pixels"] * 6 * 6
    assert stats["adaptive_primary_rays"] < stats["primary_rays"]
    assert stats["adaptive_primary_rays"] < stats["adaptive_rays"] < stats["rays"]
    # each pass's Embree thread-seconds lie inside its own, and together are all the queries'
    for name in ("base", "adaptive"):
        assert 0 < stats[f"{name}_embree_thread_seconds"] < stats[f"{name}_thread_seconds"]
    assert stats["base_embree_thread_seconds"] + stats["adaptive_embree_thread_seconds"] == pytest.approx(
        stats["embree_thread_seconds"], rel=1e-9)
    off = render(scene, Settings(samples=2, tile_size=16, adaptive_threshold=0)).stats
    assert off["adaptive_primary_rays"] == off["adaptive_rays"] == off["refined_pixels"] == 0
    assert off["adaptive_thread_seconds"] == off["adaptive_embree_thread_seconds"] == 0
    assert off["primary_rays"] == 64 * 48 * 4


def test_ray_queues_keep_every_field_through_head_copy_and_concatenate():
    from tracer import queues

    def batch(n, escape):
        rays = queues.ray_queue(n)
        for field in rays:
            field.fill(0)
        rays.throughput.fill(0.5)
        rays.escape.fill(escape)
        rays.sample[:] = np.arange(n)
        return rays

    plain, cut = batch(2, 0.5), batch(3, 0.9)
    both = queues.concatenate([queues.copy(queues.head(plain, 2)), queues.head(cut, 3), queues.head(cut, 0)])
    # the escape weight travels apart from the throughput
    np.testing.assert_allclose(both.escape[:, 0], [0.5, 0.5, 0.9, 0.9, 0.9], rtol=1e-6)
    np.testing.assert_allclose(both.throughput[:, 0], 0.5)
    assert both.sample.tolist() == [0, 1, 0, 1, 2]
    assert queues.concatenate([queues.head(plain, 0)]) is None


def test_cancel_stops_promptly_and_keeps_finished_tiles():
    scene = classic_scene(width=640, height=480)
    tiles = []
    started = time.perf_counter()
    result = render(scene, Settings(samples=2, tile_size=32, threads=2),
                    on_tile=lambda x, y, tile: tiles.append((x, y)), cancel=lambda: len(tiles) >= 3)
    elapsed = time.perf_counter() - started
    assert result.cancelled
    assert 3 <= result.stats["tiles"] < 300 / 2, "most of the 300 tiles were never rendered"
    assert elapsed < 5.0
    x, y = tiles[0]
    assert np.any(result.combined[y:y + 32, x:x + 32, 3] > 0), "a finished tile is kept"


def test_bad_geometry_is_dropped_and_counted_never_nan():
    vertices = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0],
                         [0, 0, np.nan], [np.inf, 0, 0], [0.5, 0.5, 0.5]], np.float32)
    triangles = np.array([[0, 1, 2], [0, 2, 3],
                          [0, 1, 4],        # NaN vertex
                          [1, 2, 5],        # infinite vertex
                          [6, 6, 6],        # zero area
                          [0, 0, 2]])       # zero area
    normals = np.tile([0, 0, 1], (6, 3, 1)).astype(np.float32)
    normals[1] = np.nan                     # a NaN shading normal falls back to the geometric one
    mesh = Mesh(vertices, triangles, normals, np.zeros(6))
    scene = Scene(mesh, Materials.make([material_row()]), look_at((0, 0, 3), (0, 0, 0), up=(0, 1, 0), width=16,
                  height=16), Lights.make([light_row(position=(0, 0, 2))]), World(color=(0.1, 0.1, 0.1)))
    result = render(scene, Settings(samples=1))
    assert result.stats["dropped_triangles"] == 4
    assert np.all(np.isfinite(result.combined))
    assert result.combined[8, 8, 0] > 0.1


@pytest.mark.parametrize("bad", [False, True])
def test_hits_name_rows_of_mesh_triangles_with_and_without_dropped_ones(bad, monkeypatch):
    """A strip of unit squares along x, checked in blocks of 3 triangles; with bad=True every third square
    has a NaN corner and is dropped, and the squares behind it keep their own row numbers."""
    from tracer import accel
    monkeypatch.setattr(accel, "BLOCK", 3)
    squares = 10
    x = np.repeat(np.arange(squares + 1, dtype=np.float32), 2)
    vertices = np.stack([x, np.tile([0.0, 1.0], squares + 1), np.zeros_like(x)], axis=1).astype(np.float32)
    first = 2 * np.arange(squares)
    triangles = np.concatenate([np.stack([first, first + 2, first + 3], 1), np.stack([first, first + 3, first + 1], 1)])
    dropped = np.zeros(squares, bool)
    if bad:
        vertices = np.concatenate([vertices, [[np.nan, 0, 0]]]).astype(np.float32)
        dropped[::3] = True
        triangles[:squares][dropped, 2] = triangles[squares:][dropped, 2] = len(vertices) - 1
    mesh = Mesh(vertices, triangles, np.tile([0, 0, 1], (2 * squares, 3, 1)), np.zeros(2 * squares))
    keep = accel.valid_triangles(mesh.vertices, mesh.triangles)
    assert np.array_equal(keep, ~np.concatenate([dropped, dropped]))
    accelerator = accel.Accelerator(mesh)
    assert accelerator.dropped == 2 * dropped.sum()
    # one ray down onto the lower-right half (first triangle) of each square, one beside the strip
    origins = np.array([[i + 0.75, 0.25, 1] for i in range(squares)] + [[-5, 0.5, 1]], np.float32)
    directions = np.tile(np.array([0, 0, -1], np.float32), (squares + 1, 1))
    triangle, t, _, _, _ = accelerator.intersect(origins, directions, np.full(squares + 1, 10, np.float32))
    assert triangle.dtype == np.int32
    assert np.array_equal(triangle, np.append(np.where(dropped, -1, np.arange(squares)), -1))
    assert np.allclose(t[triangle >= 0], 1)


def test_malformed_scene_data_is_rejected_with_the_field_named():
    with pytest.raises(SceneError, match="Mesh.normals"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((2, 3, 3)), np.zeros(1))
    with pytest.raises(SceneError, match="Mesh.triangles"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 7]]), np.zeros((1, 3, 3)), np.zeros(1))
    with pytest.raises(SceneError, match="ior"):
        Materials.make([material_row(ior=0)])
    with pytest.raises(SceneError, match="material_index"):
        Scene(Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((1, 3, 3)), np.array([3])),
              Materials.make([material_row()]), look_at((0, 0, 1), (0, 0, 0), up=(0, 1, 0)))


def test_shading_normals_never_reflect_below_or_leak_through_the_surface():
    # A mirror floor with shading normals tilted 80 degrees; a red emitter hidden under it. Any ray the
    # shading normal sent below the floor would see red.
    tilt = np.radians(80)
    floor = list(quad((0, 0, 0), (5, 0, 0), (0, 5, 0), 0))
    floor[2] = np.broadcast_to([np.sin(tilt), 0, np.cos(tilt)], (2, 3, 3)).copy()
    hidden = quad((0, 0, -1), (5, 0, 0), (0, 5, 0), 1)
    materials = Materials.make([
        material_row(diffuse_color=(0, 0, 0), mirror_color=(1, 1, 1), roughness=0),
        material_row(diffuse_color=(0, 0, 0), emission=(100, 0, 0))])
    camera = look_at((-3, 0, 1), (0, 0, 0), width=32, height=32)
    scene = Scene(merge(tuple(floor), hidden), materials, camera, world=World(color=(0, 0, 1)))
    image = render(scene, Settings(samples=2, max_depth=4)).combined
    assert image[..., 0].max() == 0, "no red leaks through the mirror"
    assert image[..., 2].min() > 0.5, "every reflection still sees the sky"


def test_save_and_load_round_trip(tmp_path):
    scene = classic_scene()
    path = tmp_path / "scene.npz"
    scene.save(path)
    loaded = Scene.load(path)
    np.testing.assert_array_equal(loaded.mesh.vertices, scene.mesh.vertices)
    assert list(loaded.materials.names) == ["floor", "glass", "mirror"]
    np.testing.assert_array_equal(loaded.camera.matrix, scene.camera.matrix)
    assert loaded.camera.lens == scene.camera.lens and loaded.settings == scene.settings
    a = render(scene, Settings(samples=1)).combined
    b = render(loaded, Settings(samples=1)).combined
    assert a.tobytes() == b.tobytes()


def test_command_line_renders_a_saved_scene(tmp_path):
    from tracer.imageio import read_image
    scene = classic_scene(width=48, height=32)
    path = tmp_path / "scene.npz"
    scene.save(path)
    out = tmp_path / "out.exr"
    run = subprocess.run([sys.executable, "-m", "tracer", "render", str(path), "-o", str(out), "--samples", "1",
                          "--max-depth", "3", "--roulette", "0.3", "--quiet"], capture_output=True, text=True,
                         cwd=_root())
    assert run.returncode == 0, run.stderr
    image = read_image(out)
    expected = render(scene, Settings(samples=1, max_depth=3, roulette=0.3)).combined
    np.testing.assert_array_equal(image, expected)
    # (the flag is taken: at the default Roulette the image differs)
    assert not np.array_equal(render(scene, Settings(samples=1, max_depth=3)).combined, expected)
    png = tmp_path / "out.png"
    run = subprocess.run([sys.executable, "-m", "tracer", "render", str(path), "-o", str(png), "--quiet"],
                         capture_output=True, text=True, cwd=_root())
    assert run.returncode == 0 and png.stat().st_size > 100


@pytest.mark.parametrize("content, message", [(None, "no such file"), (b"not a zip", "not a Whitted scene")])
def test_command_line_errors_are_one_clear_line(tmp_path, content, message):
    path = tmp_path / "scene.npz"
    if content is not None:
        path.write_bytes(content)
    run = subprocess.run([sys.executable, "-m", "tracer", "render", str(path), "-o", str(tmp_path / "x.exr")],
                         capture_output=True, text=True, cwd=_root())
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in run.stderr


def test_pickled_arrays_are_refused(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, header=np.array([{"format": "whitted-scene"}], dtype=object))
    with pytest.raises(SceneError, match="not a Whitted scene"):
        Scene.load(path)


def _root():
    import os
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_tiles_only_render_keeps_no_frame_and_delivers_every_pixel():
    scene = classic_scene(width=70, height=40)
    full = render(scene, Settings(samples=1, tile_size=16)).combined
    assembled = np.zeros_like(full)

    def store(x, y, tile):
        h, w = tile.combined.shape[:2]
        assembled[y:y + h, x:x + w] = tile.combined

    result = render(scene, Settings(samples=1, tile_size=16), on_tile=store, keep_image=False)
    assert result.combined is None and result.stats["tiles"] == 15
    assert assembled.tobytes() == full.tobytes()


def test_one_sample_renders_take_one_step_per_tile(monkeypatch):
    # At Samples 1 (the viewport's passes) no pixel has two samples to compare: no tile waits for its
    # neighbours' edges or keeps them, and the image is the one adaptive supersampling would leave alone.
    from tracer import integrator
    scene = classic_scene(width=64, height=48)
    with_adaptive = render(scene, Settings(samples=1, tile_size=16)).combined

    def refuse(*args):
        raise AssertionError("a Samples 1 render took the adaptive step")

    monkeypatch.setattr(integrator, "_adaptive_pass", refuse)
    assert render(scene, Settings(samples=1, tile_size=16)).combined.tobytes() == with_adaptive.tobytes()
    off = render(scene, Settings(samples=1, tile_size=16, adaptive_threshold=0)).combined
    assert off.tobytes() == with_adaptive.tobytes()
