"""What a ray costs to make: ray generation alone, the fused kernel (generate, trace in
packets, accumulate), and embreex's batched call, per ray, on the same chunks of a bake.

    python benchmarks/bench_rays.py [--mesh spot/spot.obj] [--res 1024] [--samples 64] [--chunks 4] [--passes 7]

The bake runs once on one thread with the fused kernel's arguments recorded for every
chunk; ``--chunks`` of them, spread evenly over the bake, are then replayed in this
process, one thread:

* ``generate``: only the rays, in the fused kernel's runs of about ``FUSED_RAYS`` rays
  (``_generate_runs`` below, the same loop without the trace);
* ``fused``: ``_bake_fused`` itself, on fresh accumulators;
* ``packets``: ``embree.occluded_rays`` on the rays ``_generate`` wrote for the chunk;
* ``embreex``: embreex's batched ``Tracer.occluded`` on the same rays (a scene of the
  same triangles), the reference of issue 14's "bake/embreex" ratio;
* ``bake``: ``bake_texels`` on every band of the recorded bake, as the bake called it:
  the fused kernel and the work around it per chunk and per texel (the origin steps'
  probes, the tangent-space finish of the bent normals, the spreads), per traced ray of
  the whole bake. Against ``embreex`` it is the whole trace's rate on one thread, measured
  in one process (``bench_bake.py`` measures it on all threads, in separate phases).

Every variant runs once untimed, then ``--passes`` times; a pass times all chosen chunks
and each figure is the median pass, in ns per ray (generation: per generated ray, known
ones included; the others per traced ray). The fused kernel's sums are checked against
the recorded bake's, and the packets' answers against embreex's.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import aobake
from aobake import embree, trace
from aobake._jit import njit
from aobake.methods.rays import accumulate

REPO = Path(__file__).resolve().parents[1]


@njit
def _generate_runs(texels, geometry, sampling, rules, sums):
    """``_bake_fused``'s loop over runs of texels, generating their rays and tracing none."""
    samples, pos_start = texels.samples, texels.pos_start
    k_all = samples.shape[0]
    most = accumulate.FUSED_RAYS
    for k in range(k_all):
        most = max(most, samples[k])
    rays = accumulate.Rays(np.empty((most, 3), np.float32), np.empty((most, 3), np.float32),
                           np.empty(most, np.int32), np.empty(most, np.int32), np.empty(0, np.float64))
    total = 0
    k0 = 0
    while k0 < k_all:
        count = samples[k0]
        k1 = k0 + 1
        while k1 < k_all and count + samples[k1] <= most:
            count += samples[k1]
            k1 += 1
        p0, p1 = pos_start[k0], pos_start[k1]
        shading_k = texels.shading[:0] if texels.shading.shape[0] == 0 else texels.shading[k0:k1]
        run = accumulate.Texels(texels.index[k0:k1], pos_start[k0:k1 + 1] - p0, texels.pos_face[p0:p1],
                                texels.pos_bary[p0:p1], texels.pos_step[p0:p1], samples[k0:k1], shading_k)
        run_sums = accumulate.Sums(sums.n_rep[k0:k1], sums.open_rep[k0:k1], sums.open_dir[k0:k1],
                                   sums.occ_dir[k0:k1], sums.shading[k0:k1])
        total += accumulate._generate(run, geometry, sampling, rules, rays, run_sums)
        k0 = k1
    return total


