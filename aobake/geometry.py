"""The mesh as the bake sees it, and the normal computations on it (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MeshData:
    """A flattened triangle mesh with one UV and one normal per vertex.

    positions : (n, 3) float64
        Vertex positions, scene transforms applied.
    faces : (m, 3) int64
        Vertex indices per triangle. UV seams are duplicated vertices and stay so.
    normals : (n, 3) float64
        Unit shading normals (the file's, else smooth normals; see ``smooth_normals``).
    uv : (n, 2) float64 or None
        Texture coordinates, origin bottom-left, v up (trimesh's and OBJ's convention).
    part : (m,) int32
        Index of the scene part each face came from.
    name : str
        File stem (or a given name), used to name the outputs.
    source : str or None
        Path of the file it was loaded from.
    warnings : dict of str to int
        Counts of problems found and repaired while loading (see docs/robustness.md).
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None
    part: np.ndarray
    name: str = "mesh"
    source: str | None = None
    normals_from_file: bool = False
    warnings: dict = field(default_factory=dict)
    #: (n, 4) float64 or None: tangents stored in the file (glTF ``TANGENT``: xyz and the
    #: bitangent sign w), used instead of computing MikkTSpace. Only kept while the UVs are
    #: the file's own.
    tangents: np.ndarray | None = None
    #: Name of each part (``part`` indexes it): the scene node's name (glTF nodes, OBJ ``o``
    #: and ``g`` names), used to pair ``*_low``/``*_high`` parts and to group occluders.
    part_names: tuple[str, ...] = ()

    @property
    def face_count(self) -> int:
        return len(self.faces)


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) the dot products of the rows of ``a`` and ``b``, both (k, 3)."""
    return np.einsum("ij,ij->i", a, b)


def rms(values: np.ndarray) -> float:
    """Root mean square of ``values`` (any shape), in float64; 0 for none. Of per-texel
    standard errors: the map's estimated RMSE."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    return float(np.sqrt(np.mean(v * v))) if len(v) else 0.0


def face_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised geometric normals (v1 - v0) x (v2 - v0), (m, 3) float64, length 2 * area."""
    tri = positions[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def smooth_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Angle-weighted vertex normals, shared by all vertices at the same position.

    Vertices duplicated along UV seams get the same normal, so no seam shows in the bake.
    Vertices whose faces are all degenerate get the normal (0, 0, 1) and are counted by the
    caller through ``unit_or_zero``. Returns (n, 3) float64.
    """
    weld = _weld_by_position(positions)
    tri = positions[faces]
    fn = unit_or_zero(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    weights = np.empty((len(faces), 3))
    for k in range(3):
        a = tri[:, (k + 1) % 3] - tri[:, k]
        b = tri[:, (k + 2) % 3] - tri[:, k]
        na = np.linalg.norm(a, axis=1)
        nb = np.linalg.norm(b, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.einsum("ij,ij->i", a, b) / (na * nb)
        weights[:, k] = np.arccos(np.clip(np.nan_to_num(c, nan=1.0), -1.0, 1.0))
    acc = np.zeros((weld.max() + 1 if len(weld) else 0, 3))
    for k in range(3):
        np.add.at(acc, weld[faces[:, k]], fn * weights[:, k : k + 1])
    n = unit_or_zero(acc)[weld]
    n[~np.any(n != 0.0, axis=1)] = (0.0, 0.0, 1.0)
    return n


def _weld_by_position(positions: np.ndarray) -> np.ndarray:
    """(n,) int64 label of each vertex's exact position, 0, 1, ... in lexicographic (x, y, z)
    order: UV seams duplicate vertices but not their positions. The labels of
    ``np.unique(positions, axis=0, return_inverse=True)``, from a lexsort of the columns: 4x
    faster on 750k vertices (0.24 s against 0.93 s), since ``unique`` sorts rows as records."""
    if not len(positions):
        return np.zeros(0, np.int64)
    order = np.lexsort((positions[:, 2], positions[:, 1], positions[:, 0]))
    ordered = positions[order]
    first = np.empty(len(positions), bool)
    first[0] = True
    np.any(ordered[1:] != ordered[:-1], axis=1, out=first[1:])
    weld = np.empty(len(positions), np.int64)
    weld[order] = np.cumsum(first) - 1
    return weld


def unit_or_zero(v: np.ndarray) -> np.ndarray:
    """Normalise rows of ``v`` (k, 3); rows that are zero, tiny or non-finite become zero."""
    v = np.asarray(v, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.linalg.norm(v, axis=1, keepdims=True)
        ok = np.isfinite(length) & (length > 1e-300)
        out = np.where(ok, v / np.where(ok, length, 1.0), 0.0)
    return out


def outward_normals(mesh: MeshData, fn: np.ndarray) -> np.ndarray:
    """(m, 3) unit geometric normals ``fn`` turned to the side the vertex normals face: what
    "front" means for ``--ignore-backfaces``."""
    mean_normal = mesh.normals[mesh.faces].sum(axis=1)
    return np.where(np.einsum("ij,ij->i", fn, mean_normal)[:, None] < 0.0, -fn, fn)


def sanitize_normals(positions, faces, normals, warnings: dict) -> np.ndarray:
    """Unit normals; zero-length or non-finite ones are replaced by smooth normals (counted)."""
    unit = unit_or_zero(normals)
    bad = ~np.any(unit != 0.0, axis=1)
    if bad.any():
        warnings["bad_file_normals"] = int(bad.sum())
        with np.errstate(invalid="ignore", over="ignore"):
            unit[bad] = smooth_normals(positions, faces)[bad]
    return unit


def joined_parts(positions: list, faces: list, normals: list | None, uvs: list, tangents: list, part: list,
                 names: list, warnings: dict, *, name: str, source: str) -> MeshData:
    """One ``MeshData`` from a file's parts, as every loader ends.

    positions, faces, uvs, tangents, part : per-part arrays ((n_i, 3), (m_i, 3) offset into
    the joined vertices, (n_i, 2) or None, (n_i, 4) or None, (m_i,) int32).  normals :
    per-part (n_i, 3) file normals, or None to compute smooth ones. The UVs are kept when
    every part has them (parts without are counted in ``warnings``), the tangents when every
    part has them as well.
    """
    positions = np.vstack(positions)
    faces = np.vstack(faces)
    if normals is not None:
        unit = sanitize_normals(positions, faces, np.vstack(normals), warnings)
    else:
        with np.errstate(invalid="ignore", over="ignore"):
            unit = smooth_normals(positions, faces)
    uv = None if any(u is None for u in uvs) else np.vstack(uvs)
    if uv is None and any(u is not None for u in uvs):
        warnings["parts_without_uv"] = sum(u is None for u in uvs)
    keep_tangents = uv is not None and bool(tangents) and all(t is not None for t in tangents)
    return MeshData(positions=positions, faces=faces, normals=unit, uv=uv, part=np.concatenate(part), name=name,
                    source=source, normals_from_file=normals is not None, warnings=warnings,
                    part_names=tuple(names), tangents=np.vstack(tangents) if keep_tangents else None)
