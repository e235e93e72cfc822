"""addon/materials.py through the installed extension: each supported node -> the expected material row."""
import importlib

import bpy
import numpy as np
import pytest

from blender_versions import use_nodes


@pytest.fixture
def materials(whitted):
    return importlib.import_module(whitted.__name__ + ".addon.materials")


@pytest.fixture
def tracer(whitted):
    return importlib.import_module(whitted.__name__ + ".tracer")


class Reports(list):
    def __call__(self, level, message):
        self.append((level, message))

    def warnings(self):
        return [message for level, message in self if level == "WARNING"]


def new_material(name="Material"):
    """A material with an empty node tree except its Material Output; returns (material, nodes, link)."""
    material = bpy.data.materials.new(name)
    tree = use_nodes(material)
    for node in list(tree.nodes):
        if node.type != "OUTPUT_MATERIAL":
            tree.nodes.remove(node)
    return material, tree.nodes, tree.links.new


def surface(material):
    return material.node_tree.nodes["Material Output"].inputs["Surface"]


def shader(material, kind, **inputs):
    node = material.node_tree.nodes.new(kind)
    for name, value in inputs.items():
        node.inputs[name].default_value = value
    return node


def row_of(materials, tracer, material, reports=None):
    """(tracer.Materials with one row, Textures, reports) for material."""
    reports = Reports() if reports is None else reports
    row, entries = materials.material_row_from_blender(material, reports)
    return tracer.Materials.make([row]), tracer.Textures.build(entries), reports


def compiled_of(materials, material, reports=None):
    """materials.compile_material of material with a fresh texture table."""
    reports = Reports() if reports is None else reports
    return materials.compile_material(material, reports, materials.TextureTable(reports))


def nodes_of(expression):
    """Every Expr reachable from expression."""
    found, stack = {}, [expression]
    while stack:
        node = stack.pop()
        if id(node) not in found:
            found[id(node)] = node
            stack.extend(arg for arg in node.args if arg is not None)
    return list(found.values())


def single(material, kind, **inputs):
    node = shader(material, kind, **inputs)
    material.node_tree.links.new(node.outputs[0], surface(material))
    return node


def assert_row(rows, **expected):
    for name, value in expected.items():
        assert np.allclose(getattr(rows, name)[0], value, atol=1e-5), (name, getattr(rows, name)[0], value)


# -- shaders --------------------------------------------------------------------------------------

def test_no_material_is_default_grey(materials, tracer, fresh_file):
    rows, _, reports = row_of(materials, tracer, None)
    assert_row(rows, diffuse_color=0.8, alpha=1.0, transmission_weight=0, metal_weight=0)
    assert reports == []


def test_principled_dielectric(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfPrincipled", **{"Base Color": (0.5, 0.25, 0.125, 1), "Roughness": 0.0,
                                                     "IOR": 1.45})
    rows, _, reports = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=(0.5, 0.25, 0.125), coat_weight=1.0, coat_ior=1.45, specular_color=1.0,
               roughness=0.0, metal_weight=0.0, transmission_weight=0.0, alpha=1.0, emission=0.0)
    assert reports.warnings() == []


def test_principled_specular_ior_level_adjusts_the_coat_ior(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfPrincipled", **{"IOR": 1.5, "Specular IOR Level": 1.0})
    rows, _, _ = row_of(materials, tracer, material)
    # level 1 doubles the normal-incidence reflectance: F0 0.04 -> 0.08
    f0 = ((rows.coat_ior[0] - 1) / (rows.coat_ior[0] + 1)) ** 2
    assert f0 == pytest.approx(0.08, rel=1e-4)
    single(material, "ShaderNodeBsdfPrincipled", **{"Specular IOR Level": 0.0})
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, coat_weight=0.0)


