"""Tangent frames at surface points, and vectors into and out of tangent space.

Tangent space is MikkTSpace's: X along the tangent (+u), Y along the bitangent
sign * cross(N, T) (+v), Z along the normal. "opengl" stores +Y (glTF, Blender, Unity);
"directx" stores -Y (Unreal, Substance's default); nothing else differs.
"""

from __future__ import annotations

import math

import numpy as np

from aobake._jit import njit, njit_inline
from aobake.geometry import row_dot, unit_or_zero
from aobake.settings import CONVENTIONS

# A tangent whose component orthogonal to N is shorter than this (for a unit tangent: closer
# than 1e-8 rad to +-N) has no reliable direction left; the frame then comes from N alone.
_PARALLEL_EPS = 1e-8
# Vectors within this angle of N encode as exactly (0, 0, 1). A float32 copy of a float64
# unit vector is off by at most ~1e-7 rad, and 1e-6 rad is 30 times below a 16-bit code step
# (2 / 65535 ~ 3e-5), so the snap changes no code that a real direction would get, while
# keeping the flat texel off the rounding tie at 127.5 / 32767.5 (see ``to_tangent_space``).
FLAT_SNAP_RAD = 1e-6


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``aobake.sample.orthonormal_basis`` (Duff et al. 2017, JCGT 6(1)).

    n : (k, 3) float64 unit vectors. Returns t, b (k, 3) float64 with (t, b, n) right-handed
    and orthonormal. Branchless except for the sign; exact at n = (0, 0, +-1).
    """
    n = np.asarray(n, dtype=np.float64)
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    sign = np.copysign(1.0, nz)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], axis=1)
    bt = np.stack([b, sign + ny * ny * a, -ny], axis=1)
    return t, bt


def _unit_or(v: np.ndarray, fallback: np.ndarray, eps: float = 1e-300) -> tuple[np.ndarray, np.ndarray]:
    """Normalise the rows of v (k,3); rows with no usable length take ``fallback``'s rows.
    Returns (unit (k,3), ok (k,) bool: True where v itself was used)."""
    length = np.sqrt(row_dot(v, v))
    ok = np.isfinite(length) & (length > eps)
    safe = np.where(ok, length, 1.0)
    return np.where(ok[:, None], v / safe[:, None], fallback), ok


def texel_frames(tangents: np.ndarray, signs: np.ndarray, normals_corner: np.ndarray, face: np.ndarray,
                 bary: np.ndarray, *, face_normals: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-texel MikkTSpace frame, as a per-pixel MikkTSpace shader builds it.

    Parameters
    ----------
    tangents : (m, 3, 3) float64, per corner (``mesh.tangents.mikktspace``).
    signs : (m, 3) float64 in {-1, +1}, per corner.
    normals_corner : (m, 3, 3) float64, the corner normals (``normals[faces]``), the same ones
        MikkTSpace was given.
    face : (k,) int, the face of each texel.   bary : (k, 3) float, its barycentrics.
    face_normals : optional (m, 3) float64 geometric normals, the first fallback for a texel
        whose interpolated normal vanishes (as the baker's shading normal does).

    Returns
    -------
    T, B, N : (k, 3) float64, orthonormal. N = normalize(bary-weighted normal);
    T = normalize(t - (t.N) N) (Gram-Schmidt of the bary-weighted tangent);
    B = sign * cross(N, T), with the sign of the corner of largest barycentric weight (all
    corners of a triangle share the sign in a well-formed mesh; this picks one when not).

    Degenerate cases: a normal of zero length falls back to ``face_normals`` (if given), then
    to the normal of the corner of largest weight, then to +Z. A tangent that is zero or
    parallel to N (MikkTSpace leaves (1, 0, 0) on corners it cannot reach) is replaced by the
    tangent of the branchless basis of N (``orthonormal_basis``), so the frame is always finite.
    """
    tangents = np.asarray(tangents, dtype=np.float64)
    signs = np.asarray(signs, dtype=np.float64)
    normals_corner = np.asarray(normals_corner, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    m = tangents.shape[0]
    if tangents.shape != (m, 3, 3) or normals_corner.shape != (m, 3, 3) or signs.shape != (m, 3):
        raise ValueError(f"tangents and normals_corner must be (m, 3, 3) and signs (m, 3); got "
                         f"{tangents.shape}, {normals_corner.shape}, {signs.shape}")
    k = face.shape[0]
    if face.ndim != 1 or bary.shape != (k, 3):
        raise ValueError(f"face must be (k,) and bary (k, 3); got {face.shape}, {bary.shape}")
    if k and (face.min() < 0 or face.max() >= m):
        raise ValueError("face index outside the faces of the tangent data")

    t = np.einsum("kc,kcj->kj", bary, tangents[face])
    n = np.einsum("kc,kcj->kj", bary, normals_corner[face])
    corner = np.argmax(bary, axis=1)

    # Normal, with the fallbacks in order (each only where the previous one failed).
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (k, 3))
    fallback, _ = _unit_or(normals_corner[face, corner], up)
    if face_normals is not None:
        fallback, _ = _unit_or(np.asarray(face_normals, dtype=np.float64)[face], fallback)
    N, _ = _unit_or(n, fallback)

    # Tangent: Gram-Schmidt against N; zero or parallel tangents take the basis of N.
    onb_t, _ = orthonormal_basis(N)
    t_unit, t_ok = _unit_or(t, onb_t)
    t_perp = t_unit - row_dot(t_unit, N)[:, None] * N
    T, _ = _unit_or(t_perp, onb_t, eps=_PARALLEL_EPS)
    sign = np.where(signs[face, corner] < 0.0, -1.0, 1.0)
    B = sign[:, None] * np.cross(N, T)
    return T, B, N


