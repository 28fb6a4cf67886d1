"""Test scenes with known answers, built directly as ``MeshData``.

Faces that must not be baked (occluders) get UV triangles of zero area, which the
rasteriser skips; only the faces under test own texels.
"""

from __future__ import annotations

import numpy as np

from aobake.geometry import MeshData, smooth_normals


def _mesh(parts, name="scene"):
    """parts: list of (positions (n,3), faces (m,3), uv (n,2), normals (n,3) or None)."""
    positions, faces, uvs, normals, part = [], [], [], [], []
    offset = 0
    for i, (v, f, uv, n) in enumerate(parts):
        positions.append(v)
        faces.append(f + offset)
        uvs.append(uv)
        normals.append(smooth_normals(v, f) if n is None else n)
        part.append(np.full(len(f), i, np.int32))
        offset += len(v)
    return MeshData(np.vstack(positions).astype(np.float64), np.vstack(faces).astype(np.int64),
                    np.vstack(normals), np.vstack(uvs), np.concatenate(part), name=name)


def grid_plane(half: float, n: int = 8, z: float = 0.0, uv_box=(0.0, 0.0, 1.0, 1.0)):
    """A square [-half, half]^2 at height z facing +z, its UVs filling ``uv_box``."""
    t = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(t, t, indexing="xy")
    v = np.stack([(x * 2 - 1) * half, (y * 2 - 1) * half, np.full_like(x, z)], -1).reshape(-1, 3)
    u0, v0, u1, v1 = uv_box
    uv = np.stack([u0 + x * (u1 - u0), v0 + y * (v1 - v0)], -1).reshape(-1, 2)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    nrm = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    return v, f, uv, nrm


def icosphere(radius: float, centre, subdivisions: int = 5):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(s.vertices) + np.asarray(centre, dtype=float)
    f = np.asarray(s.faces)
    n = np.asarray(s.vertices) / radius
    return v, f, np.zeros((len(v), 2)), n


def plane_under_sphere(r=1.0, h=2.0, half=4.0, subdivisions=5):
    """Plane z=0 (UVs fill the texture: u = (x/half + 1)/2) under a sphere (radius r, centre (0,0,h))."""
    return _mesh([grid_plane(half), icosphere(r, (0.0, 0.0, h), subdivisions)], "sphere_over_plane")


def sphere_over_plane_ao(rho, r=1.0, h=2.0):
    """Accessibility on the plane at horizontal distance rho from the sphere's foot."""
    return 1.0 - r * r * h / (rho * rho + h * h) ** 1.5


def sphere_over_plane_bent(points, r=1.0, h=2.0):
    """Analytic bent normal (unit) on the plane z=0 at points (k, 3).

    B = (1/pi) [ (2pi/3) n - a n - b (c.n) c ] with the cap moments of the sphere's
    solid-angle cap (half-angle alpha, axis c): int_cap w w^T dw = a I + b c c^T,
    a = 2pi(1 - cos^3 alpha)/3 - pi cos(alpha) sin^2(alpha), b = pi cos(alpha) sin^2(alpha).
    """
    d = np.array([0.0, 0.0, h]) - points
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    c = d / dist
    sin2 = (r / dist) ** 2
    cos_a = np.sqrt(1.0 - sin2)
    a = 2 * np.pi * (1 - cos_a**3) / 3 - np.pi * cos_a * sin2
    b = np.pi * cos_a * sin2
    n = np.array([0.0, 0.0, 1.0])
    B = (2 * np.pi / 3) * n - a * n - b * c[:, 2:3] * c
    return B / np.linalg.norm(B, axis=1, keepdims=True)


def cup(R=1.0, H=1.0, segments=256, floor_rings=16):
    """An open cylindrical cup: floor disk (UVs fill the texture) and a wall of height H."""
    # Floor: polar grid, UV = (x/R + 1)/2, (y/R + 1)/2.
    rings = np.linspace(0.0, 1.0, floor_rings + 1)[1:]
    ang = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    v = [np.zeros((1, 3))]
    for rr in rings:
        v.append(np.stack([R * rr * np.cos(ang), R * rr * np.sin(ang), np.zeros_like(ang)], -1))
    v = np.vstack(v)
    f = []
    for j in range(segments):
        f.append([0, 1 + j, 1 + (j + 1) % segments])
    for i in range(floor_rings - 1):
        a0, b0 = 1 + i * segments, 1 + (i + 1) * segments
        for j in range(segments):
            j1 = (j + 1) % segments
            f.append([a0 + j, b0 + j, b0 + j1])
            f.append([a0 + j, b0 + j1, a0 + j1])
    f = np.array(f)
    uv = np.stack([(v[:, 0] / R + 1) / 2, (v[:, 1] / R + 1) / 2], -1)
    floor = (v, f, uv, np.tile([0.0, 0.0, 1.0], (len(v), 1)))
    # Wall: facing inwards, from z=0 to z=H.
    bottom = np.stack([R * np.cos(ang), R * np.sin(ang), np.zeros_like(ang)], -1)
    top = bottom + [0.0, 0.0, H]
    wv = np.vstack([bottom, top])
    wf = []
    for j in range(segments):
        j1 = (j + 1) % segments
        wf.append([j, segments + j1, j1])
        wf.append([j, segments + j, segments + j1])
    wn = -np.vstack([bottom, bottom]) / R
    wall = (wv, np.array(wf), np.zeros((len(wv), 2)), wn)
    return _mesh([floor, wall], "cup")


def cup_floor_ao(rho, R=1.0, H=1.0):
    """Accessibility on the cup floor at distance rho from the axis: the view factor from a
    differential area to the parallel coaxial opening disk (Howell's catalogue, B-13)."""
    rho = np.asarray(rho, dtype=float)
    out = np.empty_like(rho)
    centre = rho < 1e-12
    out[centre] = R * R / (R * R + H * H)
    a = rho[~centre]
    Hh, Rr = H / a, R / a
    Z = 1 + Hh**2 + Rr**2
    out[~centre] = 0.5 * (1 - (Z - 2 * Rr**2) / np.sqrt(Z**2 - 4 * Rr**2))
    return out


def texel_points(result, half: float):
    """World (x, y, 0) of every baked texel of a plane whose UVs fill the texture over
    [-half, half]^2: (k, 3), plus their linear indices (k,)."""
    h, w = result.mask.shape
    rows, cols = np.nonzero(result.mask)
    u = (cols + 0.5) / w
    v = 1.0 - (rows + 0.5) / h
    pts = np.stack([(2 * u - 1) * half, (2 * v - 1) * half, np.zeros_like(u)], -1)
    return pts, rows, cols


def z_mean_bias(estimate, truth, standard_error):
    """z of the summed deviations, with the estimator's own (replicate) variance."""
    var = np.sum(standard_error.astype(np.float64) ** 2)
    return float(np.sum(estimate.astype(np.float64) - truth) / np.sqrt(var))
