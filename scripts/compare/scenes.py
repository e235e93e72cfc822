"""The parity scenes, built with bpy. Each builder replaces the open file and returns the scene.

    import scenes
    scene = scenes.build("glass_sphere_checker", width=480, height=270, assets=pathlib.Path("out/compare/assets"))

PARITY lists the scenes that count towards the target (Whitted computes the same light paths as Cycles set to
them); LIMITS the scenes that show what Whitted cannot do. Textures (an HDRI, a floor image) are made here
from formulas and written under `assets`, so nothing is downloaded. Lights have radius 0 / angle 0 (hard
shadows, delta lights) unless a scene gives them a size: then their soft shadows, and their images in mirrors
and glass, are part of what is compared.
"""
import math

import bpy
import numpy as np
from mathutils import Vector

import blender_env

# -- materials ---------------------------------------------------------------------------------------


def _material(name, build_nodes):
    material = bpy.data.materials.new(name)
    blender_env.use_nodes(material)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    shader = build_nodes(nodes, links)
    links.new(shader.outputs[0], output.inputs["Surface"])
    return material


def glass(name="Glass", color=(1, 1, 1), ior=1.5, roughness=0.0):
    def nodes_(nodes, links):
        node = nodes.new("ShaderNodeBsdfGlass")
        node.inputs["Color"].default_value = (*color, 1)
        node.inputs["IOR"].default_value = ior
        node.inputs["Roughness"].default_value = roughness
        return node
    return _material(name, nodes_)


def absorbing_glass(name, color, density, ior=1.5):
    """Clear Glass BSDF on the Surface and a Volume Absorption (color, density) on the Volume output: glass
    tinted by its thickness."""
    material = glass(name, ior=ior)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    volume = nodes.new("ShaderNodeVolumeAbsorption")
    volume.inputs["Color"].default_value = (*color, 1)
    volume.inputs["Density"].default_value = density
    links.new(volume.outputs[0], nodes["Material Output"].inputs["Volume"])
    return material


def metal(name, color, roughness=0.0):
    def nodes_(nodes, links):
        node = nodes.new("ShaderNodeBsdfPrincipled")
        node.inputs["Base Color"].default_value = (*color, 1)
        node.inputs["Metallic"].default_value = 1.0
        node.inputs["Roughness"].default_value = roughness
        return node
    return _material(name, nodes_)


def diffuse(name, color):
    def nodes_(nodes, links):
        node = nodes.new("ShaderNodeBsdfDiffuse")
        node.inputs["Color"].default_value = (*color, 1)
        return node
    return _material(name, nodes_)


def checker(name="Checker", scale=8.0, light=(0.8, 0.8, 0.8), dark=(0.05, 0.05, 0.05)):
    """A Diffuse BSDF with a Checker Texture on Generated coordinates (the texture's default)."""
    def nodes_(nodes, links):
        texture = nodes.new("ShaderNodeTexChecker")
        texture.inputs["Color1"].default_value = (*light, 1)
        texture.inputs["Color2"].default_value = (*dark, 1)
        texture.inputs["Scale"].default_value = scale
        node = nodes.new("ShaderNodeBsdfDiffuse")
        links.new(texture.outputs["Color"], node.inputs["Color"])
        return node
    return _material(name, nodes_)


