"""Rasterising the UV layout: which surface point each texel bakes.

Image convention (used everywhere in aobake): images are (H, W) arrays indexed [row, col];
row 0 is the top of the image. The centre of texel (r, c) is at

    u = (c + 0.5) / W,    v = 1 - (r + 0.5) / H

so v = 1 is the top row, as DCC tools and OBJ UVs expect. In continuous texel coordinates
x = u W - 0.5, y = (1 - v) H - 0.5 the centre of texel (r, c) is (x, y) = (c, r).

Two passes:

1. every texel whose centre lies inside a UV triangle takes that triangle (the lowest face
   index wins where UVs overlap; such texels are counted, each once) and the barycentrics
   of its centre;
2. every texel still empty whose square a triangle partly covers (chart borders) takes the
   nearest such triangle and the barycentrics of the nearest point of it, moved just inside
   (``BORDER_INSET``), so bilinear filtering never reads an unbaked texel.

UVs outside [0, 1] wrap around (repeat addressing, as a renderer samples them by default).
UV triangles of zero area are skipped and counted.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from aobake._jit import njit, njit_inline

# Twice the signed area, in texel units, below which a UV triangle counts as degenerate.
_MIN_AREA2 = 1e-12

#: A border texel's point (pass 2) is moved this share of the way from the nearest point of
#: its triangle towards the triangle's centroid. The nearest point lies on an edge, and a
#: chart's border edge is often a crease (xatlas cuts charts there): on the edge, the ray
#: origin, moved along the face's normal, lands on the plane of the face across the crease,
#: or behind it where that face leans over even a little (fandisk's 90.0x degree steps), and
#: every ray is blocked (issue 25: 31 to 101 black border texels on fandisk's unwrap, black
#: ones on beetle, beast, Suzanne). Inset by ~1e-3 of the face's size, the point is off the
#: crease and still a small fraction of a texel from the nearest point; where the face across
#: it still lies within the offset step, the origin probe (``trace.origin_steps``) stops
#: short of it.
BORDER_INSET = 2.0 ** -10


@dataclass
class SurfacePoints:
    """Several surface points per texel (supersampling): texel j's points are
    ``start[j]..start[j+1]-1``.

    start : (k+1,) int64.  face : (p,) int64.  bary : (p, 3) float64.
    """

    start: np.ndarray
    face: np.ndarray
    bary: np.ndarray


@dataclass
class Prepared:
    """A UV layout in continuous texel coordinates (``prepare``), made once per bake.

    tri : (m, 3, 2) float64.  usable : (m,) bool, False for non-finite or zero-area UV
    triangles.  degenerate_uv_faces, outside_unit_faces : counts for the report.
    """

    tri: np.ndarray
    usable: np.ndarray
    degenerate_uv_faces: int
    outside_unit_faces: int


@dataclass
class TexelSet:
    """The texels to bake and where on the surface each one lies.

    index : (k,) int64
        Linear texel index r * W + c, ascending.
    face : (k,) int64
        Triangle each texel bakes.
    bary : (k, 3) float64
        Barycentric coordinates of the baked point in that triangle (sum 1, each >= 0).
    shape : (H, W)
    overlapped : int
        Distinct texels whose centre (supersampled: any of whose sample points) lies inside
        two different UV triangles, strictly inside at least one of them; a centre on an
        edge or vertex that adjacent triangles share is not counted.
    degenerate_uv_faces : int
        Faces skipped because their UV triangle has no area.
    outside_unit_faces : int
        Faces with a UV outside [0, 1] (wrapped).
    """

    index: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    shape: tuple[int, int]
    overlapped: int = 0
    degenerate_uv_faces: int = 0
    outside_unit_faces: int = 0
    #: Supersampling: the texels' ``SurfacePoints``, or None for one point per texel (``face``
    #: and ``bary``, which are then also the texel's representative point).
    positions: SurfacePoints | None = None
    #: High-to-low: (k,) int64 / (k, 3) float64, the texel's own low-poly point when
    #: ``face``/``bary`` (and ``positions``) lie on the high mesh; None otherwise.
    frame_face: np.ndarray | None = None
    frame_bary: np.ndarray | None = None
    #: High-to-low: (k,) float64 signed distance from the texel's low point to the high
    #: surface along the projection, scene units, outward positive (the mean over the points
    #: that hit when supersampling); None otherwise.
    height: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.index)

    def mask(self) -> np.ndarray:
        """(H, W) bool: True where a texel is baked."""
        m = np.zeros(self.shape[0] * self.shape[1], dtype=bool)
        m[self.index] = True
        return m.reshape(self.shape)

    def points(self) -> SurfacePoints:
        """The surface points of the texels: ``positions``, or each texel's own point."""
        if self.positions is not None:
            return self.positions
        return SurfacePoints(np.arange(self.count + 1, dtype=np.int64), self.face, self.bary)

    def on_faces(self, face_map: np.ndarray) -> "TexelSet":
        """The same texels with face numbers ``face_map[face]`` (a UDIM tile's subset of
        faces mapped back to the mesh's)."""
        positions = self.positions
        if positions is not None:
            positions = SurfacePoints(positions.start, face_map[positions.face], positions.bary)
        return dataclasses.replace(self, face=face_map[self.face], positions=positions)

    @classmethod
    def joined(cls, sets: list["TexelSet"]) -> "TexelSet":
        """The texels of ``sets`` (of one image, in ascending order one after the other) as one
        set, their surface points with them; the raster's counts are not kept."""
        first = sets[0]
        if len(sets) == 1:
            return first
        positions = None
        if first.positions is not None:
            starts, offset = [np.zeros(1, np.int64)], 0
            for t in sets:
                starts.append(t.positions.start[1:] + offset)
                offset += int(t.positions.start[-1])
            positions = SurfacePoints(np.concatenate(starts), np.concatenate([t.positions.face for t in sets]),
                                      np.concatenate([t.positions.bary for t in sets]))
        extra = {}
        for name in ("frame_face", "frame_bary", "height"):
            if getattr(first, name) is not None:
                extra[name] = np.concatenate([getattr(t, name) for t in sets])
        return cls(np.concatenate([t.index for t in sets]), np.concatenate([t.face for t in sets]),
                   np.concatenate([t.bary for t in sets]), first.shape, positions=positions, **extra)

    def subset(self, sel: np.ndarray) -> "TexelSet":
        """The texels ``sel`` (ascending indices into this set), their surface points with them."""
        positions = None
        if self.positions is not None:
            start, face, bary = self.positions.start, self.positions.face, self.positions.bary
            counts = start[sel + 1] - start[sel]
            points = (np.repeat(start[sel] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
                      + np.arange(counts.sum()))
            positions = SurfacePoints(np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), face[points],
                                      bary[points])
        frames = {}
        if self.frame_face is not None:
            frames = {"frame_face": self.frame_face[sel], "frame_bary": self.frame_bary[sel]}
        if self.height is not None:
            frames["height"] = self.height[sel]
        return dataclasses.replace(self, index=self.index[sel], face=self.face[sel], bary=self.bary[sel],
                                   positions=positions, **frames)