def test_principled_metallic_and_transmission_split_the_base(materials, tracer, fresh_file):
    material, _, _ = new_material()
    base = (0.9, 0.5, 0.1, 1)
    single(material, "ShaderNodeBsdfPrincipled", **{"Base Color": base, "Metallic": 0.25,
                                                     "Transmission Weight": 0.5, "IOR": 1.33, "Roughness": 0.1})
    rows, _, _ = row_of(materials, tracer, material)
    base = np.array(base[:3])
    # Cycles tints the refraction by sqrt(Base Color) (in and out of a closed object: the colour once) and
    # the glass's reflection by Specular Tint (white by default), not by the base
    assert_row(rows, metal_weight=0.25, metal_color=base, transmission_weight=0.75 * 0.5,
               transmission_color=np.sqrt(base), glass_reflection_color=1.0, ior=1.33,
               diffuse_color=0.75 * 0.5 * base, coat_weight=0.75 * 0.5, coat_ior=1.33, roughness=0.1)
    single(material, "ShaderNodeBsdfPrincipled", **{"Base Color": (1.5, 0.25, -0.5, 1), "Transmission Weight": 1.0,
                                                     "Specular Tint": (1.0, 0.8, 0.6, 1)})
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, transmission_color=(1.0, 0.5, 0.0), glass_reflection_color=(1.0, 0.8, 0.6))


def test_principled_fully_metallic(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfPrincipled", **{"Base Color": (0.95, 0.64, 0.54, 1), "Metallic": 1.0})
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, metal_weight=1.0, metal_color=(0.95, 0.64, 0.54), diffuse_color=0.0, coat_weight=0.0,
               transmission_weight=0.0)


def test_principled_emission_and_alpha(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfPrincipled", **{"Base Color": (0.2, 0.4, 0.6, 1), "Alpha": 0.25,
                                                     "Emission Color": (1, 0.5, 0, 1), "Emission Strength": 4.0})
    rows, _, _ = row_of(materials, tracer, material)
    # the tracer shades alpha x row and passes 1 - alpha through, so the row is not premultiplied
    assert_row(rows, alpha=0.25, diffuse_color=(0.2, 0.4, 0.6), emission=(4, 2, 0))


def test_glass(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfGlass", Color=(0.9, 1.0, 0.8, 1), IOR=1.52, Roughness=0.0)
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, transmission_weight=1.0, transmission_color=(0.9, 1.0, 0.8), ior=1.52, roughness=0.0,
               diffuse_color=0.0, coat_weight=0.0, metal_weight=0.0, glass_reflection_color=(0.9, 1.0, 0.8))


def test_glass_with_an_abbe_number_disperses(materials, tracer, fresh_file):
    material, _, _ = new_material()
    if not hasattr(material, "whitted"):
        pytest.skip("material.whitted is not registered")
    material.whitted.abbe_number = 40.0
    single(material, "ShaderNodeBsdfGlass", IOR=1.5)
    rows, _, _ = row_of(materials, tracer, material)
    assert np.allclose(rows.ior[0], tracer.dispersive_ior(1.5, 40.0))
    assert rows.ior[0, 2] > rows.ior[0, 1] > rows.ior[0, 0]


def test_refraction_is_a_glass_lobe_without_reflection(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfRefraction", Color=(1, 0.5, 1, 1), IOR=1.33)
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, transmission_weight=1.0, transmission_color=(1, 0.5, 1), ior=1.33, glass_reflection=0.0)
    single(material, "ShaderNodeBsdfGlass", IOR=1.33)
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, transmission_weight=1.0, glass_reflection=1.0)


def test_glossy_is_a_mirror(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfGlossy", Color=(0.8, 0.7, 0.6, 1), Roughness=0.0)
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, mirror_color=(0.8, 0.7, 0.6), roughness=0.0, diffuse_color=0.0)


def test_diffuse(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfDiffuse", Color=(0.1, 0.2, 0.3, 1))
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=(0.1, 0.2, 0.3), coat_weight=0.0, mirror_color=0.0)


