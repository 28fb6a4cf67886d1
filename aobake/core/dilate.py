"""Padding: grow every chart outwards so filtering and mip-mapping never read background.

Each background texel within ``padding`` texels (chessboard distance: rings of the 8
neighbours) of a baked texel copies the value of its nearest baked texel (Euclidean, among
the candidates its ring neighbours offer). A multi-source breadth-first search does this in
time proportional to the texels it fills, instead of a distance transform of the whole image.
"""

from __future__ import annotations

import numpy as np

from aobake._jit import njit


def pad(images: dict[str, np.ndarray], mask: np.ndarray, padding: int | None) -> np.ndarray:
    """Fill background texels from their nearest baked texel, in place.

    images : name -> (H, W) or (H, W, C) arrays sharing ``mask``'s shape.
    mask : (H, W) bool, True where a texel was baked.
    padding : rings of texels to fill, or None for the whole background.
    Returns the (H, W) bool mask of texels that now hold data (baked or padded).
    """
    if padding == 0 or mask.all() or not mask.any():
        return mask.copy()
    h, w = mask.shape
    rings = h + w if padding is None else padding
    flat_mask = mask.reshape(-1)
    # int32 indices: 16384^2 texels fit, at half the memory of int64.
    source = np.where(flat_mask, np.arange(h * w, dtype=np.int32), np.int32(-1))
    _grow(source, h, w, rings)
    filled_index = np.flatnonzero((source >= 0) & ~flat_mask)
    src = source[filled_index]
    for img in images.values():
        flat = img.reshape(h * w, -1)
        flat[filled_index] = flat[src]
    out = source >= 0
    return out.reshape(h, w)


@njit
def _grow(source, h, w, rings):
    """Breadth-first rings from the baked texels; sets ``source[t]`` = baked texel t copies.

    The first frontier is only the baked texels that touch background, and the frontier
    buffers are allocated untouched, so the memory used follows the rings, not the image.
    """
    n = h * w
    frontier = np.empty(n, np.int32)
    nf = 0
    for t in range(n):
        if source[t] < 0:
            continue
        r, c = t // w, t % w
        edge = False
        for rr in range(max(r - 1, 0), min(r + 2, h)):
            for cc in range(max(c - 1, 0), min(c + 2, w)):
                if source[rr * w + cc] < 0:
                    edge = True
        if edge:
            frontier[nf] = t
            nf += 1
    # A tag per filled texel, 1..255 cycling with the ring (0 = baked or empty): "filled in
    # this ring" is all that is asked, and a neighbour of ring r-1 is at ring r-2 or later.
    ring_of = np.zeros(n, np.uint8)
    nxt = np.empty(n, np.int32)
    for ring in range(1, rings + 1):
        tag = np.uint8(1 + (ring - 1) % 255)
        nn = 0
        for i in range(nf):
            t = frontier[i]
            r, c = t // w, t % w
            s = source[t]
            sr, sc = s // w, s % w
            for dr in (-1, 0, 1):
                rr = r + dr
                if rr < 0 or rr >= h:
                    continue
                for dc in (-1, 0, 1):
                    cc = c + dc
                    if cc < 0 or cc >= w or (dr == 0 and dc == 0):
                        continue
                    q = rr * w + cc
                    if source[q] < 0:
                        source[q] = s
                        ring_of[q] = tag
                        nxt[nn] = q
                        nn += 1
                    elif ring_of[q] == tag:
                        # Filled earlier in this same ring: keep the nearer source.
                        o = source[q]
                        orow, ocol = o // w, o % w
                        # Squares as products: integer ** compiles to a loop, at a cost.
                        d_new = (rr - sr) * (rr - sr) + (cc - sc) * (cc - sc)
                        d_old = (rr - orow) * (rr - orow) + (cc - ocol) * (cc - ocol)
                        if d_new < d_old:
                            source[q] = s
        if nn == 0:
            break
        # Element by element: numba's slice assignment alone took 2 of this kernel's 3 s
        # of compilation (it handles overlap and broadcasting, which cannot occur here).
        for i in range(nn):
            frontier[i] = nxt[i]
        nf = nn
