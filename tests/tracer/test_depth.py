"""The default Max Depth converges: doubling it changes no pixel beyond noise, even in glass where total internal
reflection keeps rays inside for many bounces (TIR loses no energy, so Min Contribution cannot end those chains;
only the depth limit does, and a cut chain ends black)."""
import numpy as np

from tracer import Materials, Scene, Settings, World, material_row, render
from tracer.shapes import look_at, merge, quad


def bumpy_blob(center, radius, bumps, amplitude, segments=160, rings=80, material=0):
    """A sphere with radius * (1 + amplitude sin(bumps theta) cos(bumps phi)): many concave and convex parts,
    smooth (area-weighted vertex) normals, 25,000 triangles."""
    theta, phi = np.linspace(0, np.pi, rings + 1), np.linspace(0, 2 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    r = radius * (1 + amplitude * np.sin(bumps * t) * np.cos(bumps * p))
    unit = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    vertices = (np.asarray(center, float) + r[..., None] * unit).reshape(-1, 3)
    index = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel(), index[1:, :-1].ravel()
    triangles = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    corners = vertices[triangles]
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    keep = np.linalg.norm(face, axis=1) > 1e-12
    triangles, face = triangles[keep], face[keep]
    # the seam and the poles repeat positions: weld them so the normals there are shared
    _, weld = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    weld = weld.ravel()
    normals = np.zeros((weld.max() + 1, 3))
    for corner in range(3):
        np.add.at(normals, weld[triangles[:, corner]], face)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return vertices, triangles, normals[weld][triangles], material


def blob_scene(ior, bumps, amplitude, pixels=96):
    mesh = merge(quad((0, 0, 0), (8, 0, 0), (0, 8, 0), material=1),
                 bumpy_blob((0, 0, 1.1), 1.0, bumps, amplitude, material=0))
    materials = Materials.make([
        material_row(name="glass", diffuse_color=(0, 0, 0), transmission_weight=1.0, ior=ior, roughness=0.0),
        material_row(name="floor", diffuse_color=(0.7, 0.5, 0.3))])
    camera = look_at((0, -4.5, 2.2), (0, 0, 1.0), width=pixels, height=pixels, lens=50)
    return Scene(mesh, materials, camera, world=World(color=(0.8, 0.9, 1.0)))


def pixels_off(image, reference, tolerance=0.01):
    """The fraction of pixels whose largest channel differs from the reference's by more than tolerance of the
    pixel's brightness (at least 0.05, so near-black pixels need an absolute 0.0005)."""
    difference = np.abs(image[..., :3] - reference[..., :3]).max(axis=-1)
    return float((difference > tolerance * np.maximum(reference[..., :3].max(axis=-1), 0.05)).mean())


def test_doubling_the_default_max_depth_changes_no_pixel_in_bumpy_glass(save_images):
    # Measured on this blob (IOR 1.5, 96 x 96, 2 x 2 samples), pixels off by more than 1 % from Max Depth 256:
    # depth 8: 15.9 %, 12: 6.4 %, 16: 2.3 %, 24: 0.23 %, 32: 0.01 %, 48 and more: none. Rays: +13 % from 8 to
    # 32, none more beyond 48 (the chains end by themselves; the limit only cuts the few that do not).
    scene = blob_scene(1.5, 5, 0.15)
    defaults = Settings(samples=2, adaptive_threshold=0)
    deep = Settings(samples=2, adaptive_threshold=0, max_depth=2 * defaults.max_depth)
    image, reference = render(scene, defaults).combined, render(scene, deep).combined
    save_images(default_depth=image, double_depth=reference)
    assert pixels_off(image, reference) < 0.001
    np.testing.assert_allclose(image[..., :3].mean(), reference[..., :3].mean(), rtol=2e-4)


def test_a_denser_glass_of_higher_ior_converges_at_the_default_too():
    # More, deeper bumps and IOR 1.8 (critical angle 34 degrees: more TIR). Measured against depth 256: depth 16:
    # 18 % of pixels off by more than 1 %, 32: 0.59 %, 48: 0.01 %, 64 and more: none (rays +0.9 % from 32 to 64).
    scene = blob_scene(1.8, 7, 0.2)
    defaults = Settings(samples=2, adaptive_threshold=0)
    image = render(scene, defaults).combined
    reference = render(scene, Settings(samples=2, adaptive_threshold=0, max_depth=2 * defaults.max_depth)).combined
    assert pixels_off(image, reference) < 0.001
