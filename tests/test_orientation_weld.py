"""``orientation`` welds by position in a hash table (``geometry.weld_labels``) instead of
``np.unique(axis=0)``: the same groups, so the same shells, counts and advice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from aobake.geometry import weld_labels
from aobake.mesh import orientation as orient

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "meshes"


def _same_partition(a, b) -> bool:
    """Whether two labellings group the same elements together."""
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def _with_unique(positions, faces):
    """``orientation`` as it was: welded by ``np.unique(positions, axis=0)``."""
    original = orient.weld_labels
    orient.weld_labels = lambda p: np.unique(p, axis=0, return_inverse=True)[1].reshape(-1)
    try:
        return orient.orientation(positions, faces)
    finally:
        orient.weld_labels = original


def test_weld_labels_group_as_numpys_unique_rows():
    rng = np.random.default_rng(21)
    base = rng.integers(-3, 3, (400, 3)).astype(np.float64) * 0.5  # many repeats
    base[rng.random(base.shape) < 0.2] = -0.0  # -0.0 and 0.0 are one position
    labels = weld_labels(base)
    assert _same_partition(labels, np.unique(base, axis=0, return_inverse=True)[1].reshape(-1))
    # Numbered in order of first appearance.
    first = np.unique(labels, return_index=True)[1]
    assert np.array_equal(labels[np.sort(first)], np.arange(labels.max() + 1))


def _meshes():
    yield "spot", trimesh.load(ROOT / "examples" / "spot" / "spot.obj", process=False, force="mesh")
    box = trimesh.creation.box()
    inside_out = trimesh.creation.icosphere(subdivisions=2)
    inside_out.apply_translation((3.0, 0.0, 0.0))
    inside_out.invert()
    yield "box and an inside-out ball", trimesh.util.concatenate([box, inside_out])
    card = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 1]], process=False)
    yield "two-sided card", card
    strip = trimesh.creation.annulus(r_min=0.5, r_max=1.0, height=0.2)
    faces = strip.faces.copy()
    faces[::5] = faces[::5, ::-1]  # some faces wound against their neighbours
    yield "inconsistent annulus", trimesh.Trimesh(strip.vertices, faces, process=False)
    for name in ("fandisk.obj", "rocker-arm.obj", "beetle.obj"):
        if (SHARED / name).exists():
            yield name, trimesh.load(SHARED / name, process=False, force="mesh")


@pytest.mark.parametrize("name, mesh", list(_meshes()), ids=lambda x: x if isinstance(x, str) else "")
def test_orientation_is_the_same_as_with_numpys_weld(name, mesh):
    positions = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    # Split every vertex into one copy per face corner (a seam everywhere), with -0.0 on some.
    split = positions[faces.reshape(-1)].copy()
    split[::7][split[::7] == 0.0] = -0.0
    for p, f in ((positions, faces), (split, np.arange(len(split)).reshape(-1, 3))):
        assert orient.orientation(p, f) == _with_unique(p, f), name
