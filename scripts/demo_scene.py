"""The classic Whitted scene built with bpy: a glass sphere and a mirror sphere over a checkerboard, a point light.

    import demo_scene; demo_scene.build(width=640, height=360)
"""
import math

import bpy

import blender_env  # scripts/compare/blender_env.py (Blender-version differences); the callers put it on sys.path


def _material(name, build_nodes):
    material = bpy.data.materials.new(name)
    blender_env.use_nodes(material)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    shader = build_nodes(nodes, links)
    links.new(shader.outputs[0], output.inputs["Surface"])
    return material


def _glass(nodes, links):
    glass = nodes.new("ShaderNodeBsdfGlass")
    glass.inputs["Color"].default_value = (1, 1, 1, 1)
    glass.inputs["Roughness"].default_value = 0.0
    glass.inputs["IOR"].default_value = 1.5
    return glass


def _mirror(nodes, links):
    mirror = nodes.new("ShaderNodeBsdfPrincipled")
    mirror.inputs["Base Color"].default_value = (0.9, 0.9, 0.9, 1)
    mirror.inputs["Metallic"].default_value = 1.0
    mirror.inputs["Roughness"].default_value = 0.0
    return mirror


def _checker(nodes, links):
    checker = nodes.new("ShaderNodeTexChecker")
    checker.inputs["Color1"].default_value = (0.8, 0.8, 0.8, 1)
    checker.inputs["Color2"].default_value = (0.08, 0.08, 0.08, 1)
    checker.inputs["Scale"].default_value = 8.0
    diffuse = nodes.new("ShaderNodeBsdfPrincipled")
    diffuse.inputs["Roughness"].default_value = 1.0
    links.new(checker.outputs["Color"], diffuse.inputs["Base Color"])
    return diffuse


def _sphere(name, location, material):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=1.0, location=location)
    sphere = bpy.context.active_object
    sphere.name = name
    bpy.ops.object.shade_smooth()
    sphere.data.materials.append(material)
    return sphere


def build(width=640, height=360, samples=None, max_depth=None):
    """Replace the open file with the demo scene; returns the scene (engine WHITTED). samples and max_depth
    None keep the add-on's defaults (the bench measures the defaults on it)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "WHITTED"
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    if samples is not None:
        scene.whitted.samples = samples
    if max_depth is not None:
        scene.whitted.max_depth = max_depth

    bpy.ops.mesh.primitive_plane_add(size=12.0, location=(0, 1, 0))
    floor = bpy.context.active_object
    floor.name = "Checkerboard"
    floor.data.materials.append(_material("Checker", _checker))
    _sphere("Glass Sphere", (-1.15, -0.3, 1.0), _material("Glass", _glass))
    _sphere("Mirror Sphere", (1.2, 1.0, 1.0), _material("Mirror", _mirror))

    light_data = bpy.data.lights.new("Point", "POINT")
    light_data.energy = 1500.0
    light_data.shadow_soft_size = 0.0
    light = bpy.data.objects.new("Point", light_data)
    light.location = (2.5, -3.0, 5.0)
    scene.collection.objects.link(light)

    camera_data = bpy.data.cameras.new("Camera")
    camera_data.lens = 35.0
    camera = bpy.data.objects.new("Camera", camera_data)
    camera.location = (0.0, -7.0, 2.4)
    camera.rotation_euler = (math.radians(80.0), 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera

    world = bpy.data.worlds.new("World")
    blender_env.use_nodes(world)
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (0.12, 0.16, 0.25, 1)
    background.inputs["Strength"].default_value = 1.0
    world.color = (0.12, 0.16, 0.25)
    scene.world = world
    return scene
