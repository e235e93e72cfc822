"""The material program VM (tracer.programs) without Blender: texture lookups exactly as tracer/textures.py,
folding with the per-hit code, bump and normal-map geometry, channel masks, the scene file."""
import numpy as np
import pytest

from tracer import Camera, Materials, Mesh, Scene, SceneError, Textures, checker_texture, image_texture, material_row
from tracer import programs
from tracer.programs import ProgramBuilder, math_param
from tracer.scene import (COORDS_GENERATED, COORDS_UV, EXTEND_CLIP, EXTEND_EXTEND, EXTEND_REPEAT, INPUT_NORMAL,
                          INPUT_POSITION, INTERP_CLOSEST, INTERP_LINEAR, MATH_OPERATIONS, NORMAL_MAP_TANGENT,
                          OP_BUMP, OP_COMBINE, OP_CONST, OP_INPUT, OP_MATH, OP_NORMAL_MAP, OP_UV, Programs)
from tracer.surface import COLUMN, SURFACE_WIDTH, surface_table
from tracer.textures import sample_textures

RNG = np.random.default_rng(7)


def plane_mesh(uvs=None, tangents=None):
    """Two triangles of the unit square in z = 0 (normals +Z), UVs = (x, y) unless given."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    triangles = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    if uvs is None:
        uvs = vertices[triangles][:, :, :2]
    return Mesh(vertices, triangles, np.tile([0, 0, 1], (2, 3, 1)), np.zeros(2), uvs=uvs,
                generated=vertices[triangles], tangents=tangents, tangent_uv=None if tangents is None else [0])


def hits(count, mesh):
    """Random points on the plane mesh, seen from straight above."""
    triangle = RNG.integers(0, 2, count).astype(np.int32)
    weights = RNG.random((count, 3)).astype(np.float32)
    weights /= weights.sum(axis=1, keepdims=True)
    corners = mesh.vertices[mesh.triangles[triangle]]
    position = np.einsum("nc,ncd->nd", weights, corners).astype(np.float32)
    up = np.tile(np.float32([0, 0, 1]), (count, 1))
    return dict(material=np.zeros(count, np.int32), triangle=triangle, weights=weights, position=position,
                normal=up, geometric=up, wo=up, front=np.ones(count, bool),
                footprint=np.full(count, 1e-3, np.float32))


def run(scene, hit, channels=programs.ALL_CHANNELS):
    surface = np.take(surface_table(scene.materials), hit["material"], axis=0)
    programs.evaluate(programs.tables(scene), hit["material"], hit["triangle"], hit["weights"], hit["position"],
                      hit["normal"], hit["geometric"], hit["wo"], hit["front"], hit["footprint"], surface, channels)
    return surface


def channel(surface, name):
    return surface[:, COLUMN[name]:COLUMN[name] + programs.WIDTH[name]]


def interpolated_uv(mesh, hit):
    corners = mesh.uvs[0][hit["triangle"]]
    w = hit["weights"]
    return ((w[:, 0, None] * corners[:, 0] + w[:, 1, None] * corners[:, 1]) + w[:, 2, None] * corners[:, 2])


@pytest.mark.parametrize("interpolation", [INTERP_LINEAR, INTERP_CLOSEST])
@pytest.mark.parametrize("extension", [EXTEND_REPEAT, EXTEND_EXTEND, EXTEND_CLIP])
@pytest.mark.parametrize("srgb", [False, True])
def test_image_lookups_match_textures_py_exactly(interpolation, extension, srgb):
    image = RNG.random((5, 7, 4)).astype(np.float32) * 1.5
    textures = Textures.build([image_texture(image, interpolation=interpolation, extension=extension, srgb=srgb)])
    uvs = (RNG.random((2, 3, 2)) * 4 - 1.5).astype(np.float32)     # outside [0, 1] too
    mesh = plane_mesh(uvs)
    rows = [material_row(diffuse_color=(1, 1, 1))]
    scene = Scene(mesh, Materials.make(rows), Camera(), textures=textures,
                  programs=programs.texture_programs(rows, textures, {0: (0, ["diffuse_color"])}))
    hit = hits(3000, mesh)
    expected = sample_textures(textures, np.zeros(3000, np.int32), interpolated_uv(mesh, hit),
                               np.zeros((3000, 3), np.float32))[:, :3]
    np.testing.assert_allclose(channel(run(scene, hit), "diffuse_color"), expected, atol=2e-6, rtol=0)


def test_checker_with_mapping_matches_textures_py():
    mapping = np.array([[2, 0.5, 0, 0.1], [0, 3, 0, -0.2], [0, 0, 1, 0.3]], np.float32)
    textures = Textures.build([checker_texture((0.9, 0.2, 0.1), (0.1, 0.3, 0.8), scale=3.0,
                                               coordinates=COORDS_GENERATED, mapping=mapping)])
    mesh = plane_mesh()
    rows = [material_row(diffuse_color=(1, 1, 1), emission=(2, 2, 2))]
    scene = Scene(mesh, Materials.make(rows), Camera(), textures=textures,
                  programs=programs.texture_programs(rows, textures, {0: (0, ["diffuse_color", "emission"])}))
    hit = hits(3000, mesh)
    generated = np.einsum("nc,ncd->nd", hit["weights"], mesh.generated[hit["triangle"]]).astype(np.float32)
    expected = sample_textures(textures, np.zeros(3000, np.int32), np.zeros((3000, 2), np.float32), generated)[:, :3]
    surface = run(scene, hit)
    # the mapping runs in float32 in the program (float64 in textures.py): a point on a checker edge may flip
    mismatched = np.any(np.abs(channel(surface, "diffuse_color") - expected) > 1e-6, axis=1)
    assert mismatched.mean() < 0.002
    np.testing.assert_allclose(channel(surface, "emission")[~mismatched], 2 * expected[~mismatched], atol=1e-6)


@pytest.mark.parametrize("operation", MATH_OPERATIONS)
def test_fold_is_the_per_hit_code(operation):
    # folding (the add-on's constant subtrees) and a program computing the same operation per hit agree
    values = RNG.normal(size=(3, 4)).astype(np.float32) * 2
    folded = programs.fold(OP_MATH, list(values), math_param(operation, 4))
    builder = ProgramBuilder(1)
    program = builder.program(0)
    registers = [program.const(value) for value in values]
    result = program.emit(OP_MATH, *registers, param=math_param(operation, 3))
    program.store(result, "diffuse_color")
    mesh = plane_mesh()
    scene = Scene(mesh, Materials.make([material_row()]), Camera(), programs=builder.build())
    per_hit = channel(run(scene, hits(4, mesh)), "diffuse_color")
    np.testing.assert_allclose(per_hit, np.tile(folded[:3], (4, 1)), rtol=1e-6, atol=1e-6)
    assert np.all(np.isfinite(folded))


def test_math_operations_follow_cycles():
    def math(name, a, b=0.0, c=0.0):
        return float(programs.fold(OP_MATH, [[a] * 4, [b] * 4, [c] * 4], math_param(name))[0])
    assert math("DIVIDE", 1, 0) == 0                      # safe_divide
    assert math("POWER", -2, 0.5) == 0 and math("POWER", -2, 3) == -8
    assert math("MODULO", -3, 2) == -1                    # fmodf: the sign of a
    assert math("FLOORED_MODULO", -3, 2) == 1
    assert math("WRAP", 5.5, 2, 1) == pytest.approx(1.5)
    assert math("PINGPONG", 3, 2) == pytest.approx(1)
    assert math("COMPARE", 1, 1.05, 0.1) == 1 and math("COMPARE", 1, 1.2, 0.1) == 0
    assert math("SMOOTH_MIN", 1, 1, 1) == pytest.approx(1 - 1 / 6)
    assert math("SIGN", 0) == 0 and math("SIGN", -3) == -1
    assert math("LOGARITHM", 8, 2) == pytest.approx(3) and math("LOGARITHM", -1, 2) == 0
    assert math("INVERSE_SQRT", 4) == pytest.approx(0.5) and math("SQRT", -4) == 0
    assert math("ROUND", -1.5) == -1 and math("TRUNC", -1.5) == -1


def test_plain_scene_and_unprogrammed_rows_cost_nothing():
    mesh = plane_mesh()
    scene = Scene(mesh, Materials.make([material_row(diffuse_color=(0.3, 0.2, 0.1))]), Camera())
    tables = programs.tables(scene)
    assert not programs.has_programs(tables)
    hit = hits(10, mesh)
    surface = run(scene, hit)
    np.testing.assert_array_equal(surface, np.take(surface_table(scene.materials), hit["material"], axis=0))


def test_channel_masks_skip_what_is_not_asked_for():
    image = np.full((2, 2, 4), 0.5, np.float32)
    textures = Textures.build([image_texture(image), image_texture(image * 0.5)])
    rows = [material_row(diffuse_color=(1, 1, 1), emission=(1, 1, 1))]
    builder = ProgramBuilder(1)
    program = builder.program(0)
    uv = program.emit(OP_UV, param=0)
    for texture, name in ((0, "diffuse_color"), (1, "emission")):
        program.store(program.emit(programs.OP_IMAGE, a=uv, param=texture), name)
    bits = programs.CHANNEL_BIT
    program.set_masks([bits["diffuse_color"] | bits["emission"], bits["diffuse_color"], bits["diffuse_color"],
                       bits["emission"], bits["emission"]])
    mesh = plane_mesh()
    scene = Scene(mesh, Materials.make(rows), Camera(), textures=textures, programs=builder.build())
    surface = run(scene, hits(5, mesh), channels=bits["emission"])
    np.testing.assert_allclose(channel(surface, "emission"), 0.25)
    np.testing.assert_allclose(channel(surface, "diffuse_color"), 1.0)     # left at the constant


def test_bump_of_a_linear_height_tilts_the_normal_by_its_gradient():
    # height = 0.3 x + 0.1 y on the plane z = 0; Bump with distance 1: the normal of z = h(x, y) is
    # (-0.3, -0.1, 1) normalised, whatever the footprint (the finite differences of a linear height are exact
    # but for float32 positions: a tenth of a 1 mm pixel at 1 m moves heights by 3e-5, known to 1e-7)
    builder = ProgramBuilder(1)
    program = builder.program(0)
    slope = program.const([0.3, 0.1, 0, 0])
    width = program.const([0.1, 0, 0, 0])
    heights = []
    for offset in range(3):
        position = program.emit(OP_INPUT, a=width, param=INPUT_POSITION | offset << 8)
        dot = program.emit(programs.OP_VECTOR_MATH, a=position, b=slope, param=programs.VECTOR_MATH["DOT_PRODUCT"])
        heights.append(program.emit(programs.OP_COMPONENT, a=dot, param=3))
    packed = program.emit(OP_COMBINE, *heights)
    settings = program.const([1.0, 1.0, 0.1, 0])            # strength, distance, filter width
    program.store(program.emit(OP_BUMP, a=packed, b=settings), "normal")
    mesh = plane_mesh()
    scene = Scene(mesh, Materials.make([material_row()]), Camera(), programs=builder.build())
    for footprint in (1e-3, 1e-2):
        hit = hits(50, mesh)
        hit["footprint"][:] = footprint
        expected = np.array([-0.3, -0.1, 1]) / np.linalg.norm([-0.3, -0.1, 1])
        np.testing.assert_allclose(channel(run(scene, hit), "normal"), np.tile(expected, (50, 1)), atol=5e-4)


def test_tangent_space_normal_map():
    # tangent +X (bitangent sign +1) on the plane: colour (0.5 + 0.5 sin a, 0.5, 0.5 + 0.5 cos a) tilts the
    # normal by a towards +X; a flat (0.5, 0.5, 1) map gives the normal back; strength 0 too
    tangents = np.zeros((1, 2, 3, 4), np.float32)
    tangents[..., 0], tangents[..., 3] = 1.0, 1.0
    mesh = plane_mesh(tangents=tangents)
    angle = 0.4
    cases = (([0.5 + 0.5 * np.sin(angle), 0.5, 0.5 + 0.5 * np.cos(angle)], 1.0, [np.sin(angle), 0, np.cos(angle)]),
             ([0.5, 0.5, 1.0], 1.0, [0, 0, 1]), ([0.9, 0.2, 0.6], 0.0, [0, 0, 1]),
             ([0.5, 0.5 + 0.5 * np.sin(angle), 0.5 + 0.5 * np.cos(angle)], 1.0, [0, np.sin(angle), np.cos(angle)]))
    for color, strength, expected in cases:
        builder = ProgramBuilder(1)
        program = builder.program(0)
        normal = program.emit(OP_NORMAL_MAP, a=program.const(color), b=program.const([strength]),
                              param=NORMAL_MAP_TANGENT | 1 << 4)
        program.store(normal, "normal")
        scene = Scene(mesh, Materials.make([material_row()]), Camera(), programs=builder.build())
        np.testing.assert_allclose(channel(run(scene, hits(8, mesh)), "normal"), np.tile(expected, (8, 1)), atol=1e-6)


def test_programs_round_trip_through_a_scene_file(tmp_path):
    image = RNG.random((3, 3, 4)).astype(np.float32)
    textures = Textures.build([image_texture(image)])
    rows = [material_row(diffuse_color=(1, 0.5, 1))]
    mesh = plane_mesh()
    scene = Scene(mesh, Materials.make(rows), Camera(), textures=textures,
                  programs=programs.texture_programs(rows, textures, {0: (0, ["diffuse_color"])}))
    scene.save(tmp_path / "scene.npz")
    loaded = Scene.load(tmp_path / "scene.npz")
    for name in ("material_program", "instructions", "constants"):
        np.testing.assert_array_equal(getattr(loaded.programs, name), getattr(scene.programs, name))
    hit = hits(20, mesh)
    np.testing.assert_array_equal(run(loaded, hit), run(scene, hit))
    with np.load(tmp_path / "scene.npz", allow_pickle=False) as archive:
        assert all(archive[key].dtype != object for key in archive.files)


def test_malformed_programs_are_refused():
    mesh = plane_mesh()
    with pytest.raises(SceneError, match="register"):
        Programs(material_program=[0], start=[0], count=[1], channels=[0], registers=[1],
                 instructions=[[OP_MATH, 1, 0, 5, -1, -1, -1, 0]])
    with pytest.raises(SceneError, match="constant"):
        Programs(material_program=[0], start=[0], count=[1], channels=[0], registers=[1],
                 instructions=[[OP_CONST, 1, 0, -1, -1, -1, -1, 3]])
    builder = ProgramBuilder(1)
    program = builder.program(0)
    program.store(program.emit(OP_UV, param=2), "diffuse_color")        # the mesh has one UV map
    with pytest.raises(SceneError, match="UV map"):
        Scene(mesh, Materials.make([material_row()]), Camera(), programs=builder.build())
    builder = ProgramBuilder(1)
    program = builder.program(0)
    program.store(program.emit(programs.OP_IMAGE, a=program.emit(OP_UV), param=0), "diffuse_color")
    with pytest.raises(SceneError, match="image"):
        Scene(mesh, Materials.make([material_row()]), Camera(), programs=builder.build())


def test_surface_width_is_what_programs_store_into():
    assert max(COLUMN[name] + width for name, width in programs.WIDTH.items()) == SURFACE_WIDTH
