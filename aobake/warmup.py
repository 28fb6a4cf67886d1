"""Compile every numba kernel into the cache ahead of time: for image builds and farm installs.

``warm_up()`` bakes a tiny scene made in memory (a plane under a sphere, 16x16 texels) once
along every path that calls kernels of its own, so that each kernel is compiled for the
argument types real bakes pass it, and stored where ``_jit.cache_location()`` says. Any
later process with the same cache location, the same aobake and numba, and the same CPU
model (numba keys its cache on all three) then loads them instead of compiling.
"""

from __future__ import annotations

import importlib
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aobake import _jit, compile_costs, embree

#: The notice "compiling kernels once, about N s" sums, over the kernels its kind of run uses
#: that have no compiled code yet, the seconds each took to compile in a measured run of that
#: kind (``compile_costs.RUNS``, written by ``benchmarks/compile_cost.py --runs``): the
#: README's first command compiles about 25 s at first; after it, a per-vertex bake about
#: 0.3 s and ``light`` about 3 s, only the kernels of their own.
#: What ``warm_up()`` takes with an empty cache (every kernel, for every argument type the
#: CLI and the library pass, the packet tracer's included): 78.7 s, 76.1 s of it compiling
#: 46 kernels, after issue 27's ray kernels, one run (51.2 s, 32 kernels, before issue 27);
#: about a second once warm.
WARM_UP_SECONDS = 79

#: How a module that defines kernels imports the decorators (``from aobake._jit import
#: njit``; also inside a function, for lazy kernels). Others import only ``clock`` and ``timed``.
_USES_JIT = re.compile(r"^\s*from aobake\._jit import .*\bnjit", re.MULTILINE)


@dataclass(frozen=True)
class WarmUp:
    """What ``warm_up`` did: wall seconds, of which compiling; kernels compiled; the cache."""

    seconds: float
    compile_seconds: float
    compiled: int
    cache: _jit.CacheLocation


def kernel_modules() -> list[str]:
    """The package's modules that define kernels, found by their import of ``_jit``."""
    package = __name__.rpartition(".")[0]
    root = Path(__file__).resolve().parent
    names = []
    for path in sorted(root.rglob("*.py")):
        if path.name != "_jit.py" and _USES_JIT.search(path.read_text(encoding="utf-8")):
            parts = path.relative_to(root).with_suffix("").parts
            names.append(".".join((package, *parts[:-1])) if parts[-1] == "__init__" else ".".join((package, *parts)))
    return names


def _define_all_kernels() -> list:
    """Import every kernel module (cheap: numba compiles on first call) and return the
    dispatchers that are compiled on their own (inlined ones live in their callers).
    A kernel defined on first use (the 16-bit PNG reader) is counted once it exists."""
    for name in kernel_modules():
        importlib.import_module(name)
    # Kernels that call Embree packets are never compiled where the embreex fallback runs,
    # and those standing in for them only there.
    other_path = "embreex_fallback_only" if embree.availability().packets else "needs_embree_packets"
    return [k for k in _jit.kernels() if k.targetoptions.get("inline", "never") == "never"
            and not getattr(k, other_path, False)]


def _name(dispatcher) -> str:
    return f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}"


def _uncompiled(kind: str | None) -> list[str]:
    """``module.function`` of the kernels a run of ``kind`` uses (every kernel for None) that
    have no compiled code, neither in this process nor in the cache."""
    own = {_name(k): k for k in _define_all_kernels()}
    # An inlined kernel a run also calls from Python (sample.hash32) is in its table too.
    kernels = {**{_name(k): k for k in _jit.kernels() if k.targetoptions.get("inline") == "always"}, **own}
    names = own if kind is None else [n for n in compile_costs.RUNS[kind] if n in kernels]
    if _jit.cache_location().path is None:
        return [n for n in names if not kernels[n].overloads]
    return [n for n in names if not _jit.has_machine_code(kernels[n])]


def compile_needed(kind: str | None = None) -> bool:
    """True if some kernel that a run of ``kind`` uses (``compile_costs.RUNS``; None: every
    kernel) has no compiled code, neither in this process nor in the cache.

    False after ``warm_up()`` (in any process using the same cache). It checks each kernel,
    not each argument type or the CPU, so a cache filled on another CPU model reads as warm.
    """
    return bool(_uncompiled(kind))


def compile_estimate(kind: str) -> float:
    """About how many seconds a run of ``kind`` will spend compiling: the measured seconds
    (``compile_costs.RUNS[kind]``) of its kernels that ``compile_needed`` would find missing."""
    costs = compile_costs.RUNS[kind]
    return sum(costs[n] for n in _uncompiled(kind))


def run_kind(settings) -> str:
    """The kind of run (a key of ``compile_costs.RUNS``) that bakes ``settings``."""
    return "per-vertex" if settings.per_vertex else "disks" if settings.method == "disks" else "bake"


