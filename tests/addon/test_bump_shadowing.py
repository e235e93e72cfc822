"""A normal-mapped surface under grazing light against Cycles, through the installed zip: Cycles softens
the diffuse light of a normal that a Normal Map or Bump moved off the smooth one (its bump shadowing term,
which Blender 4.5 changed; tests/tracer/test_bump_shadowing.py has both formulas) and gives none from behind
the smooth surface."""
import math
import pathlib
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "scripts" / "compare"))

# (tilt of the mapped normal towards the sun, the sun's elevation above the floor), degrees; the last one is
# a sun below the horizon that the tilted normal faces
CASES = [(20, 60), (35, 15), (35, 5), (60, 10), (40, -10)]


def _bumped_floor(tilt, elevation, correction=True):
    """A white diffuse floor whose Normal Map (world space, constant colour) tilts its normal by `tilt`
    towards +X, under a sharp sun `elevation` above the horizon on the +X side, no world light, 4 x 4 px."""
    import bpy
    import scenes

    scene = scenes._new_scene(4, 4)
    material = bpy.data.materials.new("Bumped")
    scenes.blender_env.use_nodes(material)
    material.cycles.use_bump_map_correction = correction
    nodes, links = material.node_tree.nodes, material.node_tree.links
    for node in list(nodes):
        if node.type != "OUTPUT_MATERIAL":
            nodes.remove(node)
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1, 1, 1, 1)
    normal_map = nodes.new("ShaderNodeNormalMap")
    normal_map.space = "WORLD"
    rgb = nodes.new("ShaderNodeRGB")
    t = math.radians(tilt)
    rgb.outputs[0].default_value = (0.5 + 0.5 * math.sin(t), 0.5, 0.5 + 0.5 * math.cos(t), 1)
    links.new(rgb.outputs[0], normal_map.inputs["Color"])
    links.new(normal_map.outputs[0], diffuse.inputs["Normal"])
    links.new(diffuse.outputs[0], nodes["Material Output"].inputs["Surface"])
    scenes.floor(material, size=50.0)
    sun = scenes.light(scene, "SUN", (0, 0, 5), 2.0)
    sun.rotation_euler = (0, math.pi / 2 - math.radians(elevation), 0)
    scenes.world_color(scene, (0, 0, 0))
    camera = scenes.camera(scene, (0, 0, 5), (0, 0, 0))
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 0.5
    return scene


def _cycles_and_whitted(folder, tilt, elevation, correction=True):
    """The floor's mean value rendered by Cycles (16 samples) and by Whitted, and the plain cosine of its
    mapped normal (what it would be without any bump shadowing)."""
    import bpy
    import engines

    scene = _bumped_floor(tilt, elevation, correction)
    engines.use_cycles(scene, 16)
    engines.render_exr(bpy, scene, folder / "cycles.exr")
    engines.use_whitted(scene)
    engines.render_exr(bpy, scene, folder / "whitted.exr")
    reference, image = (engines.read_exr(folder / f"{name}.exr")[..., :3].mean() for name in ("cycles", "whitted"))
    t, e = math.radians(tilt), math.radians(elevation)
    return reference, image, 2.0 / math.pi * max(math.sin(t) * math.cos(e) + math.cos(t) * math.sin(e), 0.0)


@pytest.mark.parametrize("tilt, elevation", CASES)
def test_normal_mapped_diffuse_under_grazing_sun_as_cycles(whitted, tmp_path, tilt, elevation):
    # Measured: Cycles and Whitted agree to 1e-6 (e.g. 35 / 5 degrees: 0.204548 on Blender 4.5 and later, the
    # microfacet term; 0.077091 on 4.2-4.4, whose Cycles has Chiang et al.'s cubic; the plain cosine of the
    # mapped normal would give 0.409); a sun below the horizon gives 0 in both
    reference, image, lambert = _cycles_and_whitted(tmp_path, tilt, elevation)
    print(f"tilt {tilt}, sun {elevation}: Whitted {image:.6f}, Cycles {reference:.6f}, plain cosine {lambert:.6f}")
    assert image == pytest.approx(reference, rel=1e-3, abs=1e-5)
    if elevation > 0:
        assert abs(reference - lambert) > 1e-3 * lambert


@pytest.mark.parametrize("tilt, elevation", [(35, 5), (60, 10), (40, -10)])
def test_bump_map_correction_off_as_cycles(whitted, tmp_path, tilt, elevation):
    # Material > Settings > Surface > Bump Map Correction off: Cycles takes the mapped normal's plain cosine
    # (measured in Blender 4.2 and 5.0), light from below the floor still none
    reference, image, lambert = _cycles_and_whitted(tmp_path, tilt, elevation, correction=False)
    print(f"correction off, tilt {tilt}, sun {elevation}: Whitted {image:.6f}, Cycles {reference:.6f}")
    assert image == pytest.approx(reference, rel=1e-3, abs=1e-5)
    assert image == pytest.approx(lambert if elevation > 0 else 0.0, rel=1e-3, abs=1e-5)
