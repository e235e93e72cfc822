"""Inspect Pixel through the installed extension: bpy.ops.whitted.trace_pixel on the demo scene (a glass and a
mirror sphere over a checkerboard) builds the ray tree as curves and a text, replaces it when run again, and
changes nothing else in the file."""
import importlib
import pathlib
import sys

import bpy
import mathutils
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view

import blender_versions  # noqa: F401 - puts scripts/compare (blender_env) on sys.path for demo_scene
from test_engine import render_passes

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "scripts"))
import demo_scene  # noqa: E402

WIDTH, HEIGHT = 96, 54


@pytest.fixture
def inspect(whitted):
    return importlib.import_module(whitted.__name__ + ".addon.inspect")


@pytest.fixture
def demo(whitted):
    scene = demo_scene.build(width=WIDTH, height=HEIGHT, samples=1)
    scene.whitted.adaptive_threshold = 0.0
    bpy.context.view_layer.update()
    return scene


def pixel_of(scene, name, offset=(0, 0, 0)):
    """The pixel (x from the left, y from the top) the point offset from an object's origin is seen in."""
    point = bpy.data.objects[name].matrix_world.translation + mathutils.Vector(offset)
    u, v, _ = world_to_camera_view(scene, scene.camera, point)
    return int(u * WIDTH), HEIGHT - 1 - int(v * HEIGHT)


def expected_tree(whitted, scene, x, y, sample=None):
    """The tree the operator should draw, traced here from the scene the Whitted export makes (before the
    operator runs: its curves, once there, are part of what an export sees)."""
    export = importlib.import_module(whitted.__name__ + ".addon.export")
    properties = importlib.import_module(whitted.__name__ + ".addon.properties")
    tracer_scene = export.export_scene(bpy.context.evaluated_depsgraph_get(), lambda level, message: None)
    settings = properties.settings_from_scene(scene, bpy.context.view_layer)
    raytree = importlib.import_module(whitted.__name__ + ".tracer.raytree")
    return raytree.PixelTracer(tracer_scene, settings).trace(x, y, sample)


def ours(inspect):
    """Every datablock carrying the inspector's tag, by kind."""
    return {name: sorted(block.name for block in getattr(bpy.data, name) if block.get(inspect.TAG) is not None)
            for name in ("objects", "curves", "materials", "collections", "texts")}


def snapshot(inspect):
    """What a user's file holds, without the inspector's own datablocks: every datablock of the kinds a scene
    has, each object's transform, data, materials and collections, the scene's collection tree and settings."""
    state = {}
    for name in ("objects", "meshes", "curves", "materials", "collections", "texts", "lights", "cameras", "worlds",
                 "images", "node_groups", "scenes"):
        state[name] = sorted(block.name for block in getattr(bpy.data, name) if block.get(inspect.TAG) is None)
    state["object details"] = sorted(
        (obj.name, obj.type, obj.data.name if obj.data else None, tuple(round(c, 6) for c in obj.matrix_world.col[3]),
         tuple(slot.material.name for slot in obj.material_slots if slot.material),
         tuple(sorted(c.name for c in obj.users_collection)), obj.hide_render, obj.hide_get())
        for obj in bpy.data.objects if obj.get(inspect.TAG) is None)
    state["materials nodes"] = sorted((m.name, len(m.node_tree.nodes) if m.node_tree else 0)
                                      for m in bpy.data.materials if m.get(inspect.TAG) is None)
    scene = bpy.context.scene
    state["scene collection"] = sorted(c.name for c in scene.collection.children if c.get(inspect.TAG) is None)
    state["scene objects"] = sorted(obj.name for obj in scene.collection.objects)
    state["settings"] = {name: getattr(scene.whitted, name) for name in scene.whitted.bl_rna.properties.keys()
                         if name != "rna_type"}
    state["render"] = (scene.render.engine, scene.render.resolution_x, scene.render.resolution_y, scene.camera.name)
    return state


