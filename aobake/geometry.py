"""The mesh as the bake sees it, and the normal computations on it."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from aobake._jit import njit, njit_inline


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

    @property
    def uv_layout(self) -> np.ndarray:
        """``uv``, for the stages after the unwrap, where every mesh has UVs."""
        if self.uv is None:
            raise ValueError(f"{self.name}: the mesh has no UVs yet (the unwrap comes first)")
        return self.uv


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) the dot products of the rows of ``a`` and ``b``, both (k, 3)."""
    return np.einsum("ij,ij->i", a, b)


def rms(values: np.ndarray) -> float:
    """Root mean square of ``values`` (any shape), in float64; 0 for none. Of per-texel
    standard errors: the map's estimated RMSE."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    return float(np.sqrt(np.mean(v * v))) if len(v) else 0.0


#: Rows from which ``face_normals``, ``unit_or_zero`` and ``outward_normals`` run a compiled
#: pass instead of numpy (same bits either way). numpy makes (m, 3, 3) float64 copies of the
#: corners: 430 MB for a sculpt of 6 M triangles, which ``face_normals`` spent 3 s
#: allocating and filling; small meshes keep numpy and compile nothing more on a first run.
KERNEL_ROWS = 1 << 16


def face_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised geometric normals (v1 - v0) x (v2 - v0), (m, 3) float64, length 2 * area."""
    faces = np.asarray(faces)
    if len(faces) < KERNEL_ROWS or np.asarray(positions).dtype != np.float64 or faces.dtype.kind not in "iu":
        tri = positions[faces]
        return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    positions = np.ascontiguousarray(positions)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    out = np.empty((len(faces), 3))
    _face_normals(positions, faces, out)
    return out


@njit
def _face_normals(positions, faces, out):
    """``face_normals`` into ``out``: numpy's cross product (each product rounded, then the
    difference), on the corners as ``positions[faces]`` finds them (negative indices count
    from the end; others outside raise IndexError)."""
    n = positions.shape[0]
    for f in range(faces.shape[0]):
        i0, i1, i2 = _vertex(faces[f, 0], n), _vertex(faces[f, 1], n), _vertex(faces[f, 2], n)
        ax, ay, az = _edge(positions, i0, i1)
        bx, by, bz = _edge(positions, i0, i2)
        out[f, 0] = ay * bz - az * by
        out[f, 1] = az * bx - ax * bz
        out[f, 2] = ax * by - ay * bx


@njit_inline
def _vertex(i, n):
    """Vertex index ``i`` of ``n`` as numpy indexing reads it."""
    j = i + n if i < 0 else i
    if j < 0 or j >= n:
        raise IndexError("a face indexes a vertex outside the positions")
    return j


def smooth_normals(positions: np.ndarray, faces: np.ndarray, threads: int | None = None) -> np.ndarray:
    """Angle-weighted vertex normals, shared by all vertices at the same position.

    Vertices duplicated along UV seams get the same normal, so no seam shows in the bake.
    Vertices whose faces are all degenerate get the normal (0, 0, 1) and are counted by the
    caller through ``unit_or_zero``. Returns (n, 3) float64.

    Compiled passes: a sculpt of 6 M triangles spent 8.2 s here in numpy (a sort to weld,
    ``np.add.at``), 15 times trimesh's read of its binary PLY. The weld and the faces' unit
    normals and corner angles run on ``threads`` threads (None: one per core), each chunk
    into its own rows; the sums are then taken in one fixed order, so the normals do not
    depend on the thread count.
    """
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n, m = len(positions), len(faces)
    label = np.empty(n, np.int64)
    fn = np.empty((m, 3))
    angle = np.empty((m, 3))
    groups = []

    def work(kind, lo, hi):
        if kind == "weld":
            groups.append(_weld(positions, positions.view(np.uint64), label))
        else:
            _corner_terms(positions, faces, lo, hi, fn, angle)

    step = SMOOTH_NORMALS_CHUNK
    chunks = [("weld", 0, 0)] + [("faces", lo, min(m, lo + step)) for lo in range(0, m, step)]
    threads = threads or os.cpu_count() or 1
    if threads == 1 or m <= step:
        for chunk in chunks:
            work(*chunk)
    else:
        from aobake.parallel import run_chunks

        for _ in run_chunks(work, chunks, threads):
            pass
    out = np.empty_like(positions)
    _accumulate_normals(faces, label, groups[0], fn, angle, out)
    return out