def record_chunks(mesh: str, res: int, samples: int) -> tuple[list[tuple], object, object, list[tuple]]:
    """Bake once on one thread; every fused chunk's arguments (its ``Sums`` copied after the
    call, as the bake left them), the bake's ``RayScene`` and tracer (kept, so that the
    scene handle the arguments hold stays valid) and every ``bake_texels`` call's
    (arguments, keywords)."""
    calls: list[tuple] = []
    scenes: list = []
    bands: list[tuple] = []
    original, original_bake = accumulate._bake_fused, accumulate.bake_texels

    def recording(*args):
        n = original(*args)
        calls.append((args, [a.copy() for a in args[-1]], n))
        return n

    def bake_texels(*args, **kw):
        scenes.append(args[3:5])
        bands.append((args, {**kw, "progress": None}))
        return original_bake(*args, **kw)

    from aobake.methods.rays import bake as bake_module
    accumulate._bake_fused = recording
    bake_module.bake_texels = bake_texels
    try:
        aobake.bake(mesh, res=res, samples=samples, threads=1, denoise="off")
    finally:
        accumulate._bake_fused = original
        bake_module.bake_texels = original_bake
    return calls, *scenes[0], bands


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", default=str(REPO.parent / "shared" / "meshes" / "spot" / "spot.obj"))
    p.add_argument("--res", type=int, default=1024)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--chunks", type=int, default=4)
    p.add_argument("--passes", type=int, default=7)
    a = p.parse_args(argv)
    if not embree.availability().packets:
        print(f"no Embree packets here: {embree.availability().note}", file=sys.stderr)
        return 1
    calls, scene, tracer, bands = record_chunks(a.mesh, a.res, a.samples)
    traced_all = sum(c[2] for c in calls)
    step = max(1, len(calls) // a.chunks)
    chosen = calls[step // 2::step][:a.chunks]
    generated = sum(int(c[0][1].samples.sum()) for c in chosen)
    traced = sum(c[2] for c in chosen)

    def fresh(args):
        """The call's arguments with zeroed sums (``_bake_fused``'s last argument)."""
        return (*args[:-1], accumulate.Sums(*(np.zeros_like(x) for x in args[-1])))

    # Every chunk's traced rays, written by _generate in one call, for the tracers alone.
    rays = []
    for args, _, n in chosen:
        _, texels, geometry, sampling, rules, sums = fresh(args)
        cap = int(texels.samples.sum())
        buffer = accumulate.Rays(np.empty((cap, 3), np.float32), np.empty((cap, 3), np.float32),
                                 np.empty(cap, np.int32), np.empty(cap, np.int32), np.empty(0))
        w = accumulate._generate(texels, geometry, sampling, rules, buffer, sums)
        assert w == n, (w, n)
        rays.append((buffer.origins[:w], buffer.dirs[:w], embree.tmax_lanes(np.inf, w)))
    exx = trace.Tracer(scene.positions, scene.faces, backend=embree.EMBREEX)
    pk = embree.PacketScene(scene.positions.astype(np.float32), scene.faces.astype(np.uint32))
    width = embree.availability().width
    mismatches = 0
    for o, d, lim in rays:
        out = np.empty(len(o), bool)
        embree.occluded_rays(pk.handle, width, *embree.new_packet(width), o, d, lim, out)
        mismatches += int((out != exx.occluded(o, d, np.inf)).sum())
    wrong_sums = 0
    for args, expected, _ in chosen:
        f = fresh(args)
        accumulate._bake_fused(*f)
        wrong_sums += sum(not np.array_equal(x, y) for x, y in zip(f[-1], expected))

    def generate():
        for args, _, _ in chosen:
            _generate_runs(*fresh(args)[1:])

    def fused():
        for args, _, _ in chosen:
            accumulate._bake_fused(*fresh(args))

    def packets():
        for o, d, lim in rays:
            embree.occluded_rays(pk.handle, width, *embree.new_packet(width), o, d, lim, np.empty(len(o), bool))

    def embreex():
        for o, d, _ in rays:
            exx.occluded(o, d, np.inf)

    def bake():
        for args, kw in bands:
            accumulate.bake_texels(*args, **kw)

    variants = {"generate": (generate, generated), "fused": (fused, traced), "packets": (packets, traced),
                "embreex": (embreex, traced), "bake": (bake, traced_all)}
    times = {name: [] for name in variants}
    for run, _ in variants.values():
        run()
    for _ in range(a.passes):
        # Interleaved, so that a burst of other load touches every variant alike.
        for name, (run, _) in variants.items():
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    ns = {name: statistics.median(times[name]) / variants[name][1] * 1e9 for name in variants}
    print(f"{a.mesh} at {a.res}², {a.samples} rays a texel: {len(chosen)} of {len(calls)} chunks, "
          f"{generated:,} rays generated, {traced:,} traced; packets {width} wide; one thread; "
          f"median of {a.passes} passes")
    print("| variant | ns a ray | Mrays/s |\n| --- | ---: | ---: |")
    for name in variants:
        print(f"| {name} | {ns[name]:.1f} | {1e3 / ns[name]:.2f} |")
    print(f"bake/embreex rate (one thread): {ns['embreex'] / ns['bake']:.2f}x; "
          f"fused/embreex rate: {ns['embreex'] / ns['fused']:.2f}x; packets/embreex: "
          f"{ns['embreex'] / ns['packets']:.2f}x; packet answers differing from embreex: {mismatches}; "
          f"fused chunks whose sums differ from the bake's: {wrong_sums}")
    pk.close()
    return 1 if mismatches or wrong_sums else 0


if __name__ == "__main__":
    sys.exit(main())