def prepare(uv: np.ndarray, faces: np.ndarray, shape: tuple[int, int]) -> Prepared:
    """UV triangles in continuous texel coordinates, once per bake.

    Unusable faces are those with non-finite UVs or a UV triangle of no area.
    """
    h, w = shape
    corners = uv[faces]  # (m, 3, 2)
    tri = np.empty_like(corners)
    tri[..., 0] = corners[..., 0] * w - 0.5
    tri[..., 1] = (1.0 - corners[..., 1]) * h - 0.5
    finite = np.isfinite(tri).all(axis=(1, 2))
    tri[~finite] = 0.0
    area2 = ((tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
             - (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1]))
    usable = finite & (np.abs(area2) >= _MIN_AREA2)
    return Prepared(tri, usable, int(np.count_nonzero(~usable)),
                    int(np.count_nonzero(finite & ((corners < 0.0) | (corners > 1.0)).any(axis=(1, 2)))))


def rasterize(uv: np.ndarray, faces: np.ndarray, shape: tuple[int, int], rows: tuple[int, int] | None = None,
              prepared: Prepared | None = None) -> TexelSet:
    """Find the texels covered by the UV triangles, in the band of image rows ``rows``.

    uv : (n, 2) float64, v up.   faces : (m, 3) int64.   shape : (H, W).
    rows : (r0, r1), the band [r0, r1) of rows to rasterise (default: all). Memory is
        proportional to the band, so a bake can go band by band at any resolution.
    prepared : the result of ``prepare`` for these arguments, to skip recomputing it.
    """
    return _rasterize(uv, faces, shape, rows, prepared)[0]


