"""The benchmark scenes of `make bench`, built with bpy. Each builder replaces the open file and returns the scene.

    import bench_scenes; scene = bench_scenes.build("classic_1080p")

Every scene starts from the demo's classic layout (scripts/demo_scene.py: checkerboard, glass sphere,
mirror sphere, point light) so that the rows differ in one thing at a time.
"""
import math
import pathlib
import sys

# bpy is imported inside the builders: the runner reads SCENES without loading Blender. scripts/ has
# demo_scene.py, scripts/compare the parity scenes and blender_env.py, which both import.
_SCRIPTS = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(_SCRIPTS), str(_SCRIPTS / "compare")]

# Frame size of every scene that is not about frame size: a quarter of 1080p keeps make bench short.
SMALL = (960, 540)
# make compare's scenes, frame size, folder and reference samples: rows built from them can be scored
# against its cached high-sample Cycles renders (<COMPARE_OUT>/cache).
COMPARE_SIZE = (480, 270)
COMPARE_OUT = pathlib.Path(__file__).resolve().parents[2] / "out" / "compare"
COMPARE_REFERENCE_SAMPLES = 2048
# The bench's own scenes' references at those samples (render_one.py --make-reference; run.py --references).
BENCH_REFERENCES = pathlib.Path(__file__).resolve().parents[2] / "out" / "bench" / "cache"


def _classic(width, height, samples=None):
    """The demo's classic scene at width x height; samples None leaves Whitted's Samples at the add-on's
    default, as the issue's "at default settings" asks."""
    import demo_scene  # scripts/demo_scene.py, shared with make demo
    return demo_scene.build(width, height, samples)


def _replace_mesh(name, make_mesh):
    """Swap the mesh of object `name` for a new one from make_mesh(), keeping its materials and smooth shading."""
    import bpy
    obj = bpy.data.objects[name]
    materials = list(obj.data.materials)
    old = obj.data
    obj.data = make_mesh()
    for material in materials:
        obj.data.materials.append(material)
    obj.data.shade_smooth()
    bpy.data.meshes.remove(old)
    return obj


