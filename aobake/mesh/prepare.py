"""The mesh a bake starts from: whatever the caller passed, as a checked ``MeshData``."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from aobake.errors import InputError
from aobake.formats.meshes import load_mesh, mesh_from_trimesh
from aobake.geometry import MeshData


def as_mesh_data(mesh, uv_set: int | str = 0) -> tuple[MeshData, str]:
    """A path, ``trimesh.Trimesh``/``Scene`` or ``MeshData`` as (MeshData, the file suffix the
    outputs follow: ".obj" unless a file says otherwise). ``uv_set`` > 0 (or a name) needs a glTF or FBX path
    (``load_mesh``): the objects in memory hold one UV set."""
    if isinstance(mesh, (str, os.PathLike)):
        return load_mesh(mesh, uv_set), Path(mesh).suffix.lower()
    if uv_set:
        raise InputError(f"uv_set {uv_set}: a mesh given as an object has one UV set; pass the glTF or FBX file's path")
    if isinstance(mesh, MeshData):
        return mesh, ".obj"
    return mesh_from_trimesh(mesh), ".obj"


def check_finite(data: MeshData) -> MeshData:
    """Refuse faces on non-finite vertices; drop (with a warning) unused non-finite ones."""
    bad = ~np.isfinite(data.positions).all(axis=1)
    if not bad.any():
        return data
    bad_faces = np.any(bad[data.faces], axis=1)
    if bad_faces.any():
        n = int(bad.sum())
        raise InputError(f"{data.source or data.name}: {n} {'vertex has' if n == 1 else 'vertices have'} non-finite "
                         f"(NaN/inf) positions, used by {int(bad_faces.sum())} faces; fix or remove them in the source file")
    # Unused: harmless once they can no longer poison bounds or frames.
    positions = data.positions.copy()
    positions[bad] = positions[data.faces[0, 0]]
    warnings = {**data.warnings, "non_finite_unused_vertices": int(bad.sum())}
    return dataclasses.replace(data, positions=positions, warnings=warnings)