def test_trace_pixel_draws_the_tree_as_curves_and_writes_it_as_text(whitted, inspect, demo):
    x, y = pixel_of(demo, "Glass Sphere")
    expected = expected_tree(whitted, demo, x, y)
    assert bpy.ops.whitted.trace_pixel(x=x, y=y) == {"FINISHED"}
    collection = bpy.data.collections[inspect.COLLECTION]
    assert collection.name in demo.collection.children and collection.hide_render
    drawn = [node for node in expected.nodes if node["kind"] not in ("world", "probe")]
    assert len(collection.objects) == len(drawn) == len(ours(inspect)["curves"])
    objects = {obj[inspect.TAG]: obj for obj in collection.objects}
    assert sorted(objects) == [node["id"] for node in drawn]
    for node in drawn:
        obj = objects[node["id"]]
        assert obj.type == "CURVE" and obj["kind"] == node["kind"] and obj.hide_render
        (spline,) = obj.data.splines
        assert spline.type == "POLY" and len(spline.points) == 2
        np.testing.assert_allclose(spline.points[0].co[:3], node["origin"], atol=1e-5)
        if node["kind"] not in ("shadow", "emitter") and node["hit"] is not None:
            np.testing.assert_allclose(spline.points[1].co[:3], node["hit"], atol=1e-5)
        assert obj.material_slots[0].material.name == f"{inspect.COLLECTION}: {node['kind']}"
    # the glass splits the camera ray: the refraction (0.96 of it) drawn thicker than the reflection (0.04)
    root = expected.root
    assert root["material"] == "Glass" and root["eta"] == pytest.approx(1.5, rel=1e-6)
    reflection, refraction = ([child for child in expected.children(root) if child["kind"] == kind][0]
                              for kind in ("reflection", "refraction"))
    assert objects[0].data.bevel_depth > objects[refraction["id"]].data.bevel_depth > \
        objects[reflection["id"]].data.bevel_depth > 0
    # one material per kind drawn, each its own colour (in the viewport and in renders)
    materials = [bpy.data.materials[name] for name in ours(inspect)["materials"]]
    assert sorted(m[inspect.TAG] for m in materials) == sorted({node["kind"] for node in drawn})
    assert len({tuple(m.diffuse_color) for m in materials}) == len(materials)
    # the text: the tree (the objects named, which the exported scene does not know) and the table
    text = bpy.data.texts[inspect.TEXT].as_string()
    lines = text.splitlines()
    assert lines[0] == expected.text().splitlines()[0]
    assert "hit 'Glass Sphere' [Glass]" in lines[2]
    table = text.split("\n\n")[1].splitlines()
    assert table[0].split()[:3] == ["id", "parent", "kind"] and len(table) == 1 + len(expected.nodes)


def test_thickness_scales_every_tube(whitted, inspect, demo):
    # a picture of the tree from far off needs thicker tubes: Thickness scales them all, the proportions stay
    x, y = pixel_of(demo, "Glass Sphere")

    def radii():
        return {obj[inspect.TAG]: obj.data.bevel_depth for obj in bpy.data.collections[inspect.COLLECTION].objects}

    assert bpy.ops.whitted.trace_pixel(x=x, y=y) == {"FINISHED"}
    default = radii()
    assert bpy.ops.whitted.trace_pixel(x=x, y=y, thickness=2.5) == {"FINISHED"}
    thick = radii()
    assert sorted(thick) == sorted(default)
    for node_id, radius in default.items():
        assert thick[node_id] == pytest.approx(2.5 * radius, rel=1e-6)
    assert bpy.context.window_manager.whitted_inspect.thickness == 1.0


def test_world_rays_are_drawn_on_request_and_the_tree_can_be_rendered(whitted, inspect, demo):
    x, y = pixel_of(demo, "Glass Sphere", offset=(0, 0, -1.3))     # the checkerboard just below the glass
    expected = expected_tree(whitted, demo, x, y)
    assert bpy.ops.whitted.trace_pixel(x=x, y=y, show_world_rays=True, show_shadow_rays=False,
                                       show_in_render=True) == {"FINISHED"}
    assert expected.root["material"] == "Checker"
    collection = bpy.data.collections[inspect.COLLECTION]
    assert not collection.hide_render
    kinds = sorted(obj["kind"] for obj in collection.objects)
    assert kinds == sorted(node["kind"] for node in expected.nodes if node["kind"] not in ("shadow", "emitter"))
    assert "world" in kinds


