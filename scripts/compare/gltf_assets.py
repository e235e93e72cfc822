"""Assets as a glTF 2.0 file read by Blender's own importer (io_scene_gltf2), so that their materials are exactly
the node trees the importer builds (Mix for factors, Separate Color for metallic-roughness and transmission
textures, Normal Map, Volume Absorption for KHR_materials_volume), as a user importing a model gets them.

    write(path, meshes, materials, textures)   # a .gltf with its buffer inline and its PNGs beside it
    imported(path)                             # bpy.ops.import_scene.gltf, the importer enabled if needed

The meshes are taken from bpy objects (primitives placed in the scene), written in glTF's Y-up frame and
deleted; the importer turns them back into Z-up. Textures are (h, w, 3 or 4) arrays in [0, 1], rows top-down
(glTF's UV origin is the image's top left), written as 8-bit PNGs here, with no bpy.
"""
import base64
import json
import struct
import zlib

import bpy
import numpy as np


def png_bytes(pixels):
    """An 8-bit RGB or RGBA PNG of pixels (h, w, 3 or 4) in [0, 1], rows top-down."""
    data = np.round(np.clip(pixels, 0.0, 1.0) * 255.0).astype(np.uint8)
    height, width, channels = data.shape
    rows = np.concatenate([np.zeros((height, 1), np.uint8), data.reshape(height, -1)], axis=1).tobytes()

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xffffffff)
    header = struct.pack(">IIBBBBB", width, height, 8, 6 if channels == 4 else 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows, 9)) + chunk(b"IEND", b"")


def mesh_arrays(obj):
    """(positions, normals, uvs, indices) of a mesh object in world space, Blender's Z-up frame: one vertex per
    distinct (position, corner normal, UV), indices per triangle."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    corners = np.empty(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("loops", corners)
    vertex_of_loop = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", vertex_of_loop)
    positions = np.empty(len(mesh.vertices) * 3, np.float64)
    mesh.vertices.foreach_get("co", positions)
    normals = np.empty(len(mesh.loops) * 3, np.float64)
    mesh.corner_normals.foreach_get("vector", normals)
    uvs = np.empty(len(mesh.loops) * 2, np.float64)
    mesh.uv_layers.active.data.foreach_get("uv", uvs)
    matrix = np.array(obj.matrix_world)
    points = positions.reshape(-1, 3)[vertex_of_loop[corners]] @ matrix[:3, :3].T + matrix[:3, 3]
    rotation = np.linalg.inv(matrix[:3, :3]).T
    facing = normals.reshape(-1, 3)[corners] @ rotation.T
    facing /= np.linalg.norm(facing, axis=1, keepdims=True)
    texcoords = uvs.reshape(-1, 2)[corners]
    rows = np.round(np.concatenate([points, facing, texcoords], axis=1), 6)
    unique, indices = np.unique(rows, axis=0, return_inverse=True)
    return unique[:, :3], unique[:, 3:6], unique[:, 6:8], indices.reshape(-1).astype(np.uint32)


def _z_up_to_y_up(vectors):
    return np.stack([vectors[:, 0], vectors[:, 2], -vectors[:, 1]], axis=1)


def write(path, meshes, materials, textures):
    """Write path (.gltf) and its PNGs. meshes: [(name, bpy object, material index)], the objects then deleted;
    materials: glTF material dicts (textures referred to by index into `textures`); textures: [(file name,
    pixels)]."""
    buffer, views, accessors, gltf_meshes, nodes = bytearray(), [], [], [], []

    def add(array, kind, target=None):
        offset = len(buffer)
        buffer.extend(array.tobytes())
        while len(buffer) % 4:
            buffer.append(0)
        view = {"buffer": 0, "byteOffset": offset, "byteLength": array.nbytes}
        if target is not None:
            view["target"] = target
        views.append(view)
        accessor = {"bufferView": len(views) - 1, "count": len(array), "type": kind,
                    "componentType": 5125 if array.dtype == np.uint32 else 5126}
        if kind == "VEC3" and array.dtype == np.float32:
            accessor["min"], accessor["max"] = array.min(axis=0).tolist(), array.max(axis=0).tolist()
        accessors.append(accessor)
        return len(accessors) - 1

    for name, obj, material in meshes:
        positions, normals, uvs, indices = mesh_arrays(obj)
        attributes = {
            "POSITION": add(_z_up_to_y_up(positions).astype(np.float32), "VEC3", 34962),
            "NORMAL": add(_z_up_to_y_up(normals).astype(np.float32), "VEC3", 34962),
            "TEXCOORD_0": add(np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1).astype(np.float32), "VEC2", 34962),
        }
        primitive = {"attributes": attributes, "indices": add(indices, "SCALAR", 34963), "material": material}
        gltf_meshes.append({"name": name, "primitives": [primitive]})
        nodes.append({"name": name, "mesh": len(gltf_meshes) - 1})
        bpy.data.objects.remove(obj, do_unlink=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    for file_name, pixels in textures:
        (path.parent / file_name).write_bytes(png_bytes(pixels))
    document = {
        "asset": {"version": "2.0", "generator": "Whitted make compare"},
        "extensionsUsed": sorted({name for material in materials for name in material.get("extensions", {})}),
        "scene": 0, "scenes": [{"nodes": list(range(len(nodes)))}], "nodes": nodes, "meshes": gltf_meshes,
        "materials": materials, "accessors": accessors, "bufferViews": views,
        "buffers": [{"byteLength": len(buffer),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(bytes(buffer)).decode()}],
        "images": [{"uri": file_name} for file_name, _ in textures],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}],
        "textures": [{"source": index, "sampler": 0} for index in range(len(textures))],
    }
    path.write_text(json.dumps(document))
    return path


def imported(path):
    """Import path with Blender's glTF importer; returns the objects it made."""
    if not hasattr(bpy.types, "IMPORT_SCENE_OT_gltf"):
        import addon_utils
        addon_utils.enable("io_scene_gltf2", default_set=True)
    before = set(bpy.data.objects)
    result = bpy.ops.import_scene.gltf(filepath=str(path))
    if result != {"FINISHED"}:
        raise RuntimeError(f"the glTF importer did not import {path}: {result}")
    return [obj for obj in bpy.data.objects if obj not in before]