def image_principled(name, image, repeat=3.0, roughness=0.5):
    """A Principled BSDF (default specular) whose Base Color is an Image Texture on UVs, repeated by a Mapping node."""
    def nodes_(nodes, links):
        coordinates = nodes.new("ShaderNodeTexCoord")
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Scale"].default_value = (repeat, repeat, 1.0)
        texture = nodes.new("ShaderNodeTexImage")
        texture.image = image
        node = nodes.new("ShaderNodeBsdfPrincipled")
        node.inputs["Roughness"].default_value = roughness
        links.new(coordinates.outputs["UV"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
        links.new(texture.outputs["Color"], node.inputs["Base Color"])
        return node
    return _material(name, nodes_)


# -- textures made from formulas ---------------------------------------------------------------------

def _save_image(name, rgb, path, file_format, is_float):
    """A bpy image from (h, w, 3) rows top-down, written to path and loaded back from disk as a user's would be."""
    height, width = rgb.shape[:2]
    rgba = np.concatenate([rgb, np.ones((height, width, 1))], axis=-1)[::-1]     # Blender rows are bottom-up
    image = bpy.data.images.new(name + "-generated", width, height, alpha=False, float_buffer=is_float)
    image.pixels.foreach_set(rgba.astype(np.float32).ravel())
    path.parent.mkdir(parents=True, exist_ok=True)
    image.filepath_raw = str(path)
    image.file_format = file_format
    image.save()
    bpy.data.images.remove(image)
    loaded = bpy.data.images.load(str(path))
    loaded.name = name
    return loaded


def sky_hdri(path, width=512, height=256):
    """An equirectangular float EXR: blue-to-white sky, a small bright sun, coloured posts on the horizon, dark ground."""
    v = (np.arange(height)[::-1] + 0.5) / height            # 1 at the top row
    u = (np.arange(width) + 0.5) / width
    elevation = (v - 0.5) * math.pi
    azimuth = (u - 0.5) * 2 * math.pi
    elevation, azimuth = np.meshgrid(elevation, azimuth, indexing="ij")
    up = np.clip(np.sin(elevation), 0, 1)[..., None]
    sky = (1 - up) * np.array([1.0, 0.95, 0.9]) + up * np.array([0.25, 0.45, 0.95])
    ground = np.array([0.18, 0.14, 0.1])
    rgb = np.where(elevation[..., None] > 0, sky, ground)
    # Posts of colour along the horizon, so refraction through the glass shows where rays go.
    posts = (np.abs(elevation) < 0.25) & (np.cos(azimuth * 9) > 0.6)
    hue = (np.floor(azimuth * 9 / (2 * math.pi)) % 3).astype(int)
    colours = np.array([[0.9, 0.2, 0.1], [0.1, 0.7, 0.2], [0.15, 0.2, 0.9]])
    rgb = np.where(posts[..., None], colours[hue] * 2.0, rgb)
    # The sun: 25x the sky, about 4 degrees across, 35 degrees up.
    sun = np.array([math.cos(math.radians(35)) * math.cos(0.8), math.cos(math.radians(35)) * math.sin(0.8),
                    math.sin(math.radians(35))])
    direction = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                          np.sin(elevation)], axis=-1)
    rgb = np.where((direction @ sun > math.cos(math.radians(2)))[..., None], np.array([25.0, 23.0, 20.0]), rgb)
    return _save_image("Sky", rgb, path, "OPEN_EXR", is_float=True)