def test_running_it_again_replaces_the_tree_and_nothing_else_changes(whitted, inspect, demo):
    before = snapshot(inspect)
    glass, mirror = pixel_of(demo, "Glass Sphere"), pixel_of(demo, "Mirror Sphere")
    expected = expected_tree(whitted, demo, mirror[0], mirror[1], sample=0)
    assert bpy.ops.whitted.trace_pixel(x=glass[0], y=glass[1]) == {"FINISHED"}
    first = ours(inspect)
    value = bpy.data.texts[inspect.TEXT].as_string().splitlines()[0]
    assert snapshot(inspect) == before
    assert bpy.ops.whitted.trace_pixel(x=mirror[0], y=mirror[1], sample=0) == {"FINISHED"}
    second = ours(inspect)
    assert second["collections"] == [inspect.COLLECTION] and second["texts"] == [inspect.TEXT]
    assert len(second["objects"]) == len(second["curves"]) == len(
        [node for node in expected.nodes if node["kind"] not in ("world", "probe")])
    assert second != first and expected.root["material"] == "Mirror"
    assert bpy.data.texts[inspect.TEXT].as_string().startswith(expected.text().splitlines()[0])
    assert snapshot(inspect) == before
    # the first pixel again: the same tree (the curves of the last one were removed before the export)
    assert bpy.ops.whitted.trace_pixel(x=glass[0], y=glass[1]) == {"FINISHED"}
    assert bpy.data.texts[inspect.TEXT].as_string().splitlines()[0] == value and ours(inspect) == first
    # Clear takes it all away, and the file is as it was
    assert bpy.ops.whitted.clear_ray_tree() == {"FINISHED"}
    assert all(not names for names in ours(inspect).values())
    assert snapshot(inspect) == before
    assert not [block for block in bpy.data.curves if block.users == 0]


def test_the_sum_over_the_tree_is_the_pixel_blender_renders(whitted, demo, tmp_path):
    # Samples 1, no adaptive supersampling: a pixel is its one camera sample, which the exported scene's tree of
    # sample 0 must add up to (float32 in the EXR)
    image = render_passes(demo, tmp_path)["Combined"]
    for name, offset in [("Glass Sphere", (0, 0, 0)), ("Mirror Sphere", (0, 0, 0)), ("Glass Sphere", (0.3, 0, -1.2)),
                         ("Mirror Sphere", (0, 0, 1.5))]:
        x, y = pixel_of(demo, name, offset)
        tree = expected_tree(whitted, demo, x, y, sample=0)
        np.testing.assert_allclose(tree.value, tree.render_value, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tree.value, image[HEIGHT - 1 - y, x, :3], rtol=1e-5, atol=1e-6)


def test_errors_are_reported_and_leave_the_file_alone(whitted, inspect, demo):
    before = snapshot(inspect)
    with pytest.raises(RuntimeError, match=f"outside the {WIDTH} x {HEIGHT} render"):
        bpy.ops.whitted.trace_pixel(x=WIDTH, y=0)
    with pytest.raises(RuntimeError, match="stratified samples"):
        bpy.ops.whitted.trace_pixel(x=0, y=0, sample=5)
    demo.camera = None
    with pytest.raises(RuntimeError, match="has no camera"):
        bpy.ops.whitted.trace_pixel(x=0, y=0)
    demo.camera = bpy.data.objects["Camera"]
    assert all(not names for names in ours(inspect).values())
    assert snapshot(inspect) == before


def test_a_cropped_border_render_counts_pixels_inside_the_border(whitted, inspect, demo):
    # with Crop to Render Region the render result holds the border only: its pixel (0, 0) is the border's top left
    demo.render.use_border, demo.render.use_crop_to_border = True, True
    demo.render.border_min_x, demo.render.border_max_x = 0.25, 0.75
    demo.render.border_min_y, demo.render.border_max_y = 0.5, 1.0
    expected = expected_tree(whitted, demo, int(0.25 * WIDTH) + 3, 2)
    assert bpy.ops.whitted.trace_pixel(x=3, y=2) == {"FINISHED"}
    assert bpy.data.texts[inspect.TEXT].as_string().splitlines()[0] == expected.text().splitlines()[0]
    with pytest.raises(RuntimeError, match="outside the 48 x 27 render"):
        bpy.ops.whitted.trace_pixel(x=48, y=0)


def test_picking_a_pixel_converts_image_coordinates(inspect):
    # u, v from the bottom left of the image; pixels from the top left
    assert inspect.pixel_from_view(0.0, 0.999, 96, 54) == (0, 0)
    assert inspect.pixel_from_view(0.999, 0.0, 96, 54) == (95, 53)
    assert inspect.pixel_from_view(0.5, 0.5, 96, 54) == (48, 26)
    assert inspect.pixel_from_view(1.0, 0.5, 96, 54) is None and inspect.pixel_from_view(0.5, -0.01, 96, 54) is None


def test_the_panel_is_in_the_image_editor_sidebar(whitted, inspect):
    panel = bpy.types.WHITTED_IMAGE_PT_inspect_pixel
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("IMAGE_EDITOR", "UI", "Whitted")
    assert hasattr(bpy.context.window_manager, "whitted_inspect")