def check_convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")


def to_tangent_space(vectors: np.ndarray, T: np.ndarray, B: np.ndarray, N: np.ndarray,
                     convention: str = "opengl") -> np.ndarray:
    """Express world/object-space vectors in a tangent frame, as a normal map stores them.

    vectors, T, B, N : (k, 3) float. Returns (k, 3) float64 unit vectors
    (v.T, +-v.B, v.N) / |...|, with Y negated for ``convention="directx"``.

    A vector within ``FLAT_SNAP_RAD`` of N (e.g. the bent normal of an unoccluded texel, which
    the baker sets to the shading normal and stores in float32) gives exactly (0, 0, 1). This
    matters: 0 encodes to 127.5 before rounding, exactly on a tie, so a component of -1e-17 from
    rounding would give code 127 instead of 128 in a flat area. A zero vector also gives
    (0, 0, 1) (no direction: the flat normal). Non-finite input raises ValueError.
    """
    check_convention(convention)
    v = np.asarray(vectors, dtype=np.float64)
    T, B, N = (np.asarray(a, dtype=np.float64) for a in (T, B, N))
    if v.ndim != 2 or v.shape[1] != 3 or not (T.shape == B.shape == N.shape == v.shape):
        raise ValueError(f"vectors, T, B, N must all be (k, 3); got {v.shape}, {T.shape}, {B.shape}, {N.shape}")
    if not np.isfinite(v).all():
        raise ValueError("to_tangent_space: vectors contain NaN or infinity")
    out = np.stack([row_dot(v, T), row_dot(v, B), row_dot(v, N)], axis=1)
    length = np.sqrt(row_dot(out, out))
    lateral = np.hypot(out[:, 0], out[:, 1])
    flat = (length == 0.0) | ((out[:, 2] > 0.0) & (lateral <= FLAT_SNAP_RAD * length))
    out /= np.where(flat, 1.0, length)[:, None]
    out[flat] = (0.0, 0.0, 1.0)
    if convention == "directx":
        out[:, 1] = -out[:, 1]
        out[flat, 1] = 0.0  # +0, not -0: the same bits as OpenGL's flat texel
    return out




def from_tangent_space(vectors: np.ndarray, T: np.ndarray, B: np.ndarray, N: np.ndarray,
                       convention: str = "opengl") -> np.ndarray:
    """Inverse of ``to_tangent_space``: (k, 3) tangent-space vectors -> unit object space."""
    v = np.asarray(vectors, dtype=np.float64)
    y = -v[:, 1:2] if convention == "directx" else v[:, 1:2]
    out = v[:, :1] * T + y * B + v[:, 2:3] * N
    return unit_or_zero(out)