def test_emission(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeEmission", Color=(1, 0.5, 0.25, 1), Strength=8.0)
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, emission=(8, 4, 2), diffuse_color=0.0)


def test_transparent_passes_its_colour_and_covers_one_minus_its_mean(materials, tracer, fresh_file):
    material, _, _ = new_material()
    single(material, "ShaderNodeBsdfTransparent", Color=(1, 1, 1, 1))
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, alpha=0.0, transparent_color=1.0)
    single(material, "ShaderNodeBsdfTransparent", Color=(0.9, 0.6, 0.0, 1))
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, alpha=0.5, transparent_color=(0.9, 0.6, 0.0))


def test_mix_shader_at_a_quarter(materials, tracer, fresh_file):
    material, _, link = new_material()
    mix = single(material, "ShaderNodeMixShader", Fac=0.25)
    diffuse = shader(material, "ShaderNodeBsdfDiffuse", Color=(1, 0, 0, 1))
    glossy = shader(material, "ShaderNodeBsdfGlossy", Color=(1, 1, 1, 1), Roughness=0.2)
    link(diffuse.outputs[0], mix.inputs[1])
    link(glossy.outputs[0], mix.inputs[2])
    rows, _, _ = row_of(materials, tracer, material)
    # roughness is averaged over the lobes that have one (Diffuse BSDF's is Oren-Nayar, not used)
    assert_row(rows, diffuse_color=(0.75, 0, 0), mirror_color=0.25, roughness=0.2)


def test_mix_with_transparent_sets_alpha(materials, tracer, fresh_file):
    material, _, link = new_material()
    mix = single(material, "ShaderNodeMixShader", Fac=0.6)
    link(shader(material, "ShaderNodeBsdfTransparent").outputs[0], mix.inputs[1])
    link(shader(material, "ShaderNodeBsdfDiffuse", Color=(0, 0.5, 1, 1)).outputs[0], mix.inputs[2])
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, alpha=0.6, diffuse_color=(0, 0.5, 1), transparent_color=0.4)


def test_add_shader(materials, tracer, fresh_file):
    material, _, link = new_material()
    add = single(material, "ShaderNodeAddShader")
    link(shader(material, "ShaderNodeBsdfDiffuse", Color=(0.5, 0.5, 0.5, 1)).outputs[0], add.inputs[0])
    link(shader(material, "ShaderNodeEmission", Color=(1, 1, 1, 1), Strength=2.0).outputs[0], add.inputs[1])
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=0.5, emission=2.0)


def test_nothing_on_surface_is_black(materials, tracer, fresh_file):
    material, _, _ = new_material()
    rows, _, reports = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=0.0, emission=0.0, alpha=1.0)


# -- textures -------------------------------------------------------------------------------------

def byte_image(name, value=128, space="sRGB"):
    image = bpy.data.images.new(name, 2, 2, alpha=True, float_buffer=False)
    image.colorspace_settings.name = space    # first: a generated image is regenerated when it changes
    pixels = np.full((2, 2, 4), value / 255.0, np.float32)
    pixels[:, :, 3] = 1
    pixels[0, 0, :3] = (1.0, 0.0, 0.0)        # bottom-left texel red
    image.pixels.foreach_set(pixels.ravel())
    return image


