"""Sampling tangent-space normal maps and combining a base map with a tiled detail map.

Tangent-space normals here are (k, 3) float64 in the MikkTSpace frame (X = T, +u; Y = B, +v;
Z = N), whatever the file convention: "directx" images store -Y and are flipped on reading
and on writing (docs/conventions.md (b)). Images follow aobake's texel
convention: row 0 is the top, texel (r, c) has its centre at u = (c + 0.5) / W,
v = 1 - (r + 0.5) / H.

Two ways of putting a detail normal n2 on top of a base normal n1:

* ``detail_basis`` (the "basis" method): perturb the frame by n1 (new normal
  N' = n1.x T + n1.y B + n1.z N, then Gram-Schmidt of B against N'), then perturb that frame
  by n2. This is what a shader does when it applies a second normal map in the frame the
  first one produced.
* ``detail_rnm``: reoriented normal mapping (Barre-Brisebois and Hill 2012, "Blending in
  Detail"), which rotates n2 by the *shortest-arc* rotation taking +Z to n1.

They agree exactly when n1 or n2 is (0, 0, 1), and when n1 lies in the T-N or B-N plane
(n1.x = 0 or n1.y = 0): there the Gram-Schmidt frame is the shortest-arc rotation of the old
one. Otherwise the Gram-Schmidt frame is additionally twisted about N' (it keeps B' in the
plane of B and N'), so the two results differ by that twist applied to n2's tilt. Measured
on 200,000 random pairs per row (seed 0, ``tests/test_normalmap.py::test_basis_vs_rnm_figures``),
angle between the two results, in degrees:

=============================================  ========  ========  =======
n1 and n2 both drawn from                      median    99th pc   max
=============================================  ========  ========  =======
cosine-weighted hemisphere                     3.09      32.8      69.5
uniform on the cap of tilt <= 45 deg           1.02      5.55      6.89
uniform on the cap of tilt <= 30 deg           0.309     1.63      2.03
uniform on the cap of tilt <= 10 deg           0.0116    0.0604    0.0752
=============================================  ========  ========  =======

The difference grows roughly with the cube of the tilt (the twist is second order in n1's
tilt, and it moves n2 in proportion to n2's tilt). For detail and base maps within 10 deg
of flat it stays below a fifth of the 8-bit quantisation error (0.385 deg worst); with
steeper normals the methods visibly differ, and RNM is the one that is independent of how
the tangent frame is oriented about N (the basis method favours B).
"""

from __future__ import annotations

import numpy as np

from aobake.core.frames import check_convention, orthonormal_basis
from aobake.geometry import row_dot
from aobake.settings import CONVENTIONS

# |B - (B.N') N'| below this (B within ~1e-6 rad of +-N') leaves B' too ill-determined to use
# (a direction error of up to 1e-16 / 1e-6 = 1e-10 rad is fine; far below it grows fast).
_ILL_CONDITIONED = 1e-6
_Z = np.array([0.0, 0.0, 1.0])

__all__ = ["CONVENTIONS", "sample_normal_map", "perturb", "detail_basis", "detail_basis_tangent",
           "detail_rnm", "compose_normal_maps"]


def _normalize(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of v (k,3) made unit; rows already unit to rounding are returned bit for bit (so
    exact identities survive), rows with no length take ``fallback`` ((3,) or (k,3))."""
    sq = row_dot(v, v)
    ok = np.isfinite(sq) & (sq > 1e-300)
    keep = np.abs(sq - 1.0) <= 4.0 * np.finfo(np.float64).eps
    scale = np.where(keep | ~ok, 1.0, 1.0 / np.sqrt(np.where(ok, sq, 1.0)))
    return np.where(ok[:, None], v * scale[:, None], np.broadcast_to(fallback, v.shape))


def _image_vectors(image: np.ndarray, signed: bool) -> np.ndarray:
    """(H, W, 3|4) image -> (H, W, 3) float64 raw vectors (decoded, not normalised)."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"a normal map must be an (H, W, 3) or (H, W, 4) image, got shape {image.shape}; "
                         "two-channel (RG) maps need their Z reconstructed first")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"empty normal map {image.shape}")
    rgb = image[:, :, :3]
    if rgb.dtype in (np.uint8, np.uint16):
        rgb = rgb.astype(np.float64) / np.iinfo(rgb.dtype).max
        signed = False  # integer codes are always unorm
    else:
        rgb = rgb.astype(np.float64)
    if not np.isfinite(rgb).all():
        raise ValueError("normal map contains NaN or infinity")
    return rgb if signed else rgb * 2.0 - 1.0


def _tiling(tiling) -> np.ndarray:
    t = np.broadcast_to(np.asarray(tiling, dtype=np.float64), (2,))
    if not (np.isfinite(t).all() and (t > 0).all()):
        raise ValueError(f"tiling must be positive and finite, got {tiling!r}")
    return t