def floor_texture(path, size=256):
    """An sRGB PNG: a coloured grid of tiles with thin white lines and a gradient, so both texture filtering and
    colour are visible."""
    y, x = np.mgrid[0:size, 0:size] / size
    tile = (np.floor(x * 4) + 4 * np.floor(y * 4)).astype(int)
    palette = np.array([[0.85, 0.3, 0.2], [0.9, 0.8, 0.3], [0.25, 0.6, 0.35], [0.2, 0.4, 0.8]])
    rgb = palette[(tile + tile // 4) % 4] * (0.55 + 0.45 * x)[..., None]
    lines = (np.minimum((x * 4) % 1, (y * 4) % 1) < 0.04)
    rgb = np.where(lines[..., None], 0.95, rgb)
    image = _save_image("Tiles", rgb, path, "PNG", is_float=False)
    image.colorspace_settings.name = "sRGB"
    return image


# -- objects -----------------------------------------------------------------------------------------

def _active(name, material=None, smooth=False):
    """The object just added, named, with material; smooth True shades every face smooth, "angle" only across
    edges under 30 degrees (Shade Auto Smooth's default: flat caps stay flat)."""
    obj = bpy.context.active_object
    obj.name = name
    if smooth == "angle":
        bpy.ops.object.shade_smooth_by_angle()
    elif smooth:
        bpy.ops.object.shade_smooth()
    if material is not None:
        obj.data.materials.append(material)
    return obj


def floor(material, size=14.0, location=(0, 0, 0)):
    bpy.ops.mesh.primitive_plane_add(size=size, location=location)
    return _active("Floor", material)


def uv_sphere(name, location, radius, material):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=radius, location=location)
    return _active(name, material, smooth=True)


def camera(scene, location, target, lens=40.0):
    data = bpy.data.cameras.new("Camera")
    data.lens = lens
    obj = bpy.data.objects.new("Camera", data)
    scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    scene.camera = obj
    return obj


def light(scene, kind, location, energy, color=(1, 1, 1), target=None, **settings):
    data = bpy.data.lights.new(kind.title(), kind)
    data.energy = energy
    data.color = color
    if kind in ("POINT", "SPOT"):
        data.shadow_soft_size = 0.0
    if kind == "SUN":
        data.angle = 0.0
    for name, value in settings.items():
        setattr(data, name, value)
    obj = bpy.data.objects.new(data.name, data)
    scene.collection.objects.link(obj)
    obj.location = location
    if target is not None:
        obj.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    return obj


def world_color(scene, color, strength=1.0):
    world = bpy.data.worlds.new("World")
    blender_env.use_nodes(world)
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (*color, 1)
    background.inputs["Strength"].default_value = strength
    scene.world = world
    return world


def world_image(scene, image, strength=1.0):
    world = world_color(scene, (1, 1, 1), strength)
    nodes = world.node_tree.nodes
    environment = nodes.new("ShaderNodeTexEnvironment")
    environment.image = image
    world.node_tree.links.new(environment.outputs["Color"], nodes["Background"].inputs["Color"])
    return world


def _new_scene(width, height):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    return scene


# -- the scenes --------------------------------------------------------------------------------------

def glass_sphere_checker(width, height, assets):
    """The classic: a glass sphere over a checkerboard, one point light, a dim grey world."""
    scene = _new_scene(width, height)
    floor(checker())
    uv_sphere("Glass Sphere", (0, 0, 1.0), 1.0, glass())
    light(scene, "POINT", (3, -3, 6), 1200.0)
    world_color(scene, (0.05, 0.05, 0.05))
    camera(scene, (0, -7, 3.2), (0, 0, 0.8))
    return scene


def glass_monkey_hdri(width, height, assets):
    """A glass Suzanne with a Subdivision modifier (level 2) on a grey floor, lit only by a procedural HDRI."""
    scene = _new_scene(width, height)
    floor(diffuse("Grey", (0.5, 0.5, 0.5)))
    bpy.ops.mesh.primitive_monkey_add(size=2.0, location=(0, 0, 1.0), rotation=(math.radians(-15), 0, 0))
    monkey = _active("Glass Monkey", glass(ior=1.45), smooth=True)
    subdivision = monkey.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels = subdivision.render_levels = 2
    world_image(scene, sky_hdri(assets / "sky.exr"))
    camera(scene, (0.5, -6, 2.0), (0, 0, 0.9))
    return scene


def metal_glass_sun_point(width, height, assets):
    """A gold and a chrome sphere and a glass sphere on a grey floor under a sun and a warm point light."""
    scene = _new_scene(width, height)
    floor(diffuse("Grey", (0.6, 0.6, 0.6)))
    uv_sphere("Gold", (-2.1, 0.4, 0.9), 0.9, metal("Gold", (1.0, 0.77, 0.34)))
    uv_sphere("Chrome", (2.1, 0.6, 0.9), 0.9, metal("Chrome", (0.9, 0.9, 0.9)))
    uv_sphere("Glass Sphere", (0, -0.6, 0.9), 0.9, glass(ior=1.5))
    light(scene, "SUN", (0, 0, 10), 2.5, target=(-2.0, 3.0, -6.0))
    light(scene, "POINT", (3.5, -3.0, 3.0), 600.0, color=(1.0, 0.75, 0.5))
    world_color(scene, (0.2, 0.27, 0.35))
    camera(scene, (0, -8, 3.0), (0, 0, 0.7))
    return scene


def glass_instances_ortho(width, height, assets):
    """A 3 x 3 grid of collection instances (a glass cube and a glass sphere) seen by an orthographic camera with
    lens shift, over a checkerboard under a sun."""
    scene = _new_scene(width, height)
    floor(checker(scale=10.0), size=20.0)
    glassware = bpy.data.collections.new("Glassware")
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(0, 0, 0.4))
    cube = _active("Glass Cube", glass("Glass Blue", color=(0.7, 0.85, 1.0)))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=0.35, location=(0, 0, 1.15))
    sphere = _active("Glass Ball", glass(ior=1.5), smooth=True)
    for obj in (cube, sphere):
        for collection in obj.users_collection:
            collection.objects.unlink(obj)
        glassware.objects.link(obj)
    for index in range(9):
        row, column = divmod(index, 3)
        instance = bpy.data.objects.new(f"Glassware {index}", None)
        instance.instance_type = "COLLECTION"
        instance.instance_collection = glassware
        instance.location = ((column - 1) * 2.0, (row - 1) * 2.0, 0)
        instance.rotation_euler = (0, 0, math.radians(17 * index))
        scene.collection.objects.link(instance)
    light(scene, "SUN", (0, 0, 10), 3.0, target=(1.5, 2.0, -4.0))
    world_color(scene, (0.1, 0.1, 0.12))
    view = camera(scene, (6, -7, 6), (0, 0, 0.5))
    view.data.type = "ORTHO"
    view.data.ortho_scale = 8.5
    view.data.shift_x = 0.08
    view.data.shift_y = -0.05
    return scene