def weld_labels(positions: np.ndarray) -> np.ndarray:
    """(n,) int64 a label per vertex, equal where the positions are (0.0 and -0.0 equal),
    numbered in order of first appearance: the grouping of ``np.unique(positions, axis=0,
    return_inverse=True)`` (other numbers) in one compiled pass (``_weld``) instead of a sort
    of the rows. positions : (n, 3) finite floats."""
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    label = np.empty(len(positions), np.int64)
    _weld(positions, positions.view(np.uint64), label)
    return label


#: Faces per chunk of ``smooth_normals``'s parallel pass.
SMOOTH_NORMALS_CHUNK = 1 << 19


@njit_inline
def _edge(positions, i, j):
    """positions[j] - positions[i], as three floats."""
    return (positions[j, 0] - positions[i, 0], positions[j, 1] - positions[i, 1],
            positions[j, 2] - positions[i, 2])


@njit
def _mix(h):
    """splitmix64's finaliser: every bit of ``h`` (uint64) reaches every bit of the result."""
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


@njit
def _weld(positions, bits, label):
    """Label each vertex with its position's group (numbered in order of first appearance)
    into ``label``; returns the number of groups. ``bits`` is ``positions`` viewed as
    uint64. A hash table of the coordinates' bits (-0.0 hashed as 0.0, so the two are one
    position, as they compare equal)."""
    n = positions.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int64)
    groups = 0
    for i in range(n):
        x, y, z = positions[i, 0], positions[i, 1], positions[i, 2]
        h = np.uint64(0)
        for a in range(3):
            b = bits[i, a] if positions[i, a] != 0.0 else np.uint64(0)
            h = _mix(h ^ b)
        h = np.int64(h & mask)
        while True:
            j = table[h]
            if j < 0:
                table[h] = i
                label[i] = groups
                groups += 1
                break
            if positions[j, 0] == x and positions[j, 1] == y and positions[j, 2] == z:
                label[i] = label[j]
                break
            h = (h + 1) & (size - 1)
    return groups


@njit
def _corner_terms(positions, faces, lo, hi, fn, angle):
    """Faces lo..hi-1: their unit normals (zero if degenerate) into ``fn`` and the angle
    at each corner k (between the edges to corners k + 1 and k + 2) into ``angle[:, k]``."""
    for f in range(lo, hi):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = _edge(positions, i0, i1)
        bx, by, bz = _edge(positions, i0, i2)
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        length = math.sqrt(cx * cx + cy * cy + cz * cz)
        if math.isfinite(length) and length > 1e-300:
            fn[f, 0], fn[f, 1], fn[f, 2] = cx / length, cy / length, cz / length
        else:
            fn[f, 0] = fn[f, 1] = fn[f, 2] = 0.0
        for k in range(3):
            p, q, r = faces[f, k], faces[f, (k + 1) % 3], faces[f, (k + 2) % 3]
            ax, ay, az = _edge(positions, p, q)
            bx, by, bz = _edge(positions, p, r)
            na = math.sqrt(ax * ax + ay * ay + az * az)
            nb = math.sqrt(bx * bx + by * by + bz * bz)
            c = (ax * bx + ay * by + az * bz) / (na * nb) if na * nb != 0.0 else 1.0
            if not math.isfinite(c):
                c = 1.0
            angle[f, k] = math.acos(min(1.0, max(-1.0, c)))