@pytest.mark.parametrize("space, srgb", [("sRGB", 1), ("Non-Color", 0)])
def test_image_texture_colour_space(materials, tracer, fresh_file, space, srgb):
    """Byte texels are exported as stored (128 -> 128 / 255); an sRGB image is flagged so that the tracer
    decodes it after interpolation, as Cycles does: the lookup then gives 0.21586, Non-Color 128 / 255."""
    material, _, link = new_material()
    principled = single(material, "ShaderNodeBsdfPrincipled")
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = byte_image("Texture", space=space)
    texture.interpolation, texture.extension = "Closest", "CLIP"
    link(texture.outputs["Color"], principled.inputs["Base Color"])
    rows, textures, reports = row_of(materials, tracer, material)
    assert reports.warnings() == []
    compiled = compiled_of(materials, material)
    # the texture's colour is the base colour per hit: a program of the diffuse colour (not metallic, not
    # transmissive), whose row holds the mean of the linear texels
    assert set(compiled.channels) == {"diffuse_color"}
    linear = (1 + 3 * (0.21586 if srgb else 128 / 255)) / 4, 3 * (0.21586 if srgb else 128 / 255) / 4
    assert_row(rows, diffuse_color=(linear[0], linear[1], linear[1]))
    assert textures.kind.tolist() == [tracer.scene.TEXTURE_IMAGE]
    assert (textures.interpolation[0], textures.extension[0]) == (tracer.scene.INTERP_CLOSEST,
                                                                  tracer.scene.EXTEND_CLIP)
    assert textures.srgb.tolist() == [srgb]
    texels = textures.texels.reshape(2, 2, 4)
    assert np.allclose(texels[0, 0, :3], (1, 0, 0))               # rows bottom-up, as Blender stores them
    assert np.allclose(texels[1, 1, :3], 128 / 255, atol=1e-6)
    looked_up = sample(tracer, textures, [0.75], [0.75])
    assert np.allclose(looked_up[0, :3], 0.21586 if srgb else 128 / 255, atol=1e-5)


def sample(tracer, textures, s, t):
    """RGBA (n, 4) of texture 0 at UV coordinates (s, t), looked up by the tracer."""
    textures_module = importlib.import_module(tracer.__name__ + ".textures")
    uv = np.stack([s, t], axis=1).astype(np.float32)
    return textures_module.sample_textures(textures, np.zeros(len(uv), np.int32), uv,
                                           np.zeros((len(uv), 3), np.float32))


def test_float_image_in_srgb_space_is_exported_encoded(materials, tracer, fresh_file):
    """image.pixels of a float image is scene-linear whatever its colour space; in an sRGB space Cycles still
    interpolates it sRGB-encoded (measured on make compare's sky EXR), so it is exported encoded."""
    material, _, link = new_material()
    diffuse = single(material, "ShaderNodeBsdfDiffuse")
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    image = bpy.data.images.new("Hdr", 2, 1, float_buffer=True)
    image.colorspace_settings.name = "sRGB"
    image.pixels.foreach_set(np.array([1.8, 0.9, 0.45, 1, 0.18, 0.09, 0.045, 1], np.float32))
    texture.image = image
    texture.extension = "EXTEND"
    link(texture.outputs["Color"], diffuse.inputs["Color"])
    _, textures, reports = row_of(materials, tracer, material)
    assert reports.warnings() == []
    assert textures.srgb.tolist() == [1]
    # 1.055 x^(1/2.4) - 0.055, extended above 1
    assert np.allclose(textures.texels[:, 0], [1.29277, 0.46136], atol=1e-5)
    assert np.allclose(textures.texels[:, 3], 1)
    looked_up = sample(tracer, textures, [0.25, 0.5, 0.75], [0.5, 0.5, 0.5])
    assert np.allclose(looked_up[:, 0], [1.8, 0.74279, 0.18], atol=1e-4)     # the linear midpoint is 0.99


def test_float_image_in_linear_space_is_exported_as_it_is(materials, tracer, fresh_file):
    material, _, link = new_material()
    diffuse = single(material, "ShaderNodeBsdfDiffuse")
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    image = bpy.data.images.new("Hdr", 2, 1, float_buffer=True)
    assert image.colorspace_settings.name == "Linear Rec.709"
    pixels = np.array([1.8, 0.9, 0.45, 1, 0.18, 0.09, 0.045, 1], np.float32)
    image.pixels.foreach_set(pixels)
    texture.image = image
    link(texture.outputs["Color"], diffuse.inputs["Color"])
    _, textures, _ = row_of(materials, tracer, material)
    assert textures.srgb.tolist() == [0]
    assert np.allclose(textures.texels, pixels.reshape(2, 4))