def textured_floor_spot_area(width, height, assets):
    """A Principled floor with a script-made image texture (UVs, Mapping x3), a white cube and cylinder, under a
    spot light (blend 0.15) and a 2 x 1 m rectangular area light."""
    scene = _new_scene(width, height)
    floor(image_principled("Tiles", floor_texture(assets / "tiles.png")), size=10.0)
    white = diffuse("White", (0.8, 0.8, 0.8))
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(-0.8, 0.3, 0.5), rotation=(0, 0, math.radians(30)))
    _active("Cube", white)
    bpy.ops.mesh.primitive_cylinder_add(vertices=64, radius=0.4, depth=1.4, location=(1.0, -0.2, 0.7))
    _active("Cylinder", white, smooth=True)
    light(scene, "SPOT", (-3.0, -2.5, 4.5), 1500.0, color=(1.0, 0.9, 0.8), target=(0, 0, 0),
          spot_size=math.radians(50), spot_blend=0.15)
    light(scene, "AREA", (3.0, 1.5, 3.0), 400.0, color=(0.8, 0.9, 1.0), target=(0.5, 0, 0),
          shape="RECTANGLE", size=2.0, size_y=1.0)
    world_color(scene, (0.02, 0.02, 0.02))
    camera(scene, (0, -6.5, 4.0), (0, 0, 0.3), lens=35.0)
    return scene


def dense_glass_mesh(width, height, assets):
    """A flattened glass ico sphere with 327,680 triangles (7 subdivisions) over a checkerboard, one point light."""
    scene = _new_scene(width, height)
    floor(checker(scale=10.0))
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=7, radius=1.0, location=(0, 0, 0.9))
    sphere = _active("Dense Glass", glass(ior=1.5), smooth=True)
    sphere.scale = (1.4, 1.0, 0.9)
    light(scene, "POINT", (-3, -4, 6), 1200.0)
    world_color(scene, (0.08, 0.08, 0.1))
    camera(scene, (0, -5.5, 2.6), (0, 0, 0.7))
    return scene


def limits_caustics_bleeding_rough(width, height, assets):
    """What Whitted cannot do: a glass sphere under an area light (a caustic on the floor), a red wall next to a
    white floor (colour bleeding) and a rough glass pane (roughness 0.3) in front of the checker wall."""
    scene = _new_scene(width, height)
    floor(diffuse("White", (0.8, 0.8, 0.8)))
    bpy.ops.mesh.primitive_plane_add(size=6.0, location=(-2.5, 0, 3.0), rotation=(0, math.radians(90), 0))
    _active("Red Wall", diffuse("Red", (0.8, 0.1, 0.08)))
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0, 2.5, 3.0), rotation=(math.radians(90), 0, 0))
    _active("Back Wall", checker("Wall Checker", scale=6.0))
    uv_sphere("Glass Sphere", (-0.6, -0.3, 0.8), 0.8, glass(ior=1.5))
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(1.4, 0.3, 0.9), scale=(0.8, 0.05, 0.9))
    _active("Rough Glass Pane", glass("Rough Glass", roughness=0.3))
    light(scene, "AREA", (0.5, -1.0, 4.5), 600.0, target=(0, 0, 0), shape="SQUARE", size=1.0)
    world_color(scene, (0.03, 0.03, 0.03))
    camera(scene, (0.5, -7, 2.5), (0, 0, 1.0))
    return scene


