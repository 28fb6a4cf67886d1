"""Vertex normals and used vertices (``geometry``) against brute force and numpy."""

from __future__ import annotations

import numpy as np

from aobake.geometry import smooth_normals


def _brute_force(positions, faces):
    """Angle-weighted normals, one vertex at a time: the sum over every face corner at the
    vertex's exact position of the corner's angle times the face's unit normal."""
    out = np.zeros_like(positions)
    for i, p in enumerate(positions):
        total = np.zeros(3)
        for face in faces:
            c = positions[face]
            n = np.cross(c[1] - c[0], c[2] - c[0])
            if not np.linalg.norm(n) > 0:
                continue
            for k in range(3):
                if np.array_equal(c[k], p):  # -0.0 equals 0.0, as positions do
                    a, b = c[(k + 1) % 3] - c[k], c[(k + 2) % 3] - c[k]
                    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
                    total += np.arccos(np.clip(cos, -1, 1)) * n / np.linalg.norm(n)
        out[i] = total / np.linalg.norm(total) if np.linalg.norm(total) > 0 else (0.0, 0.0, 1.0)
    return out


def test_matches_brute_force_across_seams_signed_zeros_and_degenerate_faces():
    rng = np.random.default_rng(7)
    # A bumpy 5x5 grid, every face with vertices of its own (a seam everywhere), some x = -0.0.
    g = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0), indexing="ij"), -1).reshape(-1, 2)
    grid = np.column_stack([g, rng.normal(0, 0.3, len(g))])
    grid[grid[:, 0] == 0.0, 0] = -0.0
    quads = [(i * 5 + j, i * 5 + j + 1, (i + 1) * 5 + j + 1, (i + 1) * 5 + j) for i in range(4) for j in range(4)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    positions = grid[tris.reshape(-1)].copy()
    positions[np.flatnonzero(positions[:, 0] == 0.0)[::2], 0] = 0.0  # half the zeros positive
    faces = np.arange(len(positions)).reshape(-1, 3)
    # A degenerate face on existing positions, and a lone vertex used only by it.
    positions = np.vstack([positions, [[9.0, 9.0, 9.0]]])
    faces = np.vstack([faces, [[0, 0, len(positions) - 1]]])
    got = smooth_normals(positions, faces)
    want = _brute_force(positions, faces)
    assert np.allclose(got, want, atol=1e-12)
    # Every copy of a position has the same normal (no seam in the bake).
    _, label = np.unique(positions, axis=0, return_inverse=True)
    for lab in np.unique(label):
        same = got[label.reshape(-1) == lab]
        assert np.all(same == same[0])
    assert np.array_equal(got[-1], [0.0, 0.0, 1.0])


def test_used_vertices_are_numpys_unique_of_the_faces():
    from aobake.geometry import used_vertices

    rng = np.random.default_rng(3)
    faces = rng.integers(0, 500, (300, 3))  # about a sixth of the 1000 vertices unused
    assert np.array_equal(used_vertices(faces, 1000), np.unique(faces))
    assert used_vertices(np.zeros((0, 3), np.int64), 4).shape == (0,)