def scene():
    """A 4 x 4 plane (UVs in the middle of the texture) under a sphere of radius 1 (UVs of
    zero area: an occluder that owns no texels), as ``MeshData``."""
    import trimesh

    from aobake.geometry import MeshData, smooth_normals

    n = 4
    t = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(t, t, indexing="xy")
    plane_v = np.stack([x * 4 - 2, y * 4 - 2, np.zeros_like(x)], -1).reshape(-1, 3)
    plane_uv = np.stack([x, y], -1).reshape(-1, 2) * 0.75 + 0.125  # background around it: padding
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    plane_f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    sphere_v = np.asarray(sphere.vertices) + [0.0, 0.0, 1.5]
    sphere_f = np.asarray(sphere.faces) + len(plane_v)
    positions = np.vstack([plane_v, sphere_v])
    faces = np.vstack([plane_f, sphere_f]).astype(np.int64)
    uv = np.vstack([plane_uv, np.zeros((len(sphere_v), 2))])
    part = np.concatenate([np.zeros(len(plane_f), np.int32), np.ones(len(sphere_f), np.int32)])
    normals = np.vstack([np.tile([0.0, 0.0, 1.0], (len(plane_v), 1)), smooth_normals(sphere_v, sphere.faces)])
    return MeshData(positions, faces, normals, uv, part, name="warmup")


def _normal_map(path: Path) -> None:
    """A gentle ripple as a 16-bit RGB PNG, the format whose reader is a kernel."""
    from aobake.formats.png import encode_unorm, write_png

    yy, xx = np.mgrid[0:8, 0:8] / 8.0
    n = np.stack([0.2 * np.sin(6 * xx), 0.2 * np.cos(5 * yy), np.ones_like(xx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    write_png(path, encode_unorm(n, 16, signed=True), bits=16)


def warm_up() -> WarmUp:
    """Compile every kernel into the cache (or load it from there); see the module docstring.

    Takes ``WARM_UP_SECONDS`` with an empty cache, about a second once it is warm.
    """
    from aobake import geometry
    from aobake.formats.meshes import export_mesh
    from aobake.lighting.envlight import EnvMap
    from aobake.lighting.light import bake_light
    from aobake.methods import disks
    from aobake.pipeline.bake import bake

    t0 = time.perf_counter()
    c0 = _jit.compile_seconds()
    k0 = len(_jit.compiled_kernels())
    _define_all_kernels()
    mesh = scene()
    small = {"res": 16, "samples": 8, "threads": 1}
    with tempfile.TemporaryDirectory(prefix="aobake-warmup-") as d:
        normal_map, path = Path(d) / "ripple.png", Path(d) / "scene.obj"
        _normal_map(normal_map)
        export_mesh(mesh, path)
        runs = [
            {"maps": ("ao", "bent", "error")},  # tangents, rays, padding
            {"supersample": 4, "ignore_backfaces": True, "ground_plane": True, "up": "z", "max_distance": 1.5,
             "falloff": "smooth", "spread_angle": 120.0, "padding": None, "bent_space": "object"},
            {"falloff": "linear", "max_distance": 1.5, "sampler": "random", "bent_cone": True},
            {"bounces": 1, "maps": ("ao", "bent", "indirect")},
            {"normal_map": str(normal_map), "detail_normal_map": str(normal_map), "detail_tiling": 2.0},
            {"target_error": 0.2, "max_samples": 32},
            {"target_rmse": 0.1, "max_samples": 32},
            {"high": str(path), "cage_front": 0.05},
            {"method": "disks", "maps": ("ao", "bent")},
            {"method": "disks", "bounces": 1, "maps": ("ao", "indirect")},
            {"per_vertex": True},
            {"per_vertex": True, "vertex_fit": "area"},
        ]
        sky = np.ones((8, 16, 3))
        sky[4:] = 0.2
        # The geometry passes that only meshes of KERNEL_ROWS faces or more compile (same bits
        # either way): on, for the warm-up's small scene.
        rows, geometry.KERNEL_ROWS = geometry.KERNEL_ROWS, 1
        try:
            # A mesh read from a file (the CLI) has read-only arrays, one made in memory (the
            # library) writable ones: numba compiles the kernels once for each.
            for source in (mesh, path):
                for options in runs:
                    bake(source, **small, **options)
                bake_light(source, EnvMap(sky, up="z"), reference_samples=8, **small)
        finally:
            geometry.KERNEL_ROWS = rows
    # Only the tests call these two, but compile_needed asks about every kernel.
    disks.form_factor(1.0, 1.0, 1.0, 1.0)
    disks.compute(disks.make_disks(mesh.positions, mesh.faces, mesh.normals), hierarchical=False)
    compiled = len(_jit.compiled_kernels()) - k0
    return WarmUp(time.perf_counter() - t0, _jit.compile_seconds() - c0, compiled, _jit.cache_location())
