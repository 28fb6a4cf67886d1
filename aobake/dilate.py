"""Padding: grow every chart outwards so filtering and mip-mapping never read background.

Each background texel within ``padding`` texels (chessboard distance: rings of the 8
neighbours) of a baked texel copies the value of its nearest baked texel (Euclidean, among
the candidates its ring neighbours offer). A multi-source breadth-first search does this in
time proportional to the texels it fills, instead of a distance transform of the whole image.
"""

from __future__ import annotations

import numpy as np

from ._jit import njit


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
    source = np.where(mask.reshape(-1), np.arange(h * w, dtype=np.int64), -1)
    filled_index = _grow(source, h, w, rings)
    src = source[filled_index]
    for img in images.values():
        flat = img.reshape(h * w, -1)
        flat[filled_index] = flat[src]
    out = mask.reshape(-1).copy()
    out[filled_index] = True
    return out.reshape(h, w)


@njit
def _grow(source, h, w, rings):
    """Breadth-first rings from the baked texels; ``source[t]`` = baked texel that t copies.

    Returns the indices of the texels filled, in the order they were filled.
    """
    n = h * w
    frontier = np.empty(n, np.int64)
    nf = 0
    for t in range(n):
        if source[t] >= 0:
            frontier[nf] = t
            nf += 1
    filled = np.empty(n, np.int64)
    nfilled = 0
    ring_of = np.full(n, -1, np.int32)
    nxt = np.empty(n, np.int64)
    for ring in range(1, rings + 1):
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
                        ring_of[q] = ring
                        nxt[nn] = q
                        nn += 1
                    elif ring_of[q] == ring:
                        # Filled earlier in this same ring: keep the nearer source.
                        o = source[q]
                        orow, ocol = o // w, o % w
                        if (rr - sr) ** 2 + (cc - sc) ** 2 < (rr - orow) ** 2 + (cc - ocol) ** 2:
                            source[q] = s
        if nn == 0:
            break
        filled[nfilled:nfilled + nn] = nxt[:nn]
        nfilled += nn
        frontier[:nn] = nxt[:nn]
        nf = nn
    return filled[:nfilled].copy()