def test_unsupported_colour_space_warns_and_takes_the_srgb_path(materials, tracer, fresh_file):
    material, _, link = new_material()
    diffuse = single(material, "ShaderNodeBsdfDiffuse")
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = byte_image("Texture", space="Rec.1886")
    link(texture.outputs["Color"], diffuse.inputs["Color"])
    _, textures, reports = row_of(materials, tracer, material)
    assert len(reports.warnings()) == 1 and "Rec.1886" in reports.warnings()[0]
    assert textures.srgb.tolist() == [1]
    assert np.allclose(textures.texels[3, :3], 128 / 255, atol=1e-6)


def test_mean_colour_of_an_srgb_texture_is_linear(materials, tracer, fresh_file):
    """A programmed channel's row (the estimate per-material set-up uses) holds the mean of the decoded
    texels, not of the stored bytes."""
    material, _, link = new_material()
    transparent = single(material, "ShaderNodeBsdfTransparent")
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = byte_image("Texture")
    link(texture.outputs["Color"], transparent.inputs["Color"])
    rows, _, _ = row_of(materials, tracer, material)
    # three texels of byte 128 (0.21586 linear) and one red (1, 0, 0)
    assert_row(rows, transparent_color=((1 + 3 * 0.21586) / 4, 3 * 0.21586 / 4, 3 * 0.21586 / 4))


def test_textured_base_colour_feeds_metal_transmission_and_diffuse(materials, tracer, fresh_file):
    material, _, link = new_material()
    principled = single(material, "ShaderNodeBsdfPrincipled", Metallic=0.5, **{"Transmission Weight": 0.5})
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = byte_image("Texture")
    link(texture.outputs["Color"], principled.inputs["Base Color"])
    rows, _, _ = row_of(materials, tracer, material)
    compiled = compiled_of(materials, material)
    assert set(compiled.channels) == {"diffuse_color", "metal_color", "transmission_color"}
    # a lobe's colour per unit of its weight is the texture itself
    assert compiled.channels["metal_color"].op == tracer.scene.OP_IMAGE
    # the refraction's tint is the square root of the texture, per hit
    transmission = compiled.channels["transmission_color"]
    assert transmission.op == tracer.scene.OP_MATH and transmission.args[0].op == tracer.scene.OP_IMAGE
    mean = np.array([1 + 3 * 0.21586, 3 * 0.21586, 3 * 0.21586]) / 4
    assert_row(rows, metal_color=mean, metal_weight=0.5, diffuse_color=0.25 * mean, transmission_weight=0.25)


def test_checker_texture_with_generated_coordinates(materials, tracer, fresh_file):
    material, _, link = new_material()
    diffuse = single(material, "ShaderNodeBsdfDiffuse")
    checker = material.node_tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Color1"].default_value = (1, 1, 1, 1)
    checker.inputs["Color2"].default_value = (0, 0, 0.5, 1)
    checker.inputs["Scale"].default_value = 8.0
    link(checker.outputs["Color"], diffuse.inputs["Color"])
    reports = Reports()
    compiled = compiled_of(materials, material, reports)
    assert reports.warnings() == []
    assert compiled.reads == {("generated",)}
    lookup = compiled.channels["diffuse_color"]
    assert lookup.op == tracer.scene.OP_CHECKER
    vector, color1, color2, scale = lookup.args
    assert vector.op == tracer.scene.OP_INPUT and vector.param == tracer.scene.INPUT_GENERATED
    assert np.allclose(color1.value[:3], 1) and np.allclose(color2.value[:3], (0, 0, 0.5))
    assert scale.value[0] == pytest.approx(8.0)


