"""How wide Embree packets should be: a bake's own rays traced on one thread by embreex, by
single rays called from a kernel (``rtcOccluded1``), and by packets of 4, 8 and 16.

    python benchmarks/bench_packet_width.py [--mesh spot/spot.obj] [--res 1024] [--samples 64]

The rays are captured as in ``bench_bake.py`` (``capture_rays``: 8 chunks spread over the
bake). Each variant traces all of them once untimed, then ``--passes`` times; the best pass
gives Mrays/s (one thread, so the figure is per core). Every variant's answers are compared
with embreex's (``mismatches``). aobake uses the widest packet the CPU runs natively
(``aobake.embree``); this measures that choice.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_bake  # this folder, for capture_rays

import aobake
from aobake import embree
from aobake._jit import external_function, njit

_occluded1 = external_function("rtcOccluded1", 3)


@njit
def _single_rays(scene, origins, directions, out):
    """One ``rtcOccluded1`` per ray (an RTCRay: 12 floats, 16-byte aligned)."""
    raw = np.zeros(32, np.float32)
    start = ((64 - raw.ctypes.data % 64) % 64) // 4
    ray = raw[start:start + 12]
    bits = ray.view(np.int32)
    for i in range(origins.shape[0]):
        ray[0], ray[1], ray[2], ray[3] = origins[i, 0], origins[i, 1], origins[i, 2], 0.0
        ray[4], ray[5], ray[6], ray[7] = directions[i, 0], directions[i, 1], directions[i, 2], 0.0
        ray[8] = np.inf
        bits[9], bits[10], bits[11] = -1, 0, 0
        _occluded1(scene, ray.ctypes, 0)
        out[i] = ray[8] < 0.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", default=str(bench_bake.REPO.parent / "shared" / "meshes" / "spot" / "spot.obj"))
    p.add_argument("--res", type=int, default=1024)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--passes", type=int, default=3)
    a = p.parse_args(argv)
    if not embree.availability().packets:
        print(f"no Embree packets here: {embree.availability().note}", file=sys.stderr)
        return 1
    result = aobake.bake(a.mesh, res=a.res, samples=a.samples, threads=1)
    tracer, batches = bench_bake.capture_rays(result, 8)
    o = np.ascontiguousarray(np.concatenate([b[0] for b in batches]))
    d = np.ascontiguousarray(np.concatenate([b[1] for b in batches]))
    limits = embree.tmax_lanes(np.inf, len(o))
    scene = embree.PacketScene(tracer.vertices, tracer.faces.astype(np.uint32))
    expected = tracer.occluded(o, d, np.inf)
    variants = {"embreex (rtcOccluded1 per ray, batched call)": lambda out: out.__setitem__(
        slice(None), tracer.occluded(o, d, np.inf)),
        "kernel, rtcOccluded1": lambda out: _single_rays(scene.handle, o, d, out)}
    for width in sorted(embree.WIDTHS):
        variants[f"kernel, rtcOccluded{width}"] = (
            lambda out, w=width: embree.occluded_rays(scene.handle, w, *embree.new_packet(w), o, d, limits, out))
    print(f"{len(o):,} rays of a {a.res}² {a.samples}-sample bake of {a.mesh}; native width "
          f"{embree.availability().width}; one thread")
    print("| variant | Mrays/s | mismatches |\n| --- | ---: | ---: |")
    for name, run in variants.items():
        out = np.empty(len(o), bool)
        run(out)
        best = np.inf
        for _ in range(a.passes):
            t0 = time.perf_counter()
            run(out)
            best = min(best, time.perf_counter() - t0)
        print(f"| {name} | {len(o) / best / 1e6:.2f} | {int((out != expected).sum())} |")
    scene.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