def bumpy_glass_blob_hdri(width, height, assets):
    """A bumpy glass blob (an ico sphere of 81,920 triangles under a Displace modifier with a Clouds texture,
    IOR 1.6) on a checkerboard in the procedural HDRI: total internal reflection keeps many rays inside for
    more than 8 bounces."""
    scene = _new_scene(width, height)
    floor(checker(scale=12.0, light=(0.75, 0.7, 0.6), dark=(0.1, 0.12, 0.15)), size=16.0)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6, radius=1.0, location=(0.2, 0.3, 1.25))
    blob = _active("Bumpy Glass", glass("Dense Glass", ior=1.6), smooth=True)
    texture = bpy.data.textures.new("Bumps", "CLOUDS")
    texture.noise_scale = 0.45
    texture.noise_depth = 1
    displace = blob.modifiers.new("Displace", "DISPLACE")
    displace.texture = texture
    displace.strength = 0.45
    displace.mid_level = 0.5
    world_image(scene, sky_hdri(assets / "sky.exr"), strength=0.8)
    camera(scene, (-2.5, -5.5, 2.6), (0.2, 0.3, 1.0), lens=45.0)
    return scene


def thin_glassware_area_spot(width, height, assets):
    """Thin-walled glassware: a bowl (a half sphere under a Solidify modifier, walls 3 cm thick), an upright
    glass torus and a tall tube (an open cylinder with Solidify) on a white table under a square area light and a
    soft spot light (radius 0.1, blend 0.3), a dark blue world. The glass stands 1 cm above the table: faces
    that coincide with the table's are drawn either way by either engine."""
    scene = _new_scene(width, height)
    floor(diffuse("Table", (0.75, 0.75, 0.72)), size=12.0)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=0.8, location=(-1.2, 0.2, 0.8))
    bowl = _active("Glass Bowl", glass("Bowl Glass", ior=1.5), smooth=True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="DESELECT")
    bpy.ops.object.mode_set(mode="OBJECT")
    for vertex in bowl.data.vertices:
        vertex.select = vertex.co.z > 1e-4           # the upper half goes: a bowl
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.delete(type="VERT")
    bpy.ops.object.mode_set(mode="OBJECT")
    solidify = bowl.modifiers.new("Solidify", "SOLIDIFY")
    solidify.thickness = 0.03
    solidify.offset = -1.0
    bpy.ops.mesh.primitive_torus_add(major_radius=0.55, minor_radius=0.12, major_segments=96, minor_segments=32,
                                     location=(0.4, 0.6, 0.67), rotation=(math.radians(90), 0, math.radians(25)))
    _active("Glass Ring", glass("Ring Glass", color=(0.95, 0.9, 0.8), ior=1.52), smooth=True)
    bpy.ops.mesh.primitive_cylinder_add(vertices=96, radius=0.35, depth=1.6, location=(1.5, -0.3, 0.81),
                                        end_fill_type="NOTHING")
    tube = _active("Glass Tube", glass("Tube Glass", color=(0.85, 0.95, 0.9), ior=1.47), smooth="angle")
    tube_solidify = tube.modifiers.new("Solidify", "SOLIDIFY")
    tube_solidify.thickness = 0.025
    tube_solidify.offset = -1.0
    light(scene, "AREA", (-1.0, -2.0, 3.5), 180.0, target=(0, 0, 0.5), shape="SQUARE", size=1.2)
    light(scene, "SPOT", (3.0, -2.0, 3.0), 450.0, color=(1.0, 0.85, 0.7), target=(0.5, 0.2, 0.5),
          spot_size=math.radians(45), spot_blend=0.3, shadow_soft_size=0.1)
    world_color(scene, (0.04, 0.06, 0.1))
    camera(scene, (0.3, -5.5, 2.3), (0.1, 0.1, 0.6), lens=42.0)
    return scene