def test_constant_mapping_node_becomes_one_affine_map(materials, tracer, fresh_file):
    material, nodes, link = new_material()
    diffuse = single(material, "ShaderNodeBsdfDiffuse")
    checker = nodes.new("ShaderNodeTexChecker")
    mapping = nodes.new("ShaderNodeMapping")
    coordinates = nodes.new("ShaderNodeTexCoord")
    mapping.inputs["Location"].default_value = (1, 2, 3)
    mapping.inputs["Scale"].default_value = (2, 2, 2)
    link(coordinates.outputs["UV"], mapping.inputs["Vector"])
    link(mapping.outputs["Vector"], checker.inputs["Vector"])
    link(checker.outputs["Color"], diffuse.inputs["Color"])
    reports = Reports()
    compiled = compiled_of(materials, material, reports)
    assert reports.warnings() == []
    affine = [node for node in nodes_of(compiled.channels["diffuse_color"]) if node.op == tracer.scene.OP_AFFINE]
    assert len(affine) == 1 and affine[0].args[0].op == tracer.scene.OP_UV
    assert np.allclose(affine[0].data[1], [[2, 0, 0, 1], [0, 2, 0, 2], [0, 0, 2, 3]])


def test_plain_materials_have_no_program(materials, tracer, fresh_file):
    # constants of every supported kind fold away: a Principled with Math and Mix nodes on constants
    material, nodes, link = new_material()
    principled = single(material, "ShaderNodeBsdfPrincipled")
    math = nodes.new("ShaderNodeMath")
    math.operation, math.inputs[0].default_value, math.inputs[1].default_value = "MULTIPLY", 0.5, 0.8
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    link(math.outputs[0], principled.inputs["Roughness"])
    link(mix.outputs[2], principled.inputs["Base Color"])
    compiled = compiled_of(materials, material)
    assert compiled.channels == {} and compiled.row["roughness"] == pytest.approx(0.4)
    table = materials.MaterialTable(Reports())
    table.row_index(material)
    assert table.programs().material_program.tolist() == [-1] and len(table.programs().instructions) == 0


def test_volume_absorption_is_one_minus_colour_times_density(materials, tracer, fresh_file):
    material, nodes, link = new_material()
    single(material, "ShaderNodeBsdfGlass")
    volume = nodes.new("ShaderNodeVolumeAbsorption")
    volume.inputs["Color"].default_value = (0.2, 0.5, 1.5, 1)
    volume.inputs["Density"].default_value = 3.0
    link(volume.outputs[0], material.node_tree.nodes["Material Output"].inputs["Volume"])
    rows, _, reports = row_of(materials, tracer, material)
    assert reports.warnings() == []
    assert_row(rows, absorption=(2.4, 1.5, 0.0), transmission_weight=1.0)      # (1 - colour) x density, >= 0
    principled = nodes.new("ShaderNodeVolumePrincipled")
    principled.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1)
    principled.inputs["Absorption Color"].default_value = (0.2, 0.6, 1.0, 1)
    principled.inputs["Density"].default_value = 2.0
    link(principled.outputs[0], material.node_tree.nodes["Material Output"].inputs["Volume"])
    rows, _, reports = row_of(materials, tracer, material)
    # (1 - colour)(1 - absorption colour) x density; its scattering (colour x density) is said to be ignored
    assert_row(rows, absorption=(0.8, 0.4, 0.0))
    assert len(reports.warnings()) == 1 and "scattering" in reports.warnings()[0]


def test_missing_image_is_magenta_with_a_warning(materials, tracer, fresh_file):
    material, _, link = new_material("Broken")
    diffuse = single(material, "ShaderNodeBsdfDiffuse")
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    image = bpy.data.images.new("Gone", 4, 4)
    image.filepath, image.source = "/nonexistent/gone.png", "FILE"
    image.reload()
    texture.image = image
    link(texture.outputs["Color"], diffuse.inputs["Color"])
    rows, _, reports = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=(1, 0, 1))
    assert compiled_of(materials, material).channels == {}
    assert len(reports.warnings()) == 1
    assert "Broken" in reports.warnings()[0] and "Gone" in reports.warnings()[0]


# -- following links ------------------------------------------------------------------------------

