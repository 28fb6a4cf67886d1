"""The one place numba is imported.

Kernels are compiled once and cached on disk (``cache=True``), release the GIL
(``nogil=True``) so worker threads overlap them with Embree, and use strict IEEE maths
(no ``fastmath``) because the ray offsets depend on exact float behaviour.

Numba's on-disk cache is keyed on the source file of each compiled function only: after
editing ``sample.py``, whose small functions are inlined into the kernels of other modules,
delete the ``*.nbi``/``*.nbc`` files under ``__pycache__`` (an install of a new release
rewrites every file, so users never see a stale kernel).
"""

import numba

njit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
njit_inline = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy", inline="always")
