"""Small procedural meshes and a look-at camera: for tests, the demo and notebooks (no Blender needed)."""
import numpy as np

from .scene import Camera, Mesh


def merge(*parts):
    """Merge (vertices, triangles, normals, material) parts into one Mesh, with planar UVs of zero."""
    vertices, triangles, normals, materials, uvs = [], [], [], [], []
    base = 0
    for part in parts:
        v, t, n, m = part[:4]
        vertices.append(v)
        triangles.append(t + base)
        normals.append(n)
        materials.append(np.full(len(t), m, np.int32) if np.ndim(m) == 0 else m)
        uvs.append(part[4] if len(part) > 4 else np.zeros((len(t), 3, 2), np.float32))
        base += len(v)
    return Mesh(np.concatenate(vertices), np.concatenate(triangles), np.concatenate(normals),
                np.concatenate(materials), uvs=np.concatenate(uvs))


def quad(center, u_axis, v_axis, material=0):
    """A rectangle center +- u_axis +- v_axis, facing u x v, with UVs 0..1."""
    center, u_axis, v_axis = (np.asarray(a, np.float64) for a in (center, u_axis, v_axis))
    vertices = np.array([center - u_axis - v_axis, center + u_axis - v_axis, center + u_axis + v_axis,
                         center - u_axis + v_axis])
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    normal = np.cross(u_axis, v_axis)
    normal /= np.linalg.norm(normal)
    normals = np.broadcast_to(normal, (2, 3, 3)).copy()
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    return vertices, triangles, normals, material, uv[triangles]


def box(center, half_size, material=0):
    """An axis-aligned box with outward flat normals."""
    center, half = np.asarray(center, float), np.asarray(half_size, float) * np.ones(3)
    parts = []
    for axis in range(3):
        for sign in (-1, 1):
            normal = np.zeros(3)
            normal[axis] = sign
            u_axis = np.zeros(3)
            u_axis[(axis + 1) % 3] = half[(axis + 1) % 3]
            v_axis = np.zeros(3)
            v_axis[(axis + 2) % 3] = half[(axis + 2) % 3]
            if sign < 0:
                u_axis, v_axis = v_axis, u_axis
            parts.append(quad(center + normal * half[axis], u_axis, v_axis, material))
    mesh = merge(*parts)
    return mesh.vertices, mesh.triangles, mesh.normals, mesh.material_index


def sphere(center, radius, material=0, segments=64, rings=32, smooth=True):
    """A UV sphere with outward normals (smooth: the exact sphere normal at each corner)."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    vertices = np.asarray(center, float) + radius * unit
    index = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, 1:].ravel(), index[1:, :-1].ravel()
    triangles = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    corners = vertices[triangles]
    area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    triangles = triangles[area > 1e-12 * radius * radius]
    if smooth:
        normals = unit[triangles]
    else:
        corners = vertices[triangles]
        face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        face /= np.linalg.norm(face, axis=1, keepdims=True)
        normals = np.repeat(face[:, None], 3, axis=1)
    return vertices, triangles, normals, material


def look_at(position, target, up=(0, 0, 1), **kwargs):
    """A Camera at position looking at target (Blender: looks along local -Z, +Y up)."""
    position, target, up = (np.asarray(a, float) for a in (position, target, up))
    back = position - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        right = np.cross((0, 1, 0), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, true_up, back, position
    return Camera(matrix=matrix, **kwargs)