def _bilinear(vectors: np.ndarray, uv: np.ndarray, tiling) -> np.ndarray:
    """Bilinear, repeat-wrapped lookup of (H, W, 3) vectors at (k, 2) uv (v up) times tiling."""
    h, w = vectors.shape[:2]
    t = uv * _tiling(tiling)
    t = t - np.floor(t)  # wrap first so large tilings lose no precision in the texel index
    x = t[:, 0] * w - 0.5  # continuous column: texel c spans [c - 0.5, c + 0.5] around c
    y = (1.0 - t[:, 1]) * h - 0.5  # continuous row, row 0 at the top
    c0, r0 = np.floor(x), np.floor(y)
    fx, fy = (x - c0)[:, None], (y - r0)[:, None]
    c0 = c0.astype(np.int64) % w
    r0 = r0.astype(np.int64) % h
    c1, r1 = (c0 + 1) % w, (r0 + 1) % h
    top = vectors[r0, c0] * (1.0 - fx) + vectors[r0, c1] * fx
    bottom = vectors[r1, c0] * (1.0 - fx) + vectors[r1, c1] * fx
    return top * (1.0 - fy) + bottom * fy


def sample_normal_map(image: np.ndarray, uv: np.ndarray, tiling=1.0, convention: str = "opengl", *,
                      signed: bool = False) -> np.ndarray:
    """Bilinearly sample a tangent-space normal map (repeat wrapping) at texture coordinates.

    image : (H, W, 3|4) float in [0, 1] (decoded n = 2x - 1), or in [-1, 1] with
        ``signed=True``, or uint8/uint16 codes; alpha is ignored. Anything else raises
        ValueError.
    uv : (k, 2) float, v up. tiling : scalar or (2,) repeats per unit uv (the map is looked up
        at uv * tiling).
    convention : the image's: "directx" images have Y flipped back after decoding.

    Returns (k, 3) float64 unit normals in the (T, B, N) frame. The decoded vectors are
    filtered, then renormalised (a filtered result of zero length, from opposed texels, gives
    (0, 0, 1)).
    """
    check_convention(convention)
    vectors = _image_vectors(image, signed)
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must be (k, 2), got {uv.shape}")
    if not np.isfinite(uv).all():
        raise ValueError("uv contains NaN or infinity")
    n = _bilinear(vectors, uv, tiling)
    if convention == "directx":
        n[:, 1] = -n[:, 1]
    return _normalize(n, _Z)