def glass_cylinder_mirror_sized_lights(width, height, assets):
    """Lights with a size seen in sharp glass and a mirror: a glass cylinder and a chrome sphere beside a tall
    0.4 x 1.6 m rectangular area light (its image on the cylinder's front and, inverted, on its inner back), a point light of radius 0.25 (visible to reflection rays, hidden from refraction
    rays by its Ray Visibility) and a sun 4 degrees across, on a dark floor (the cylinder 1 cm above it)."""
    scene = _new_scene(width, height)
    floor(diffuse("Slate", (0.12, 0.12, 0.13)), size=14.0)
    bpy.ops.mesh.primitive_cylinder_add(vertices=128, radius=0.6, depth=1.8, location=(-0.8, 0.2, 0.91))
    _active("Glass Cylinder", glass("Cylinder Glass", ior=1.5), smooth="angle")
    uv_sphere("Chrome Ball", (1.1, -0.2, 0.7), 0.7, metal("Mirror", (0.95, 0.95, 0.95)))
    light(scene, "AREA", (-2.4, -2.2, 1.2), 300.0, target=(-0.8, 0.2, 0.9), shape="RECTANGLE", size=0.4,
          size_y=1.6)
    point = light(scene, "POINT", (2.5, -2.5, 2.8), 500.0, color=(1.0, 0.8, 0.6), shadow_soft_size=0.25)
    point.visible_transmission = False
    light(scene, "SUN", (0, 0, 10), 1.5, color=(0.9, 0.95, 1.0), target=(-1.0, -3.0, -2.0),
          angle=math.radians(4.0))
    world_color(scene, (0.03, 0.03, 0.04))
    camera(scene, (0.4, -6.0, 1.6), (0.1, 0, 0.8), lens=45.0)
    return scene


def far_checker_mirror_spheres(width, height, assets):
    """Edges: a checkerboard of 1 m squares receding 150 m to the horizon under a sun, and mirror and gold
    spheres of three sizes at 4, 9 and 22 m whose silhouettes cross the bright sky and the checks."""
    scene = _new_scene(width, height)
    floor(checker("Far Checker", scale=150.0, light=(0.85, 0.85, 0.85), dark=(0.04, 0.04, 0.04)), size=300.0)
    uv_sphere("Near Mirror", (-1.4, 4.0, 0.6), 0.6, metal("Near Chrome", (0.9, 0.9, 0.9)))
    uv_sphere("Gold Ball", (1.8, 9.0, 1.2), 1.2, metal("Gold", (1.0, 0.77, 0.34)))
    uv_sphere("Far Mirror", (-4.0, 22.0, 2.5), 2.5, metal("Far Chrome", (0.9, 0.9, 0.9)))
    light(scene, "SUN", (0, 0, 10), 3.0, target=(1.0, 2.5, -1.5))
    world_color(scene, (0.45, 0.6, 0.9))
    camera(scene, (0, -1.0, 1.1), (0, 10.0, 0.9), lens=32.0)
    return scene


def rough_and_tinted_glass_hdri(width, height, assets):
    """Glass that is not clear: a rough glass sphere (roughness 0.15), a cube of absorbing glass (Volume
    Absorption, blue-green, density 1.2) and a glass cylinder tinted by its Glass BSDF colour, on a grey floor in
    the procedural HDRI, with a spot light of blend 0.5 (the glass 1 cm above the floor)."""
    scene = _new_scene(width, height)
    floor(diffuse("Grey", (0.45, 0.45, 0.45)), size=14.0)
    uv_sphere("Rough Glass Ball", (-1.5, 0.4, 0.75), 0.75, glass("Frosted", roughness=0.15))
    bpy.ops.mesh.primitive_cube_add(size=1.1, location=(0.3, 0.9, 0.56), rotation=(0, 0, math.radians(35)))
    _active("Tinted Block", absorbing_glass("Absorbing Glass", (0.25, 0.7, 0.85), 1.2))
    bpy.ops.mesh.primitive_cylinder_add(vertices=96, radius=0.4, depth=1.2, location=(1.7, -0.3, 0.61))
    _active("Amber Cylinder", glass("Amber", color=(1.0, 0.65, 0.25), ior=1.5), smooth="angle")
    world_image(scene, sky_hdri(assets / "sky.exr"), strength=0.7)
    light(scene, "SPOT", (-2.5, -3.0, 4.0), 800.0, target=(0, 0.3, 0.3), spot_size=math.radians(40),
          spot_blend=0.5)
    camera(scene, (0.6, -5.5, 2.2), (0.1, 0.3, 0.6), lens=40.0)
    return scene


