"""16-bit TIFF output (``--format tiff16``): the one module that imports tifffile.

Pillow cannot write 16-bit colour TIFF; tifffile can. The files are zlib-compressed,
linear, with no ICC profile or colour-space tag that would make an engine decode them as
sRGB. The settings go in the ImageDescription tag as JSON, as they go in a PNG's text.
"""

from __future__ import annotations

import os

import numpy as np

from aobake.files import atomic_path
from aobake.formats.png import encode_unorm


def write_tiff16(path: str | os.PathLike, array: np.ndarray, description: str | None = None) -> None:
    """Write (H, W), (H, W, 3) or (H, W, 4) floats in [0, 1] as 16-bit unsigned codes (round
    to nearest); row 0 = top. Written to a temporary name and renamed."""
    import tifffile

    codes = encode_unorm(array, 16, signed=False)
    if codes.ndim == 3 and codes.shape[2] not in (3, 4):
        raise ValueError(f"write_tiff16: 1, 3 or 4 channels, got shape {codes.shape}")
    photometric = "minisblack" if codes.ndim == 2 else "rgb"
    extra = {"extrasamples": ["unassalpha"]} if codes.ndim == 3 and codes.shape[2] == 4 else {}
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, codes, photometric=photometric, compression="zlib", metadata=None,
                         description=description, **extra)