def test_reroutes_are_followed(materials, tracer, fresh_file):
    material, nodes, link = new_material()
    diffuse = shader(material, "ShaderNodeBsdfDiffuse", Color=(0.3, 0.6, 0.9, 1))
    first, second = nodes.new("NodeReroute"), nodes.new("NodeReroute")
    link(diffuse.outputs[0], first.inputs[0])
    link(first.outputs[0], second.inputs[0])
    link(second.outputs[0], surface(material))
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=(0.3, 0.6, 0.9))


def test_node_groups_are_followed(materials, tracer, fresh_file):
    group = bpy.data.node_groups.new("Tinted glossy", "ShaderNodeTree")
    group.interface.new_socket("Tint", in_out="INPUT", socket_type="NodeSocketColor")
    group.interface.new_socket("Shader", in_out="OUTPUT", socket_type="NodeSocketShader")
    inside_in, inside_out = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    glossy = group.nodes.new("ShaderNodeBsdfGlossy")
    glossy.inputs["Roughness"].default_value = 0.0
    group.links.new(inside_in.outputs["Tint"], glossy.inputs["Color"])
    group.links.new(glossy.outputs[0], inside_out.inputs["Shader"])
    material, nodes, link = new_material()
    node = nodes.new("ShaderNodeGroup")
    node.node_tree = group
    node.inputs["Tint"].default_value = (0.2, 0.4, 0.8, 1)
    link(node.outputs["Shader"], surface(material))
    rows, _, reports = row_of(materials, tracer, material)
    assert reports.warnings() == []
    assert_row(rows, mirror_color=(0.2, 0.4, 0.8), roughness=0.0)
    # a colour fed into the group from outside is followed out again
    rgb = nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (1, 0.5, 0, 1)
    link(rgb.outputs[0], node.inputs["Tint"])
    rows, _, _ = row_of(materials, tracer, material)
    assert_row(rows, mirror_color=(1, 0.5, 0))


def test_unsupported_node_warns_once_per_material(materials, tracer, fresh_file):
    material, nodes, link = new_material("Noisy")
    principled = single(material, "ShaderNodeBsdfPrincipled", **{"Base Color": (0.1, 0.2, 0.3, 1)})
    noise = nodes.new("ShaderNodeTexNoise")
    noise.name = "Noise"
    link(noise.outputs["Color"], principled.inputs["Base Color"])
    link(noise.outputs["Color"], principled.inputs["Emission Color"])
    rows, _, reports = row_of(materials, tracer, material)
    assert len(reports.warnings()) == 1
    assert "Noisy" in reports.warnings()[0] and "Noise" in reports.warnings()[0]
    assert_row(rows, diffuse_color=(0.1, 0.2, 0.3))               # the socket's own value


def test_unsupported_shader_uses_the_viewport_colour(materials, tracer, fresh_file):
    material, _, _ = new_material("Toony")
    material.diffuse_color = (0.9, 0.1, 0.1, 1)
    node = single(material, "ShaderNodeBsdfToon")
    node.name = "Toon"
    rows, _, reports = row_of(materials, tracer, material)
    assert_row(rows, diffuse_color=(0.9, 0.1, 0.1))
    assert len(reports.warnings()) == 1 and "Toon" in reports.warnings()[0]


def test_material_table_shares_rows_and_images(materials, tracer, fresh_file):
    image = byte_image("Shared")
    made = []
    for name in ("A", "B"):
        material, nodes, link = new_material(name)
        diffuse = single(material, "ShaderNodeBsdfDiffuse")
        texture = nodes.new("ShaderNodeTexImage")
        texture.image = image
        link(texture.outputs["Color"], diffuse.inputs["Color"])
        made.append(material)
    table = materials.MaterialTable(Reports())
    indices = [table.row_index(m) for m in made + made + [None]]
    assert indices == [0, 1, 0, 1, 2]
    assert table.textures().count == 1
    assert table.programs().material_program.tolist() == [0, 1, -1]