def _rasterize(uv, faces, shape, rows, prepared) -> tuple[TexelSet, np.ndarray]:
    """``rasterize``, and the band's (n,) bool overlap flags (``_inside_pass``) for the
    supersampled path, which counts them per output texel."""
    h, w = shape
    r0, r1 = rows if rows is not None else (0, h)
    prepared = prepared if prepared is not None else prepare(uv, faces, shape)
    tri, usable = prepared.tri, prepared.usable
    n = (r1 - r0) * w
    owner = np.full(n, -1, dtype=np.int64)
    overlap = np.zeros(n, dtype=np.bool_)
    overlapped = _inside_pass(tri, usable, h, w, r0, r1, owner, overlap)
    inside = owner >= 0
    dist = np.full(n, np.inf, dtype=np.float64)
    _border_pass(tri, usable, h, w, r0, r1, owner, dist)
    local = np.flatnonzero(owner >= 0)
    face = owner[local]
    index = local + r0 * w
    bary = _barycentrics(tri, index, face, inside[local], (h, w))
    return TexelSet(index, face, bary, (h, w), int(overlapped), prepared.degenerate_uv_faces,
                    prepared.outside_unit_faces), overlap


def rasterize_supersampled(uv: np.ndarray, faces: np.ndarray, shape: tuple[int, int], factor: int,
                           rows: tuple[int, int], prepared_fine: Prepared | None = None) -> TexelSet:
    """Texels of rows ``rows`` with ``factor`` x ``factor`` surface points each.

    The UV layout is rasterised at ``factor`` times the resolution; each fine texel that a
    triangle covers gives its coarse texel one surface point (its centre inside a triangle,
    or the nearest point of a triangle partly covering it, as in ``rasterize``). Points on no
    triangle are dropped, so every point lies on the surface. A coarse texel is baked when
    any of its fine texels is, which is exactly when a triangle covers part of its square.
    Each texel's points are ordered from its centre outwards; the first is its
    representative point (``face``, ``bary``) for tangent frames and normal maps.
    """
    h, w = shape
    r0, r1 = rows
    fh, fw = factor * h, factor * w
    fine, fine_overlap = _rasterize(uv, faces, (fh, fw), (factor * r0, factor * r1), prepared_fine)
    fr, fc = np.divmod(fine.index, fw)
    parent = (fr // factor) * w + fc // factor
    sr, sc = fr % factor, fc % factor
    centre = (factor - 1) / 2.0
    ring = np.abs(sr - centre) + np.abs(sc - centre)
    order = np.lexsort((sr * factor + sc, ring, parent))
    parent = parent[order]
    face, bary = fine.face[order], fine.bary[order]
    index, first = np.unique(parent, return_index=True)
    start = np.append(first, len(parent)).astype(np.int64)
    # An output texel overlaps where any of its sample points lies inside two faces: counted
    # once per output texel, not per sample (dividing the fine count by factor² undercounts a
    # texel whose samples overlap only in part).
    ofr, ofc = np.divmod(np.flatnonzero(fine_overlap) + factor * r0 * fw, fw)
    overlapped = len(np.unique((ofr // factor) * w + ofc // factor))
    return TexelSet(index.astype(np.int64), face[first], bary[first], shape, overlapped,
                    fine.degenerate_uv_faces, fine.outside_unit_faces, positions=SurfacePoints(start, face, bary))


@njit
def _wrap(i, n):
    i = i % n
    return i + n if i < 0 else i


@njit_inline
def _edge(ax, ay, bx, by, px, py):
    """The edge function of a -> b at p, twice the signed area of (a, b, p), computed from
    the lexicographically lower end: a shared edge seen from its two faces gives exactly
    opposite values (with the same rounding), so no texel centre is inside both faces or
    neither by rounding alone (a watertight rule, as in GPU rasterisers)."""
    if ax < bx or (ax == bx and ay < by):
        return (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    return -((ax - bx) * (py - by) - (ay - by) * (px - bx))


@njit
def _inside_pass(tri, usable, h, w, r0, r1, owner, overlap):
    """Claim every texel of rows [r0, r1) whose centre is inside a triangle; first face wins.

    ``overlap[t]`` is set where two different faces claim texel t's centre and at least one
    of them holds it strictly inside: the faces' interiors then overlap there. A centre on
    the edge (or vertex) that adjacent faces share is on the boundary of each and is not an
    overlap. Returns the number of texels set (each texel once, however many faces).
    """
    strict_owner = np.full(owner.shape[0], -1, dtype=np.int64)  # first face strictly inside
    overlapped = 0
    for f in range(tri.shape[0]):
        if not usable[f]:
            continue
        x0, y0 = tri[f, 0, 0], tri[f, 0, 1]
        x1, y1 = tri[f, 1, 0], tri[f, 1, 1]
        x2, y2 = tri[f, 2, 0], tri[f, 2, 1]
        area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        s = 1.0 if area2 > 0 else -1.0  # mirrored UVs have negative area
        c_lo = int(np.ceil(min(x0, x1, x2)))
        c_hi = int(np.floor(max(x0, x1, x2)))
        r_lo = int(np.ceil(min(y0, y1, y2)))
        r_hi = int(np.floor(max(y0, y1, y2)))
        # A triangle larger than the texture covers every texel at most once per wrap.
        c_hi = min(c_hi, c_lo + 4 * w)
        r_hi = min(r_hi, r_lo + 4 * h)
        for copy in range(r_lo // h, r_hi // h + 1):
            for r in range(max(r_lo, copy * h + r0), min(r_hi, copy * h + r1 - 1) + 1):
                row = (r - copy * h - r0) * w
                fr = np.float64(r)
                for c in range(c_lo, c_hi + 1):
                    fc = np.float64(c)
                    e0 = s * _edge(x1, y1, x2, y2, fc, fr)
                    e1 = s * _edge(x2, y2, x0, y0, fc, fr)
                    e2 = s * _edge(x0, y0, x1, y1, fc, fr)
                    if e0 < 0.0 or e1 < 0.0 or e2 < 0.0:
                        continue
                    t = row + _wrap(c, w)
                    is_strict = e0 > 0.0 and e1 > 0.0 and e2 > 0.0
                    # Faces come in order, so every earlier claim of t is by another face
                    # once owner[t] != f (a wrapped face may claim t twice itself).
                    if owner[t] < 0:
                        owner[t] = f
                    elif not overlap[t] and ((is_strict and owner[t] != f)
                                             or (strict_owner[t] >= 0 and strict_owner[t] != f)):
                        overlap[t] = True
                        overlapped += 1
                    if is_strict and strict_owner[t] < 0:
                        strict_owner[t] = f
    return overlapped


@njit
def _point_segment(px, py, ax, ay, bx, by):
    """Squared distance from p to segment ab and the parameter t of the nearest point."""
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0.0 else ((px - ax) * dx + (py - ay) * dy) / ll
    t = min(1.0, max(0.0, t))
    qx, qy = ax + t * dx - px, ay + t * dy - py
    return qx * qx + qy * qy, t


@njit
def _border_pass(tri, usable, h, w, r0, r1, owner, dist):
    """Give every still-empty texel that a triangle partly covers to the nearest triangle.

    Overlap of the texel square with the triangle is decided exactly with the separating
    axis theorem (axes: the square's two and the triangle's three edge normals).
    """
    claimed = owner >= 0
    for f in range(tri.shape[0]):
        if not usable[f]:
            continue
        x0, y0 = tri[f, 0, 0], tri[f, 0, 1]
        x1, y1 = tri[f, 1, 0], tri[f, 1, 1]
        x2, y2 = tri[f, 2, 0], tri[f, 2, 1]
        area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        s = 1.0 if area2 > 0 else -1.0
        xmin, xmax = min(x0, x1, x2), max(x0, x1, x2)
        ymin, ymax = min(y0, y1, y2), max(y0, y1, y2)
        c_lo = int(np.floor(xmin - 0.5))
        c_hi = min(int(np.ceil(xmax + 0.5)), c_lo + 4 * w)
        r_lo = int(np.floor(ymin - 0.5))
        r_hi = min(int(np.ceil(ymax + 0.5)), r_lo + 4 * h)
        for copy in range(r_lo // h, r_hi // h + 1):
            for r in range(max(r_lo, copy * h + r0), min(r_hi, copy * h + r1 - 1) + 1):
                if r + 0.5 <= ymin or r - 0.5 >= ymax:
                    continue
                row = (r - copy * h - r0) * w
                for c in range(c_lo, c_hi + 1):
                    if c + 0.5 <= xmin or c - 0.5 >= xmax:
                        continue
                    t = row + _wrap(c, w)
                    if claimed[t]:
                        continue
                    # Edge functions are lengths times |edge|; the square's half-extent along
                    # the edge normal is 0.5 (|nx| + |ny|) in the same units.
                    sep = False
                    for k in range(3):
                        ax, ay = tri[f, (k + 1) % 3, 0], tri[f, (k + 1) % 3, 1]
                        bx, by = tri[f, (k + 2) % 3, 0], tri[f, (k + 2) % 3, 1]
                        nx, ny = -(by - ay) * s, (bx - ax) * s  # inward normal
                        e = nx * (c - ax) + ny * (r - ay)
                        if e + 0.5 * (abs(nx) + abs(ny)) <= 0.0:
                            sep = True
                            break
                    if sep:
                        continue
                    d = np.inf
                    # As floats: integer texel coordinates would compile a second _point_segment.
                    fc, fr = np.float64(c), np.float64(r)
                    for k in range(3):
                        dk, _ = _point_segment(fc, fr, tri[f, k, 0], tri[f, k, 1], tri[f, (k + 1) % 3, 0],
                                               tri[f, (k + 1) % 3, 1])
                        d = min(d, dk)
                    if d < dist[t]:
                        dist[t] = d
                        owner[t] = f


def _barycentrics(tri, index, face, inside, shape):
    out = np.empty((len(index), 3), dtype=np.float64)
    _barycentrics_kernel(tri, index, face, inside, shape[1], shape[0], out)
    return out


@njit
def _barycentrics_kernel(tri, index, face, inside, w, h, out):
    """Barycentrics of each texel's centre (inside texels) or of its nearest triangle point."""
    for i in range(index.shape[0]):
        f = face[i]
        px = float(index[i] % w)
        py = float(index[i] // w)
        x0, y0 = tri[f, 0, 0], tri[f, 0, 1]
        x1, y1 = tri[f, 1, 0], tri[f, 1, 1]
        x2, y2 = tri[f, 2, 0], tri[f, 2, 1]
        # Wrapped UVs: move the centre into the copy of the texture the triangle lies in.
        px += w * np.floor(((x0 + x1 + x2) / 3.0 - px) / w + 0.5)
        py += h * np.floor(((y0 + y1 + y2) / 3.0 - py) / h + 0.5)
        area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if inside[i]:
            b0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area2
            b1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area2
            b0 = min(1.0, max(0.0, b0))
            b1 = min(1.0 - b0, max(0.0, b1))
            out[i, 0], out[i, 1], out[i, 2] = b0, b1, 1.0 - b0 - b1
        else:
            best = np.inf
            for k in range(3):
                a = k
                b = (k + 1) % 3
                d, t = _point_segment(px, py, tri[f, a, 0], tri[f, a, 1], tri[f, b, 0], tri[f, b, 1])
                if d < best:
                    best = d
                    out[i, 0] = 0.0
                    out[i, 1] = 0.0
                    out[i, 2] = 0.0
                    out[i, a] = 1.0 - t
                    out[i, b] = t
            for k in range(3):
                out[i, k] = (1.0 - BORDER_INSET) * out[i, k] + BORDER_INSET / 3.0