@njit
def _accumulate_normals(faces, label, groups, fn, angle, out):
    """Each face adds its unit normal times its corner's angle to the corner's position
    group, corner 0 of every face first, then 1, then 2 (the order of the numpy version
    this replaced); each vertex gets its group's sum, normalised ((0, 0, 1) if none)."""
    acc = np.zeros((groups, 3))
    m = faces.shape[0]
    for k in range(3):
        for f in range(m):
            g = label[faces[f, k]]
            a = angle[f, k]
            acc[g, 0] += fn[f, 0] * a
            acc[g, 1] += fn[f, 1] * a
            acc[g, 2] += fn[f, 2] * a
    for i in range(out.shape[0]):
        g = label[i]
        x, y, z = acc[g, 0], acc[g, 1], acc[g, 2]
        length = math.sqrt(x * x + y * y + z * z)
        if math.isfinite(length) and length > 1e-300:
            out[i, 0], out[i, 1], out[i, 2] = x / length, y / length, z / length
        else:
            out[i, 0], out[i, 1], out[i, 2] = 0.0, 0.0, 1.0


def used_vertices(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(k,) int64 the vertices ``faces`` (m, 3) use, ascending: ``np.unique(faces)``, from a
    mask instead of a sort (6 M faces: 0.05 s against 1.1 s)."""
    used = np.zeros(vertex_count, bool)
    used[np.asarray(faces).reshape(-1)] = True
    return np.flatnonzero(used)


def used_bounds(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) float64: the bounds of the vertices ``faces`` use, as
    ``positions[used_vertices(faces, len(positions))]``'s min and max, without that copy
    (faces must use at least one vertex)."""
    faces = np.asarray(faces)
    if len(faces) < KERNEL_ROWS or np.asarray(positions).dtype != np.float64:
        used = positions[used_vertices(faces, len(positions))]
        return used.min(axis=0), used.max(axis=0)
    lo, hi = np.empty(3), np.empty(3)
    _used_bounds(np.ascontiguousarray(positions), np.ascontiguousarray(faces, dtype=np.int64), lo, hi)
    if not (np.all(np.isfinite(lo) & np.isfinite(hi)) and np.all(lo != 0.0) and np.all(hi != 0.0)):
        # Which of 0.0 and -0.0 numpy's min and max return depends on where they lie in
        # its vector lanes: let numpy answer for bounds on zero (and NaN).
        used = positions[used_vertices(faces, len(positions))]
        return used.min(axis=0), used.max(axis=0)
    return lo, hi


@njit
def _used_bounds(positions, faces, lo, hi):
    """``used_bounds`` into ``lo``, ``hi``; a NaN coordinate makes its bounds NaN (the
    caller asks numpy then)."""
    n = positions.shape[0]
    for a in range(3):
        lo[a], hi[a] = np.inf, -np.inf
    for f in range(faces.shape[0]):
        for c in range(3):
            i = _vertex(faces[f, c], n)
            for a in range(3):
                x = positions[i, a]
                if x < lo[a] or x != x:
                    lo[a] = x
                if x > hi[a] or x != x:
                    hi[a] = x


def unit_or_zero(v: np.ndarray) -> np.ndarray:
    """Normalise rows of ``v`` (k, 3); rows that are zero, tiny or non-finite become zero."""
    v = np.asarray(v, dtype=np.float64)
    if v.ndim == 2 and v.shape[1] == 3 and len(v) >= KERNEL_ROWS:
        out = np.empty(v.shape)
        _unit_or_zero(np.ascontiguousarray(v), out)
        return out
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.linalg.norm(v, axis=1, keepdims=True)
        ok = np.isfinite(length) & (length > 1e-300)
        out = np.where(ok, v / np.where(ok, length, 1.0), 0.0)
    return out


@njit
def _unit_or_zero(v, out):
    """``unit_or_zero`` of (k, 3) rows into ``out``, as numpy rounds it: the length is
    sqrt((x^2 + y^2) + z^2) (``np.linalg.norm``'s order over three values)."""
    for i in range(v.shape[0]):
        x, y, z = v[i, 0], v[i, 1], v[i, 2]
        length = math.sqrt(x * x + y * y + z * z)
        if math.isfinite(length) and length > 1e-300:
            out[i, 0], out[i, 1], out[i, 2] = x / length, y / length, z / length
        else:
            out[i, 0] = out[i, 1] = out[i, 2] = 0.0


def outward_normals(mesh: MeshData, fn: np.ndarray) -> np.ndarray:
    """(m, 3) unit geometric normals ``fn`` turned to the side the vertex normals face: what
    "front" means for ``--ignore-backfaces``."""
    if len(mesh.faces) >= KERNEL_ROWS and np.asarray(fn).dtype == np.float64:
        fn = np.ascontiguousarray(fn)
        out = np.empty_like(fn)
        _outward_normals(np.ascontiguousarray(mesh.normals, dtype=np.float64),
                         np.ascontiguousarray(mesh.faces, dtype=np.int64), fn, out)
        return out
    mean_normal = mesh.normals[mesh.faces].sum(axis=1)
    return np.where(np.einsum("ij,ij->i", fn, mean_normal)[:, None] < 0.0, -fn, fn)


@njit
def _outward_normals(normals, faces, fn, out):
    """``outward_normals`` into ``out``: the corners' normals summed in order, their dot
    product with the face normal as numpy's einsum sums three products here ((x + z) + y;
    only its sign is used)."""
    n = normals.shape[0]
    for f in range(faces.shape[0]):
        i0, i1, i2 = _vertex(faces[f, 0], n), _vertex(faces[f, 1], n), _vertex(faces[f, 2], n)
        mx = normals[i0, 0] + normals[i1, 0] + normals[i2, 0]
        my = normals[i0, 1] + normals[i1, 1] + normals[i2, 1]
        mz = normals[i0, 2] + normals[i1, 2] + normals[i2, 2]
        d = fn[f, 0] * mx + fn[f, 2] * mz + fn[f, 1] * my
        if d < 0.0:
            out[f, 0], out[f, 1], out[f, 2] = -fn[f, 0], -fn[f, 1], -fn[f, 2]
        else:
            out[f, 0], out[f, 1], out[f, 2] = fn[f, 0], fn[f, 1], fn[f, 2]


def sanitize_normals(positions, faces, normals, warnings: dict, threads: int | None = None) -> np.ndarray:
    """Unit normals; zero-length or non-finite ones are replaced by smooth normals (counted)."""
    unit = unit_or_zero(normals)
    bad = ~np.any(unit != 0.0, axis=1)
    if bad.any():
        warnings["bad_file_normals"] = int(bad.sum())
        with np.errstate(invalid="ignore", over="ignore"):
            unit[bad] = smooth_normals(positions, faces, threads)[bad]
    return unit


def joined_parts(positions: list, faces: list, normals: list | None, uvs: list, tangents: list, part: list,
                 names: list, warnings: dict, *, name: str, source: str, threads: int | None = None) -> MeshData:
    """One ``MeshData`` from a file's parts, as every loader ends.

    positions, faces, uvs, tangents, part : per-part arrays ((n_i, 3), (m_i, 3) offset into
    the joined vertices, (n_i, 2) or None, (n_i, 4) or None, (m_i,) int32).  normals :
    per-part (n_i, 3) file normals, or None to compute smooth ones. The UVs are kept when
    every part has them (parts without are counted in ``warnings``), the tangents when every
    part has them as well. threads : for ``smooth_normals``.
    """
    # One part (every PLY, STL and OFF file) is taken as it is: np.vstack would copy it.
    positions = np.ascontiguousarray(positions[0]) if len(positions) == 1 else np.vstack(positions)
    faces = np.ascontiguousarray(faces[0]) if len(faces) == 1 else np.vstack(faces)
    if normals is not None:
        normals = np.ascontiguousarray(normals[0]) if len(normals) == 1 else np.vstack(normals)
        unit = sanitize_normals(positions, faces, normals, warnings, threads)
    else:
        with np.errstate(invalid="ignore", over="ignore"):
            unit = smooth_normals(positions, faces, threads)
    uv = None if any(u is None for u in uvs) else np.vstack(uvs)
    if uv is None and any(u is not None for u in uvs):
        warnings["parts_without_uv"] = sum(u is None for u in uvs)
    keep_tangents = uv is not None and bool(tangents) and all(t is not None for t in tangents)
    part = part[0] if len(part) == 1 else np.concatenate(part)
    return MeshData(positions=positions, faces=faces, normals=unit, uv=uv, part=part, name=name, source=source,
                    normals_from_file=normals is not None, warnings=warnings, part_names=tuple(names),
                    tangents=np.vstack(tangents) if keep_tangents else None)
