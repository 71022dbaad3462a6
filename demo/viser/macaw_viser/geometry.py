"""Triangle meshes for MuJoCo geoms, in the geom's own frame (MuJoCo's conventions:
box `size` = half extents, sphere `size[0]` = radius, capsule and cylinder `size[0]` =
radius and `size[1]` = half length along z, ellipsoid `size` = the three radii)."""

from __future__ import annotations

import mujoco
import numpy as np

Mesh = tuple[np.ndarray, np.ndarray]  # vertices (N, 3) float32, faces (M, 3) uint32


def _revolve(profile: np.ndarray, segments: int) -> Mesh:
    """Surface of revolution around z of a (radius, z) profile listed bottom to top;
    triangles wound counter-clockwise seen from outside."""
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    r = profile[:, 0:1]
    z = np.repeat(profile[:, 1:2], segments, axis=1)
    verts = np.stack([r * np.cos(phi)[None], r * np.sin(phi)[None], z], axis=-1)
    rows = len(profile)
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(segments), indexing="ij")
    a = i * segments + j
    b = i * segments + (j + 1) % segments
    c, d = a + segments, b + segments
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)], 0)
    return verts.reshape(-1, 3).astype(np.float32), faces.reshape(-1, 3).astype(np.uint32)


def sphere(radius: float, segments: int = 24, rings: int = 12) -> Mesh:
    theta = np.linspace(np.pi, 0.0, rings + 1)  # bottom to top
    profile = np.stack([radius * np.sin(theta), radius * np.cos(theta)], axis=1)
    return _revolve(profile, segments)


def capsule(radius: float, half_length: float, segments: int = 24, rings: int = 6) -> Mesh:
    theta_lo = np.linspace(np.pi, np.pi / 2, rings + 1)
    theta_hi = np.linspace(np.pi / 2, 0.0, rings + 1)
    lo = np.stack([radius * np.sin(theta_lo), radius * np.cos(theta_lo) - half_length], 1)
    hi = np.stack([radius * np.sin(theta_hi), radius * np.cos(theta_hi) + half_length], 1)
    return _revolve(np.concatenate([lo, hi]), segments)


def cylinder(radius: float, half_length: float, segments: int = 24) -> Mesh:
    h = half_length
    profile = np.array([[0.0, -h], [radius, -h], [radius, -h], [radius, h], [radius, h], [0.0, h]])
    return _revolve(profile, segments)


def box(half: np.ndarray) -> Mesh:
    x, y, z = (float(v) for v in half[:3])
    verts = []
    faces = []
    # One quad (two triangles, own four vertices) per side, for flat normals.
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = [a for a in range(3) if a != axis]
            corners = []
            for cu, cv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign
                p[u] = cu
                p[v] = cv
                corners.append(p * (x, y, z))
            base = len(verts)
            verts += corners
            tri = [(0, 1, 2), (0, 2, 3)]
            # Outward winding: flip where (u x v) points inwards.
            normal = np.cross(np.eye(3)[u], np.eye(3)[v])[axis] * sign
            for t in tri:
                faces.append(tuple(base + i for i in (t if normal > 0 else t[::-1])))
    return np.asarray(verts, np.float32), np.asarray(faces, np.uint32)


def plane(size: np.ndarray) -> Mesh:
    hx = float(size[0]) if size[0] > 0 else 50.0
    hy = float(size[1]) if size[1] > 0 else 50.0
    verts = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float32)
    return verts, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


def geom_mesh(model: mujoco.MjModel, g: int) -> Mesh | None:
    """Mesh of geom `g` in its own frame, or None for types without a surface here."""
    kind = model.geom_type[g]
    size = model.geom_size[g]
    T = mujoco.mjtGeom
    if kind == T.mjGEOM_SPHERE:
        return sphere(size[0])
    if kind == T.mjGEOM_CAPSULE:
        return capsule(size[0], size[1])
    if kind == T.mjGEOM_CYLINDER:
        return cylinder(size[0], size[1])
    if kind == T.mjGEOM_ELLIPSOID:
        v, f = sphere(1.0)
        return (v * size[:3]).astype(np.float32), f
    if kind == T.mjGEOM_BOX:
        return box(size)
    if kind == T.mjGEOM_PLANE:
        return plane(size)
    if kind == T.mjGEOM_MESH:
        m = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
        f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
        verts = np.asarray(model.mesh_vert[v0 : v0 + nv], np.float32)
        faces = np.asarray(model.mesh_face[f0 : f0 + nf], np.uint32)
        return verts, faces
    return None  # heightfields, SDFs: not used by the macaw models


def geom_rgb(model: mujoco.MjModel, g: int) -> tuple[tuple[int, int, int], float]:
    """Colour (0-255) and opacity of geom `g`: its rgba, or its material's where the geom
    keeps MuJoCo's default grey."""
    rgba = np.array(model.geom_rgba[g])
    mat = model.geom_matid[g]
    if mat >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):
        rgba = np.array(model.mat_rgba[mat])
    rgb = tuple(int(round(255 * float(c))) for c in np.clip(rgba[:3], 0, 1))
    return rgb, float(rgba[3])  # type: ignore[return-value]