def to_decoder_tangent_space(vectors: np.ndarray, tangent: np.ndarray, normal: np.ndarray, sign: np.ndarray,
                             convention: str = "opengl", fallback=None) -> np.ndarray:
    """Object-space unit vectors as a normal map stores them for the MikkTSpace pixel shader.

    That shader (mikktspace.h; Blender's Normal Map node, Unreal, Unity) decodes a stored
    (x, y, z) as normalize(x t + y b + z n) with t and n the bary-interpolated corner tangent
    and normal, unnormalised, and b = sign * cross(n, t). The stored vector is therefore
    M^-1 v normalised, M = [t | b | n] (what Blender's own normal bake computes): decoding it
    gives v back exactly, where an orthonormalised frame is off by the interpolated
    tangent's skew (0.05 degrees mean, 2 degrees at worst on a displaced spot).

    vectors, tangent, normal : (k, 3) float.  sign : (k,) +-1, the bitangent sign.
    fallback : (T, B, N) orthonormal frames for the texels whose M is singular (a tangent
    parallel to the normal, or zero), else those texels get ``to_tangent_space`` of the
    Gram-Schmidt frame. Returns (k, 3) float64 unit vectors, Y negated for "directx"; a
    vector within ``FLAT_SNAP_RAD`` of the decoded normal direction gives exactly (0, 0, 1).
    """
    check_convention(convention)
    v = np.asarray(vectors, np.float64)
    t = np.asarray(tangent, np.float64)
    n = np.asarray(normal, np.float64)
    b = np.asarray(sign, np.float64)[:, None] * np.cross(n, t)
    # M^-1 by its adjugate: the rows of the inverse of [t | b | n] are b x n, n x t, t x b
    # over det = t . (b x n). Only the direction counts, so det's sign is all that is kept.
    bn = np.cross(b, n)
    det = row_dot(t, bn)
    scale = np.sqrt(row_dot(t, t) * row_dot(b, b) * row_dot(n, n))
    ok = np.isfinite(det) & (np.abs(det) > 1e-9 * scale)
    out = np.stack([row_dot(bn, v), row_dot(np.cross(n, t), v), row_dot(np.cross(t, b), v)], axis=1)
    out *= np.sign(det)[:, None]
    if not ok.all():
        if fallback is None:
            nn = unit_or_zero(n[~ok])
            tt, bb = orthonormal_basis(np.where(row_dot(nn, nn)[:, None] > 0, nn, (0.0, 0.0, 1.0)))
            frame = (tt, bb, nn)
        else:
            frame = tuple(np.asarray(a, np.float64)[~ok] for a in fallback)
        out[~ok] = to_tangent_space(v[~ok], *frame, "opengl")
    length = np.sqrt(row_dot(out, out))
    lateral = np.hypot(out[:, 0], out[:, 1])
    flat = (length == 0.0) | ((out[:, 2] > 0.0) & (lateral <= FLAT_SNAP_RAD * length))
    out /= np.where(flat, 1.0, length)[:, None]
    out[flat] = (0.0, 0.0, 1.0)
    if convention == "directx":
        out[:, 1] = -out[:, 1]
        out[flat, 1] = 0.0
    return out


def decoder_tangent_space_at(vectors: np.ndarray, tangents: np.ndarray, signs: np.ndarray,
                             corner_normals: np.ndarray, face: np.ndarray, bary: np.ndarray,
                             convention: str, fallback) -> np.ndarray:
    """``to_decoder_tangent_space`` of ``vectors`` (k, 3) at the surface points (``face``
    (k,) int, ``bary`` (k, 3) float64) of a mesh's per-corner ``tangents``, ``signs`` and
    ``corner_normals`` (as ``texel_frames`` takes them), in one compiled pass: the same
    floats, bit for bit, as building the decoder frames with numpy and calling it.

    fallback : callable(rows) -> (T, B, N), the orthonormal frames of just those rows ((r,)
        int64 indices), for the texels whose M is singular; only called when some are, so a
        bake without a normal map never builds a frame it does not use.
    Returns (k, 3) float64.
    """
    check_convention(convention)
    v = np.ascontiguousarray(vectors, np.float64)
    face = np.ascontiguousarray(face, np.int64)
    bary = np.ascontiguousarray(bary, np.float64)
    out = np.empty((len(v), 3), np.float64)
    singular = np.zeros(len(v), np.bool_)
    _decoder_tangent_space(v, tangents, signs, corner_normals, face, bary, convention == "directx", out, singular)
    rows = np.flatnonzero(singular)
    if len(rows):
        # Row by row the same as the numpy path, which handles these few rows as it always did.
        t = np.einsum("kc,kcd->kd", bary[rows], tangents[face[rows]])
        n = np.einsum("kc,kcd->kd", bary[rows], corner_normals[face[rows]])
        sign = signs[face[rows], np.argmax(bary[rows], axis=1)]
        out[rows] = to_decoder_tangent_space(v[rows], t, n, np.where(sign < 0, -1.0, 1.0), convention,
                                             fallback=fallback(rows))
    return out