def _uv_sphere_mesh(triangles):
    """A unit UV sphere with about `triangles` triangles: 2 * segments * (rings - 1), segments = 2 * rings.

    Built with numpy and foreach_set: bmesh.ops.create_uvsphere and the primitive operator take minutes
    at a million triangles.
    """
    import bpy
    import numpy as np

    rings = max(3, round(math.sqrt(triangles / 4.0)))
    segments = max(3, round(triangles / (2.0 * (rings - 1))))
    polar = np.pi * np.arange(1, rings) / rings                     # the rings - 1 vertex rings, top to bottom
    azimuth = 2.0 * np.pi * np.arange(segments) / segments
    ring_points = np.stack([np.outer(np.sin(polar), np.cos(azimuth)), np.outer(np.sin(polar), np.sin(azimuth)),
                            np.repeat(np.cos(polar)[:, None], segments, axis=1)], axis=-1).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, 1.0], ring_points, [0.0, 0.0, -1.0]]).astype(np.float32)
    bottom = len(vertices) - 1
    segment = np.arange(segments)
    after = (segment + 1) % segments
    ring = np.arange(rings - 2)[:, None]
    upper, upper_next = 1 + ring * segments + segment, 1 + ring * segments + after
    lower, lower_next = upper + segments, upper_next + segments
    # Counter-clockwise seen from outside, so the normals point out.
    triangles = np.concatenate([
        np.stack([np.zeros(segments, int), 1 + segment, 1 + after], axis=1),
        np.stack([upper, lower, lower_next], axis=-1).reshape(-1, 3),
        np.stack([upper, lower_next, upper_next], axis=-1).reshape(-1, 3),
        np.stack([1 + (rings - 2) * segments + segment, np.full(segments, bottom), 1 + (rings - 2) * segments + after],
                 axis=1),
    ]).astype(np.int32)

    mesh = bpy.data.meshes.new(f"Sphere {len(triangles)}")
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.ravel())
    mesh.loops.add(triangles.size)
    mesh.loops.foreach_set("vertex_index", triangles.ravel())
    mesh.polygons.add(len(triangles))
    mesh.polygons.foreach_set("loop_start", np.arange(0, triangles.size, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    return mesh


def classic(width, height, samples=None):
    return _classic(width, height, samples)


def glass_sphere(triangles):
    """The classic scene at SMALL size with a glass sphere of `triangles` triangles (0 = no glass sphere)."""
    import bpy
    scene = _classic(*SMALL)
    if triangles == 0:
        bpy.data.objects.remove(bpy.data.objects["Glass Sphere"])
    else:
        _replace_mesh("Glass Sphere", lambda: _uv_sphere_mesh(triangles))
    return scene


def glass_suzanne():
    """A glass Suzanne, Catmull-Clark subdivided 5 times (about 1 M triangles), in place of the glass sphere."""
    import bpy
    scene = _classic(*SMALL)
    sphere = bpy.data.objects["Glass Sphere"]
    glass = sphere.data.materials[0]
    location = sphere.location.copy()
    bpy.data.objects.remove(sphere)
    bpy.ops.mesh.primitive_monkey_add(size=2.0, location=location, rotation=(0.0, 0.0, math.radians(-20.0)))
    monkey = bpy.context.active_object
    monkey.name = "Glass Suzanne"
    monkey.data.materials.append(glass)
    monkey.data.shade_smooth()
    subdivision = monkey.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels = subdivision.render_levels = 5
    return scene


def instances(count_per_side=10):
    """count_per_side ** 3 collection instances of one mirror icosphere (1,280 triangles) above the checkerboard."""
    import bpy
    scene = _classic(*SMALL)
    mirror = bpy.data.objects["Mirror Sphere"].data.materials[0]
    for name in ("Glass Sphere", "Mirror Sphere"):
        bpy.data.objects.remove(bpy.data.objects[name])

    # The instanced mesh lives in a collection that is not in the scene: only its instances render.
    source = bpy.data.collections.new("Instance Source")
    mesh = bpy.data.meshes.new("Icosphere")
    import bmesh
    icosphere = bmesh.new()
    bmesh.ops.create_icosphere(icosphere, subdivisions=4, radius=0.15)
    icosphere.to_mesh(mesh)
    icosphere.free()
    mesh.shade_smooth()
    mesh.materials.append(mirror)
    ball = bpy.data.objects.new("Ball", mesh)
    source.objects.link(ball)

    spacing = 0.45
    offset = (count_per_side - 1) * spacing / 2
    for i in range(count_per_side):
        for j in range(count_per_side):
            for k in range(count_per_side):
                empty = bpy.data.objects.new(f"Ball {i} {j} {k}", None)
                empty.instance_type = "COLLECTION"
                empty.instance_collection = source
                empty.location = (i * spacing - offset, 1.0 + j * spacing - offset, 0.3 + k * spacing)
                scene.collection.objects.link(empty)
    return scene


def memory_8k():
    """The checkerboard and the point light alone at 7680 x 4320, 1 x 1 samples, max depth 0: the frame's
    memory with as little tracing as possible."""
    import bpy
    scene = _classic(7680, 4320, samples=1)
    for name in ("Glass Sphere", "Mirror Sphere"):
        bpy.data.objects.remove(bpy.data.objects[name])
    scene.whitted.max_depth = 0
    return scene


def memory_sphere(triangles):
    """glass_sphere(triangles) traced as little as the frame allows (Samples 1, no adaptive supersampling), so
    that two of them differ in their triangles alone: the render's working set (camera samples and their ray
    trees, about a tile's worth per thread) is small and the same for both, and the difference in peak memory
    is what the mesh costs (at Samples 4 that working set is larger and varies by more than a mesh adds)."""
    scene = glass_sphere(triangles)
    scene.whitted.samples = 1
    scene.whitted.adaptive_threshold = 0.0
    return scene


def compare_scene(name):
    """make compare's scene `name` (scripts/compare/scenes.py) at its frame size, engine WHITTED."""
    import scenes as compare_scenes   # scripts/compare/scenes.py (on sys.path, above)
    scene = compare_scenes.build(name, *COMPARE_SIZE, COMPARE_OUT / "assets")
    scene.render.engine = "WHITTED"
    return scene


# name -> (builder, whether Cycles renders it too, whether its images are written). The table's order.
# The memory rows and the 8K render are about memory only (the 8K EXR would be 530 MB).
SCENES = {
    "classic_1080p": (lambda: classic(1920, 1080), True, True),
    "classic_540p": (lambda: classic(*SMALL), True, True),
    "glass_sphere_10k": (lambda: glass_sphere(10_000), True, True),
    "glass_sphere_100k": (lambda: glass_sphere(100_000), True, True),
    "glass_sphere_1m": (lambda: glass_sphere(1_000_000), True, True),
    "glass_suzanne_1m": (glass_suzanne, True, True),
    "instances_1000": (instances, True, True),
    "floor_8k_memory": (memory_8k, False, False),
    "memory_sphere_10k": (lambda: memory_sphere(10_000), False, False),
    "memory_sphere_1m": (lambda: memory_sphere(1_000_000), False, False),
    "compare_glass_sphere_checker": (lambda: compare_scene("glass_sphere_checker"), True, True),
    "compare_dense_glass_mesh": (lambda: compare_scene("dense_glass_mesh"), True, True),
}
# The rows that are make compare's scenes: name -> its name there.
COMPARE_ROWS = {"compare_glass_sphere_checker": "glass_sphere_checker", "compare_dense_glass_mesh": "dense_glass_mesh"}


# What the scenes' own Cycles references depend on in this file, besides their SCENES entry: the builders
# they call. render_one.bench_reference hashes that source (with demo_scene.py and compare/engines.py), so an
# edit to another scene, a new row or the runner keeps the cached references (75 minutes of Cycles); a scene
# not listed here hashes the whole file.
REFERENCE_CODE = {
    "classic_1080p": ("classic", "_classic"),
    "classic_540p": ("classic", "_classic"),
    "glass_sphere_10k": ("glass_sphere", "_classic", "_replace_mesh", "_uv_sphere_mesh"),
    "glass_sphere_100k": ("glass_sphere", "_classic", "_replace_mesh", "_uv_sphere_mesh"),
    "glass_sphere_1m": ("glass_sphere", "_classic", "_replace_mesh", "_uv_sphere_mesh"),
    "glass_suzanne_1m": ("glass_suzanne", "_classic"),
    "instances_1000": ("instances", "_classic"),
}


def reference_source(name):
    """The source scene `name`'s Cycles reference depends on in this file (see REFERENCE_CODE)."""
    import inspect
    if name not in REFERENCE_CODE:
        return pathlib.Path(__file__).read_text()
    # the SCENES entry's line (its arguments), the frame size constant, then each builder
    parts = [inspect.getsource(SCENES[name][0]), repr(SMALL)]
    return "\n".join(parts + [inspect.getsource(globals()[function]) for function in REFERENCE_CODE[name]])


def build(name):
    return SCENES[name][0]()