def perturb(T: np.ndarray, B: np.ndarray, N: np.ndarray, n1: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply a tangent-space normal n1 to the frame (T, B, N) and rebuild an orthonormal frame.

    T, B, N : (k, 3) float64 orthonormal (either handedness). n1 : (k, 3) or (3,) float.
    Returns T', B', N' (k, 3) float64, orthonormal, with the handedness of the input frame:

    * N' = normalize(n1.x T + n1.y B + n1.z N) (N itself where that has no length);
    * B' = normalize(B - (B.N') N'), T' = h cross(B', N') with h = +1 for a right-handed input
      frame (cross(T, B) = N) and -1 for a left-handed one (MikkTSpace sign -1); for h = +1
      this is T' = cross(B', N'), which lies on the same side as T;
    * where B is within ~1e-6 rad of +-N' (ill-conditioned), T instead:
      T' = normalize(T - (T.N') N'), B' = h cross(N', T');
    * if both are (they cannot be for an orthonormal input), the branchless basis of N'.
    """
    T, B, N = (np.asarray(a, dtype=np.float64) for a in (T, B, N))
    n1 = np.broadcast_to(np.asarray(n1, dtype=np.float64), T.shape)
    if not (T.ndim == 2 and T.shape[1] == 3 and T.shape == B.shape == N.shape):
        raise ValueError(f"T, B, N must be (k, 3); got {T.shape}, {B.shape}, {N.shape}")
    h = np.where(row_dot(np.cross(T, B), N) < 0.0, -1.0, 1.0)[:, None]
    Np = _normalize(n1[:, :1] * T + n1[:, 1:2] * B + n1[:, 2:] * N, N)

    b_perp = B - row_dot(B, Np)[:, None] * Np
    t_perp = T - row_dot(T, Np)[:, None] * Np
    b_len = np.sqrt(row_dot(b_perp, b_perp))
    t_len = np.sqrt(row_dot(t_perp, t_perp))
    use_b = b_len > _ILL_CONDITIONED
    use_t = ~use_b & (t_len > _ILL_CONDITIONED)

    onb_t, onb_b = orthonormal_basis(Np)
    Bb = b_perp / np.where(use_b, b_len, 1.0)[:, None]
    Tt = t_perp / np.where(use_t, t_len, 1.0)[:, None]
    Tp = np.where(use_b[:, None], h * np.cross(Bb, Np), np.where(use_t[:, None], Tt, onb_t))
    Bp = np.where(use_b[:, None], Bb, np.where(use_t[:, None], h * np.cross(Np, Tt), h * onb_b))
    return Tp, Bp, Np


def detail_basis(T: np.ndarray, B: np.ndarray, N: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """The basis method: ``perturb`` by the base normal n1, then by the detail normal n2.

    T, B, N : (k, 3) float64 frame; n1, n2 : (k, 3) tangent-space normals. Returns the final
    normal (k, 3) float64 in the space of T, B, N (world/object). To compare it with
    ``detail_rnm``, express it in the original frame: ``encode.to_tangent_space(result, T, B,
    N)``, which equals ``detail_basis_tangent(n1, n2)`` (the method is frame-independent).
    """
    frame = perturb(T, B, N, n1)
    return perturb(*frame, n2)[2]


def detail_basis_tangent(n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """``detail_basis`` in the identity frame: (k, 3) tangent-space n1, n2 -> (k, 3) float64
    combined normal, in the original tangent space (directly comparable with ``detail_rnm``)."""
    n1 = np.asarray(n1, dtype=np.float64)
    eye = np.eye(3)
    T, B, N = (np.broadcast_to(eye[i], n1.shape) for i in range(3))
    return detail_basis(T, B, N, n1, n2)


def detail_rnm(n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """Reoriented normal mapping (Barre-Brisebois and Hill 2012, "Blending in Detail").

    n1 (base), n2 (detail) : (k, 3) or (3,) float unit tangent-space normals. Returns (k, 3)
    float64: n2 rotated by the shortest-arc rotation taking (0, 0, 1) to n1.

    The published form is t = n1 + (0,0,1), u = n2 * (-1,-1,1), r = t dot(t,u) / t.z - u,
    normalised. It is evaluated here in an algebraically identical way that keeps the two
    identities exact: r.z = dot(n1, u) and r.xy = n1.xy s - u.xy with
    s = u.z + (n1.x u.x + n1.y u.y) / (1 + n1.z). So n2 = (0,0,1) returns n1 and
    n1 = (0,0,1) returns n2 bit for bit (the sum (n1.z + 1) - 1 of the published form would
    round). n1 = (0,0,-1), where the rotation is not unique, rotates by 180 deg about X.
    """
    n1 = np.asarray(n1, dtype=np.float64)
    n2 = np.asarray(n2, dtype=np.float64)
    n1, n2 = np.broadcast_arrays(np.atleast_2d(n1), np.atleast_2d(n2))
    ux, uy, uz = -n2[:, 0], -n2[:, 1], n2[:, 2]
    tz = 1.0 + n1[:, 2]
    ok = tz > 0.0
    s = uz + (n1[:, 0] * ux + n1[:, 1] * uy) / np.where(ok, tz, 1.0)
    r = np.stack([n1[:, 0] * s - ux, n1[:, 1] * s - uy, n1[:, 0] * ux + n1[:, 1] * uy + n1[:, 2] * uz], axis=1)
    flipped = np.stack([n2[:, 0], -n2[:, 1], -n2[:, 2]], axis=1)
    r = np.where(ok[:, None], r, flipped)
    return _normalize(r, n1)


def compose_normal_maps(base: np.ndarray, detail: np.ndarray, tiling=1.0, method: str = "basis",
                        convention: str = "opengl") -> np.ndarray:
    """Combine a base normal map with a tiled detail map, on the base map's grid.

    base : (H, W, 3|4), detail : (H2, W2, 3|4), both float in [0, 1] (or uint8/uint16 codes)
    in the same ``convention``. The detail map is sampled bilinearly (repeat) at
    uv * tiling of each base texel centre; the base texel is used as it is.
    method : "basis" (``detail_basis``) or "rnm" (``detail_rnm``).
    Returns (H, W, 3) float32 in [0, 1] (n * 0.5 + 0.5) in ``convention``; quantise with
    ``encode.encode_unorm(2 * result - 1, bits, signed=True)`` or write it directly.
    """
    check_convention(convention)
    if method not in ("basis", "rnm"):
        raise ValueError(f"method must be 'basis' or 'rnm', got {method!r}")
    base_v = _image_vectors(base, False)
    _image_vectors(detail, False)  # validate before any work
    h, w = base_v.shape[:2]
    rows, cols = np.divmod(np.arange(h * w), w)
    uv = np.stack([(cols + 0.5) / w, 1.0 - (rows + 0.5) / h], axis=1)
    n1 = base_v.reshape(-1, 3).copy()
    if convention == "directx":
        n1[:, 1] = -n1[:, 1]
    n1 = _normalize(n1, _Z)
    n2 = sample_normal_map(detail, uv, tiling, convention)
    out = detail_rnm(n1, n2) if method == "rnm" else detail_basis_tangent(n1, n2)
    if convention == "directx":
        out[:, 1] = -out[:, 1]
    return (out * 0.5 + 0.5).reshape(h, w, 3).astype(np.float32)
