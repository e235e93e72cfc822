"""Materials driven by node programs, rendered by Whitted and by Cycles: a normal-mapped glossy plane's
highlight, and a material built the way Blender's glTF importer builds one (base colour texture x factor
through Mix, metallic and roughness from Separate Color of one texture, transmission from a texture's red,
a normal map), on textures made here and saved as PNG (nothing downloaded). Compared as `make compare`
does (scene-linear EXR, clipped and sRGB-encoded, FLIP LDR); images of failures go to out/test-artifacts/.
"""
import math
import pathlib
import sys

import numpy as np
import pytest

import blender_versions

REPO = pathlib.Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "out" / "test-artifacts"
sys.path.insert(0, str(REPO / "scripts" / "compare"))


def save_png(bpy, name, rgba, folder, space):
    """A PNG of rgba (h, w, 4) rows top-down in [0, 1], loaded back as the glTF importer would load it."""
    height, width = rgba.shape[:2]
    image = bpy.data.images.new(name + "-generated", width, height, alpha=True)
    image.pixels.foreach_set(np.ascontiguousarray(rgba[::-1], np.float32).ravel())
    path = folder / f"{name}.png"
    image.filepath_raw = str(path)
    image.file_format = "PNG"
    image.save()
    bpy.data.images.remove(image)
    loaded = bpy.data.images.load(str(path))
    loaded.colorspace_settings.name = space
    return loaded


