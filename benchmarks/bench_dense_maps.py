"""Stage times and peak memory of one high-to-low bake of the maps asked for, in this process.

    python benchmarks/bench_dense_high.py --levels 5 --repeat 1        # makes the 6 M-triangle PLY
    for m in ao ao,normal,height ao,normal,height,thickness normal,height; do
        python benchmarks/bench_dense_maps.py --high /tmp/aobake-dense-high/spot_sub5.ply --maps $m
    done

One JSON line per run: the maps, wall seconds, the report's stage times, rays traced, the
thickness map's figures and the process's peak RSS (``ru_maxrss``, so one bake per process).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import aobake

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--high", required=True)
    ap.add_argument("--low", default=str(ROOT / "examples" / "spot" / "spot.obj"))
    ap.add_argument("--maps", default="ao")
    ap.add_argument("--res", type=int, default=2048)
    ap.add_argument("--samples", type=int, default=16)
    a = ap.parse_args()
    t = time.perf_counter()
    r = aobake.bake(a.low, high=a.high, res=a.res, samples=a.samples, maps=tuple(a.maps.split(",")))
    print(json.dumps({"maps": a.maps, "wall_s": round(time.perf_counter() - t, 2), "timings_s": r.report["timings_s"],
                      "rays_traced": r.report["rays_traced"], "thickness_map": r.report.get("thickness_map"),
                      "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 3)}))


if __name__ == "__main__":
    main()