def rotated_checker_chrome_shapes(width, height, assets):
    """Edges again, built anew: a checkerboard of 0.5 m squares turned 30 degrees, 200 m wide, with a chrome
    torus standing up, a flat-faced chrome cube and a small chrome ball 30 m away against the horizon, under
    a point light of radius 0.15 (soft shadows) and a grey-blue world."""
    scene = _new_scene(width, height)
    ground = floor(checker("Turned Checker", scale=400.0, light=(0.8, 0.78, 0.7), dark=(0.06, 0.06, 0.08)),
                   size=200.0)
    ground.rotation_euler = (0.0, 0.0, math.radians(30))
    bpy.ops.mesh.primitive_torus_add(major_radius=0.8, minor_radius=0.25, major_segments=64, minor_segments=24,
                                     location=(-1.2, 5.0, 1.05), rotation=(math.radians(70), 0, math.radians(-15)))
    _active("Chrome Torus", metal("Torus Chrome", (0.92, 0.92, 0.92)), smooth=True)
    bpy.ops.mesh.primitive_cube_add(size=1.5, location=(1.7, 7.0, 0.75), rotation=(0, 0, math.radians(20)))
    _active("Chrome Cube", metal("Cube Chrome", (0.9, 0.88, 0.85)))
    uv_sphere("Far Ball", (-3.0, 30.0, 0.9), 0.9, metal("Ball Chrome", (0.9, 0.9, 0.9)))
    light(scene, "POINT", (3.0, 2.0, 6.0), 2500.0, shadow_soft_size=0.15)
    world_color(scene, (0.5, 0.55, 0.65), strength=0.6)
    camera(scene, (0.5, -1.5, 1.4), (0.0, 12.0, 0.7), lens=35.0)
    return scene