@njit_inline
def _dot3(ax, ay, az, bx, by, bz):
    # numpy's einsum "ij,ij->i" (``geometry.row_dot``) on rows of three adds the first and
    # the last product, then the middle one (its two-lane loop and tail): the same order
    # here keeps every bit of the numpy code this replaces (tests/test_tangent_outputs.py).
    return (ax * bx + az * bz) + ay * by


@njit
def _decoder_tangent_space(v, tangents, signs, corner_normals, face, bary, directx, out, singular):
    """``to_decoder_tangent_space`` row by row for ``decoder_tangent_space_at``, in numpy's
    order of operations; rows whose M is singular are only flagged in ``singular``."""
    for k in range(v.shape[0]):
        f = face[k]
        b0, b1, b2 = bary[k, 0], bary[k, 1], bary[k, 2]
        tx = b0 * tangents[f, 0, 0] + b1 * tangents[f, 1, 0] + b2 * tangents[f, 2, 0]
        ty = b0 * tangents[f, 0, 1] + b1 * tangents[f, 1, 1] + b2 * tangents[f, 2, 1]
        tz = b0 * tangents[f, 0, 2] + b1 * tangents[f, 1, 2] + b2 * tangents[f, 2, 2]
        nx = b0 * corner_normals[f, 0, 0] + b1 * corner_normals[f, 1, 0] + b2 * corner_normals[f, 2, 0]
        ny = b0 * corner_normals[f, 0, 1] + b1 * corner_normals[f, 1, 1] + b2 * corner_normals[f, 2, 1]
        nz = b0 * corner_normals[f, 0, 2] + b1 * corner_normals[f, 1, 2] + b2 * corner_normals[f, 2, 2]
        # The corner of largest weight (the first on a tie, as argmax) gives the sign.
        corner = 0
        if b1 > bary[k, corner]:
            corner = 1
        if b2 > bary[k, corner]:
            corner = 2
        sign = -1.0 if signs[f, corner] < 0 else 1.0
        # n x t, the bitangent b = sign (n x t), then b x n and t x b.
        ntx, nty, ntz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        bx, by, bz = sign * ntx, sign * nty, sign * ntz
        bnx, bny, bnz = by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx
        tbx, tby, tbz = ty * bz - tz * by, tz * bx - tx * bz, tx * by - ty * bx
        det = _dot3(tx, ty, tz, bnx, bny, bnz)
        scale = math.sqrt(_dot3(tx, ty, tz, tx, ty, tz) * _dot3(bx, by, bz, bx, by, bz)
                          * _dot3(nx, ny, nz, nx, ny, nz))
        if not (math.isfinite(det) and abs(det) > 1e-9 * scale):
            singular[k] = True
            continue
        vx, vy, vz = v[k, 0], v[k, 1], v[k, 2]
        s = 1.0 if det > 0.0 else -1.0
        ox = _dot3(bnx, bny, bnz, vx, vy, vz) * s
        oy = _dot3(ntx, nty, ntz, vx, vy, vz) * s
        oz = _dot3(tbx, tby, tbz, vx, vy, vz) * s
        length = math.sqrt(_dot3(ox, oy, oz, ox, oy, oz))
        lateral = math.hypot(ox, oy)
        if length == 0.0 or (oz > 0.0 and lateral <= FLAT_SNAP_RAD * length):
            out[k, 0], out[k, 1], out[k, 2] = 0.0, 0.0, 1.0
            continue
        ox, oy, oz = ox / length, oy / length, oz / length
        out[k, 0], out[k, 1], out[k, 2] = ox, -oy if directx else oy, oz
