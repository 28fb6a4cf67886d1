"""TGA output: 8-bit grey, RGB or RGBA, uncompressed, for pipelines that want Targa.

Written with Pillow, which stores TGA's origin bit so that row 0 is the top as in every
other aobake image. TGA has no text chunk, so the settings are not stored in the file (the
report, ``<stem>_bake.json``, has them). Values are linear, like aobake's PNGs.
"""

from __future__ import annotations

import os

import numpy as np

from aobake.files import atomic_path
from aobake.formats.png import encode_unorm


def write_tga(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write (H, W), (H, W, 3) or (H, W, 4) floats in [0, 1] (quantised to 8 bits, round to
    nearest) or uint8 codes as an uncompressed TGA; row 0 = top. Written to a temporary name
    and renamed (``files.atomic_path``)."""
    codes = array if array.dtype == np.uint8 else encode_unorm(array, 8, signed=False)
    if codes.ndim == 3 and codes.shape[2] not in (3, 4):
        raise ValueError(f"write_tga: 1, 3 or 4 channels, got shape {codes.shape}")
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(codes)).save(tmp, format="TGA", compression=None)