def gltf_imported_glass(width, height, assets):
    """Materials as Blender's glTF importer builds them (issue 21), from a .gltf written here: a clear glass ball
    on a chrome base (metallic and transmission from textures), a block of absorbing glass with a rippled normal
    map (KHR_materials_volume), a frosted amber ball (rough glass, roughness 0.2-0.45 from a texture) and a
    textured crate (base colour, metallic-roughness and normal textures), on a checker floor in the procedural
    HDRI under a sun."""
    import gltf_assets
    scene = _new_scene(width, height)
    size = 128
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size          # glTF texture space: y = 0 is the image's top

    def rgb(*channels):
        return np.stack([np.broadcast_to(c, x.shape) for c in channels], axis=2)

    def ripples(waves, tilt):
        normal = np.stack([tilt * np.sin(2 * math.pi * waves * (x + 0.3 * y)),
                           0.7 * tilt * np.cos(2 * math.pi * waves * 0.8 * y), np.ones_like(x)], axis=2)
        return normal / np.linalg.norm(normal, axis=2, keepdims=True) * 0.5 + 0.5
    base_band = y > 0.72                                      # the ball's lowest 28 %: chrome
    tiles = (np.floor(x * 4) + np.floor(y * 4)) % 2
    textures = [
        ("ball_metal_rough.png", rgb(0.0, np.where(base_band, 0.12, 0.0), base_band.astype(float))),
        ("ball_transmission.png", rgb((~base_band).astype(float), 0.0, 0.0)),
        ("block_normal.png", ripples(3, 0.25)),
        ("frosted_rough.png", rgb(0.0, 0.2 + 0.25 * (0.5 + 0.5 * np.sin(2 * math.pi * 2 * x)), 0.0)),
        ("crate_base.png", rgb(0.55 + 0.35 * tiles, 0.35 + 0.3 * y, 0.2 + 0.5 * (1 - tiles))),
        ("crate_metal_rough.png", rgb(0.0, 0.3 + 0.4 * x, (np.floor(y * 8) % 4 == 0).astype(float))),
        ("crate_normal.png", ripples(5, 0.35)),
    ]
    texture = {name: {"index": index} for index, (name, _) in enumerate(textures)}

    def pbr(base=(1, 1, 1, 1), metallic=0.0, roughness=1.0, **more):
        return {"baseColorFactor": list(base), "metallicFactor": metallic, "roughnessFactor": roughness, **more}
    materials = [
        {"name": "Glass On Chrome", "pbrMetallicRoughness": pbr(
            metallic=1.0, metallicRoughnessTexture=texture["ball_metal_rough.png"]),
         "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0,
                                                       "transmissionTexture": texture["ball_transmission.png"]},
                        "KHR_materials_ior": {"ior": 1.5}}},
        {"name": "Absorbing Glass", "pbrMetallicRoughness": pbr(roughness=0.0),
         "normalTexture": {**texture["block_normal.png"], "scale": 1.0},
         "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0},
                        "KHR_materials_ior": {"ior": 1.45},
                        "KHR_materials_volume": {"thicknessFactor": 1.0, "attenuationDistance": 0.7,
                                                 "attenuationColor": [0.35, 0.65, 0.9]}}},
        {"name": "Frosted Amber", "pbrMetallicRoughness": pbr(
            base=(0.95, 0.7, 0.45, 1), metallicRoughnessTexture=texture["frosted_rough.png"]),
         "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0},
                        "KHR_materials_ior": {"ior": 1.5}}},
        {"name": "Crate", "pbrMetallicRoughness": pbr(
            base=(0.95, 0.9, 0.85, 1), baseColorTexture=texture["crate_base.png"],
            metallicRoughnessTexture=texture["crate_metal_rough.png"]),
         "normalTexture": {**texture["crate_normal.png"], "scale": 0.8}},
    ]
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=0.7, location=(-1.5, 0.3, 0.71))
    ball = _active("Glass Ball On Chrome", smooth=True)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.9, 0.51), rotation=(0, 0, math.radians(30)))
    block = _active("Absorbing Block")
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=0.45, location=(1.05, -0.6, 0.46))
    frosted = _active("Frosted Ball", smooth=True)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(2.05, 0.9, 0.31), rotation=(0, 0, math.radians(-20)))
    crate = _active("Crate")
    path = gltf_assets.write(assets / "gltf_glass" / "assets.gltf",
                             [("Ball", ball, 0), ("Block", block, 1), ("Frosted", frosted, 2), ("Crate", crate, 3)],
                             materials, textures)
    gltf_assets.imported(path)
    floor(checker("Floor Checker", scale=7.0, light=(0.75, 0.75, 0.72), dark=(0.12, 0.12, 0.14)), size=14.0)
    world_image(scene, sky_hdri(assets / "sky.exr"), strength=0.8)
    light(scene, "SUN", (4, -3, 6), 2.5, target=(0, 0, 0))
    camera(scene, (0.2, -5.0, 2.0), (0.1, 0.4, 0.5), lens=38.0)
    return scene


PARITY = {builder.__name__: builder for builder in (
    glass_sphere_checker, glass_monkey_hdri, metal_glass_sun_point, glass_instances_ortho,
    textured_floor_spot_area, dense_glass_mesh, bumpy_glass_blob_hdri, thin_glassware_area_spot,
    glass_cylinder_mirror_sized_lights, far_checker_mirror_spheres, rough_and_tinted_glass_hdri,
    rotated_checker_chrome_shapes, gltf_imported_glass)}
LIMITS = {builder.__name__: builder for builder in (limits_caustics_bleeding_rough,)}
ALL = {**PARITY, **LIMITS}


def build(name, width, height, assets):
    """Build scene `name` (a key of ALL) at width x height; textures go into the folder `assets`."""
    return ALL[name](width, height, assets)


def describe(name):
    """The builder's docstring as one line."""
    return " ".join(ALL[name].__doc__.split())