def bumps(size, waves=(3, 2), tilt=0.45):
    """Tangent-space normal map texels (h, w, 4) of sine bumps."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    nx = tilt * np.cos(2 * math.pi * waves[0] * x)
    ny = tilt * 0.8 * np.cos(2 * math.pi * waves[1] * y)
    normal = np.stack([nx, ny, np.ones_like(nx)], axis=2)
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    return np.concatenate([normal * 0.5 + 0.5, np.ones((size, size, 1))], axis=2)


def render_three(bpy, scene, folder, name, reference_samples=1024, low_samples=64):
    import engines
    images = {}
    for label, use in (("reference", lambda: engines.use_cycles(scene, reference_samples, seed=0)),
                       ("cycles64", lambda: engines.use_cycles(scene, low_samples, seed=1)),
                       ("whitted", lambda: engines.use_whitted(scene))):
        use()
        engines.render_exr(bpy, scene, folder / f"{name}-{label}.exr")
        images[label] = engines.read_exr(folder / f"{name}-{label}.exr")
    return images


def write_strip(name, images, labels):
    # make compare's report by its path: the bench's report.py (tests/addon/test_bench_smoke) may hold the name
    import importlib.util
    spec = importlib.util.spec_from_file_location("compare_report", REPO / "scripts" / "compare" / "report.py")
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    report.write_strip(images, labels, path)
    return path


def test_normal_mapped_highlight_matches_cycles(whitted, tmp_path):
    # A glossy metal plane (roughness 0.25) whose normal map tilts it in sine waves, under a point light:
    # the highlight breaks into bands where the mapped normals face the light. Measured: FLIP against
    # Cycles 1024 0.0068 (Cycles 64: 0.0038), brightness within 0.7 %; with the normal map's program removed
    # the highlight is one blob, FLIP 0.265.
    import bpy
    import engines
    import metrics
    import scenes

    scene = scenes._new_scene(64, 64)

    def build(nodes, links):
        principled = nodes.new("ShaderNodeBsdfPrincipled")
        principled.inputs["Base Color"].default_value = (0.9, 0.85, 0.8, 1)
        principled.inputs["Metallic"].default_value = 1.0
        principled.inputs["Roughness"].default_value = 0.25
        texture = nodes.new("ShaderNodeTexImage")
        texture.image = save_png(bpy, "Bumps", bumps(64), tmp_path, "Non-Color")
        normal_map = nodes.new("ShaderNodeNormalMap")
        links.new(texture.outputs["Color"], normal_map.inputs["Color"])
        links.new(normal_map.outputs["Normal"], principled.inputs["Normal"])
        return principled

    scenes.floor(scenes._material("Rippled", build), size=4.0)
    scenes.light(scene, "POINT", (0.4, 0.6, 1.6), 60.0)
    scenes.world_color(scene, (0.02, 0.02, 0.02))
    scenes.camera(scene, (0, -2.6, 2.2), (0, 0.1, 0), lens=35.0)
    images = render_three(bpy, scene, tmp_path, "normal-map")
    flip_whitted = metrics.flip(images["reference"], images["whitted"])[0]
    flip_low = metrics.flip(images["reference"], images["cycles64"])[0]
    # the same without the normal map (the Principled's Normal input unlinked)
    material = bpy.data.materials["Rippled"]
    principled = material.node_tree.nodes["Principled BSDF"]
    material.node_tree.links.remove(principled.inputs["Normal"].links[0])
    engines.use_whitted(scene)
    engines.render_exr(bpy, scene, tmp_path / "flat.exr")
    flip_flat = metrics.flip(images["reference"], engines.read_exr(tmp_path / "flat.exr"))[0]
    brightness = metrics.mean_ratio(images["reference"], images["whitted"])
    print(f"normal map: FLIP Whitted {flip_whitted:.4f}, Cycles 64 {flip_low:.4f}, without the normal map "
          f"{flip_flat:.4f}; brightness Whitted / Cycles {brightness:.3f}")
    if flip_whitted > 0.012 or abs(brightness - 1) > 0.02 or flip_flat < 10 * flip_whitted:
        path = write_strip("normal-map", [images["whitted"], images["reference"], images["cycles64"]],
                           ["Whitted", "Cycles 1024", "Cycles 64"])
        pytest.fail(f"FLIP Whitted {flip_whitted:.4f} (allowed 0.012; Cycles 64 {flip_low:.4f}), without the normal "
                    f"map {flip_flat:.4f}, brightness {brightness:.3f}; {path}")


@pytest.mark.parametrize("radius", [0.0, 0.15])
def test_a_point_lamp_glows_through_frosted_glass_as_in_cycles(whitted, tmp_path, radius):
    # A slab of rough glass (roughness 0.35) with a point lamp behind it: the light reaches the camera only
    # through the refraction lobes of both faces. Radius 0: towards a lamp no refracted ray can find;
    # measured (Blender 5.0) FLIP against Cycles 4096 0.0420 (Cycles 64: 0.0462), brightness 1.012; before
    # the tracer evaluated the rough refraction lobe towards lamps, the slab was dark where Cycles glows:
    # brightness 0.18, FLIP 0.153. Radius 0.15: shadow rays through the lobe and the refracted rays that hit
    # the lamp, weighed against each other; measured FLIP 0.0400 (Cycles 64: 0.0439), brightness 1.011; with
    # the refracted rays alone (before the shadow rays) as bright, grainier: 0.0597.
    import bpy
    import metrics
    import scenes

    scene = scenes._new_scene(64, 48)
    scenes.floor(scenes.diffuse("Grey", (0.5, 0.5, 0.5)), size=10.0)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0.8))
    slab = scenes._active("Frosted Slab", scenes.glass("Frosted", roughness=0.35))
    slab.scale = (1.6, 0.12, 1.2)
    scenes.light(scene, "POINT", (0.3, 1.2, 1.1), 40.0, shadow_soft_size=radius)
    scenes.world_color(scene, (0.03, 0.03, 0.04))
    scenes.camera(scene, (0.4, -4.0, 1.2), (0, 0, 0.8), lens=45.0)
    images = render_three(bpy, scene, tmp_path, "frosted-lamp", reference_samples=4096)
    flip_whitted = metrics.flip(images["reference"], images["whitted"])[0]
    flip_low = metrics.flip(images["reference"], images["cycles64"])[0]
    brightness = metrics.mean_ratio(images["reference"], images["whitted"])
    print(f"frosted glass and a point lamp: FLIP Whitted {flip_whitted:.4f}, Cycles 64 {flip_low:.4f}; "
          f"brightness Whitted / Cycles {brightness:.3f}")
    if flip_whitted > 0.05 or abs(brightness - 1) > 0.04:
        path = write_strip("frosted-lamp", [images["whitted"], images["reference"], images["cycles64"]],
                           ["Whitted", "Cycles 4096", "Cycles 64"])
        pytest.fail(f"FLIP Whitted {flip_whitted:.4f} (allowed 0.05; Cycles 64 {flip_low:.4f}), brightness "
                    f"{brightness:.3f}; {path}")


def gltf_material(bpy, folder):
    """A material as Blender's glTF importer builds one from a metallic-roughness glTF material with base colour,
    metallic-roughness, transmission and normal textures and factors."""
    size = 64
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    base = np.stack([0.35 + 0.55 * (np.floor(x * 4) % 2), 0.3 + 0.5 * y, 0.25 + 0.6 * (np.floor(y * 4) % 2),
                     np.ones_like(x)], axis=2)
    band = np.floor(y * 3) % 3                  # three bands: dielectric, metal, glass
    # roughness 0.16-0.64 across, but the glass band smooth: rough refraction is the lead's (issue 21)
    rough_metal = np.stack([np.zeros_like(x), np.where(band == 2, 0.0, 0.2 + 0.6 * x), (band == 1).astype(float),
                            np.ones_like(x)], axis=2)
    transmission = np.stack([(band == 2).astype(float)] * 3 + [np.ones_like(x)], axis=2)
    material = bpy.data.materials.new("Imported")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    principled = nodes["Principled BSDF"]

    def image_node(name, pixels, space):
        node = nodes.new("ShaderNodeTexImage")
        node.image = save_png(bpy, name, pixels, folder, space)
        return node

    # base colour texture x baseColorFactor: a Mix node (Multiply, factor 1)
    base_node = image_node("BaseColor", base, "sRGB")
    factor = nodes.new("ShaderNodeMix")
    factor.data_type, factor.blend_type = "RGBA", "MULTIPLY"
    inputs = {socket.identifier: socket for socket in factor.inputs}
    inputs["Factor_Float"].default_value = 1.0
    inputs["B_Color"].default_value = (0.95, 0.9, 0.85, 1)
    links.new(base_node.outputs["Color"], inputs["A_Color"])
    links.new(next(s for s in factor.outputs if s.identifier == "Result_Color"), principled.inputs["Base Color"])
    # metallic (blue) and roughness (green x roughnessFactor) from one texture through Separate Color
    metal_node = image_node("MetallicRoughness", rough_metal, "Non-Color")
    separate = nodes.new("ShaderNodeSeparateColor")
    links.new(metal_node.outputs["Color"], separate.inputs["Color"])
    roughness = nodes.new("ShaderNodeMath")
    roughness.operation = "MULTIPLY"
    roughness.inputs[1].default_value = 0.8
    links.new(separate.outputs["Green"], roughness.inputs[0])
    links.new(roughness.outputs[0], principled.inputs["Roughness"])
    links.new(separate.outputs["Blue"], principled.inputs["Metallic"])
    # KHR_materials_transmission: the texture's red x transmissionFactor
    transmission_node = image_node("Transmission", transmission, "Non-Color")
    separate_t = nodes.new("ShaderNodeSeparateColor")
    links.new(transmission_node.outputs["Color"], separate_t.inputs["Color"])
    weight = nodes.new("ShaderNodeMath")
    weight.operation = "MULTIPLY"
    weight.inputs[1].default_value = 1.0
    links.new(separate_t.outputs["Red"], weight.inputs[0])
    links.new(weight.outputs[0], principled.inputs["Transmission Weight"])
    # the normal texture through a tangent-space Normal Map on the UV map
    normal_node = image_node("Normal", bumps(size, waves=(4, 3), tilt=0.3), "Non-Color")
    normal_map = nodes.new("ShaderNodeNormalMap")
    normal_map.uv_map = "UVMap"
    normal_map.inputs["Strength"].default_value = 1.0
    links.new(normal_node.outputs["Color"], normal_map.inputs["Color"])
    links.new(normal_map.outputs["Normal"], principled.inputs["Normal"])
    return material


class GltfRenders:
    """The glTF-style scene's renders, made once per session: the material as built, and variants without
    its transmission and normal map (what the remaining difference comes from)."""

    def __init__(self, folder):
        self.folder = folder
        self.results = {}

    def get(self, variant):
        if variant not in self.results:
            import bpy
            import metrics
            import scenes

            scene = scenes._new_scene(96, 64)
            material = gltf_material(bpy, self.folder)
            principled = material.node_tree.nodes["Principled BSDF"]
            for socket in {"full": (), "opaque": ("Transmission Weight",),
                           "opaque_unmapped": ("Transmission Weight", "Normal")}[variant]:
                material.node_tree.links.remove(principled.inputs[socket].links[0])
            scenes.floor(scenes.checker(), size=12.0)
            scenes.uv_sphere("Ball", (-0.7, 0, 0.8), 0.8, material)
            bpy.ops.mesh.primitive_cube_add(size=1.1, location=(0.9, 0.3, 0.55), rotation=(0, 0, 0.5))
            scenes._active("Box", material)
            scenes.light(scene, "SUN", (3, -4, 6), 3.0, target=(0, 0, 0))
            scenes.world_color(scene, (0.35, 0.4, 0.5))
            scenes.camera(scene, (0, -4.5, 2.2), (0, 0, 0.6), lens=40.0)
            images = render_three(bpy, scene, self.folder, f"gltf-{variant}")
            images["flip_whitted"] = metrics.flip(images["reference"], images["whitted"])[0]
            images["flip_low"] = metrics.flip(images["reference"], images["cycles64"])[0]
            images["brightness"] = metrics.mean_ratio(images["reference"], images["whitted"])
            print(f"glTF-style material ({variant}): FLIP Whitted {images['flip_whitted']:.4f}, Cycles 64 "
                  f"{images['flip_low']:.4f} (against Cycles 1024); brightness Whitted / Cycles "
                  f"{images['brightness']:.3f}")
            self.results[variant] = images
        return self.results[variant]


@pytest.fixture(scope="module")
def gltf_renders(whitted, tmp_path_factory):
    return GltfRenders(tmp_path_factory.mktemp("gltf"))


# measured FLIP against Cycles 1024 with margin (Blender 5.0): the material as built 0.0138 (Cycles 64: 0.0156),
# without its transmission 0.0134 (0.0148), without transmission and normal map 0.0135 (0.0136); a plain
# constant Principled in the same scene 0.0128 (0.0115). Before the refraction took sqrt(Base Color) and the
# reflection Specular Tint (as Cycles' Principled), the material as built was 0.026 (its glass too dark and its
# reflections tinted); before the bump shadowing term the opaque variant was 0.021, and 0.028 on Blender 4.2
LIMITS = {"full": 0.018, "opaque": 0.018, "opaque_unmapped": 0.018}


@pytest.mark.parametrize("variant", sorted(LIMITS))
def test_gltf_imported_kind_of_material_is_close_to_cycles(gltf_renders, variant):
    images = gltf_renders.get(variant)
    if images["flip_whitted"] > LIMITS[variant] or abs(images["brightness"] - 1) > 0.03:
        path = write_strip(f"gltf-{variant}", [images["whitted"], images["reference"], images["cycles64"]],
                           ["Whitted", "Cycles 1024", "Cycles 64"])
        pytest.fail(f"FLIP Whitted {images['flip_whitted']:.4f} (allowed {LIMITS[variant]}), Cycles 64 "
                    f"{images['flip_low']:.4f}, brightness {images['brightness']:.3f}; images: {path}")


# At this small size the floor's anti-aliasing alone keeps even a plain Principled above Cycles 64 with the
# Cycles of Blender 4.2 and 5.3 (Cycles 64 0.0133-0.0134 there, 0.0156 with 5.0): strict xfail on those two,
# with the numbers, so that it fails once it holds. make compare's gltf_imported_glass is the scene made for
# the target, at 480 x 270.
@pytest.mark.xfail(blender_versions.VERSION[:2] in ((4, 2), (5, 3)), strict=True,
                   reason="measured FLIP Whitted 0.0140 vs Cycles 64 0.0134 (4.2), 0.0137 vs 0.0133 (5.3); without "
                          "the transmission 0.0140 / 0.0137 vs 0.0129: the floor's anti-aliasing at 96 x 64")
def test_gltf_imported_kind_of_material_is_closer_to_cycles_than_cycles_64(gltf_renders):
    images = gltf_renders.get("full")
    assert images["flip_whitted"] <= images["flip_low"]


def test_what_the_gltf_importer_builds_exports_with_no_fallback(whitted, tmp_path):
    # make compare's gltf_imported_glass: a .gltf with transmission, IOR, volume, metallic-roughness and normal
    # textures, read by Blender's own importer. Every node it makes is one Whitted compiles: no warning, and
    # the numbers the materials carry are the glTF file's
    import importlib

    import bpy
    import scenes

    export = importlib.import_module(whitted.__name__ + ".addon.export")
    scenes.build("gltf_imported_glass", 96, 54, tmp_path)
    imported = {material.name: sorted({node.bl_idname for node in material.node_tree.nodes})
                for material in bpy.data.materials if material.name != "Floor Checker"}
    # what the importer built (Blender's importer, not this project's code)
    assert "ShaderNodeVolumeAbsorption" in imported["Absorbing Glass"]
    assert "ShaderNodeNormalMap" in imported["Absorbing Glass"] and "ShaderNodeNormalMap" in imported["Crate"]
    assert "ShaderNodeSeparateColor" in imported["Glass On Chrome"] and "ShaderNodeMix" in imported["Crate"]
    messages = []
    exported = export.export_scene(bpy.context.evaluated_depsgraph_get(), lambda level, message: messages.append(
        (level, message)))
    assert [message for level, message in messages if level == "WARNING"] == [], imported
    materials = exported.materials
    row = {name: index for index, name in enumerate(materials.names)}
    # KHR_materials_volume: attenuationColor (0.35, 0.65, 0.9) at attenuationDistance 0.7 m
    np.testing.assert_allclose(materials.absorption[row["Absorbing Glass"]], np.array([0.65, 0.35, 0.1]) / 0.7,
                               rtol=1e-5)
    np.testing.assert_allclose(materials.ior[row["Absorbing Glass"]], 1.45, rtol=1e-6)
    # Principled's refraction takes sqrt(Base Color), its reflection Specular Tint (white)
    np.testing.assert_allclose(materials.transmission_color[row["Frosted Amber"]], np.sqrt([0.95, 0.7, 0.45]),
                               rtol=1e-5)
    np.testing.assert_allclose(materials.glass_reflection_color[row["Frosted Amber"]], 1.0)
