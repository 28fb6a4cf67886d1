"""The built-in filter's time per map (issue 27: at most 1 s a 2048² map), from the bake's
own report.

    python benchmarks/bench_filter_time.py [--mesh examples/spot/spot.obj] [--res 2048] [--repeat 3]
        [--maps ao,bent --maps ao] [--wait-idle 30] [--out benchmarks/results/filter_time.json]

Each map set is baked with the default settings (the built-in filter, 16 rays) once untimed
and ``--repeat`` times, in this process, alternating between the sets; the figures are the
medians of ``report["denoise"]``'s ``guide_seconds`` (the texels' geometry and the seam
matching, once per tile whatever the maps) and ``filter_seconds`` (the passes, every noisy
map of the set together), and of ``report["timings_s"]["denoise"]`` (the whole filter
stage: the guide, the passes, and gathering and writing back the maps). "per map" divides the stage by the maps filtered.
Before each timed bake the machine is given up to ``--wait-idle`` seconds to be idle
(bench_bake's reading of /proc/stat), and the share other processes took is recorded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_bake import machine_busy_fraction, wait_for_idle  # noqa: E402

import aobake  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mesh", default=str(REPO / "examples" / "spot" / "spot.obj"))
    ap.add_argument("--res", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--maps", action="append", help="comma-separated maps of one set (repeatable); default ao,bent")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--wait-idle", type=float, default=0.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    sets = [tuple(m.split(",")) for m in (args.maps or ["ao,bent"])]
    runs: dict[tuple, list[dict]] = {s: [] for s in sets}
    for rep in range(args.repeat + 1):
        for maps in sets:
            busy = wait_for_idle(args.wait_idle) if args.wait_idle > 0 and rep else float("nan")
            r = aobake.bake(args.mesh, res=args.res, maps=maps, seed=args.seed)
            d = r.report["denoise"]
            if rep:  # the first round compiles and warms the caches
                runs[maps].append({"guide_s": d["guide_seconds"], "passes_s": d["filter_seconds"],
                                   "stage_s": r.report["timings_s"]["denoise"], "maps": d["maps"], "busy_before": busy})
    rows = []
    print(f"{Path(args.mesh).name} {args.res}², medians of {args.repeat} (s)")
    print(f"{'maps':<12} {'filtered':<12} {'guide':>7} {'passes':>7} {'stage':>7} {'per map':>8}")
    for maps, rs in runs.items():
        med = {k: statistics.median(x[k] for x in rs) for k in ("guide_s", "passes_s", "stage_s")}
        n = len(rs[0]["maps"])
        row = {"maps": list(maps), "filtered": rs[0]["maps"], **med, "per_map_s": med["stage_s"] / n, "runs": rs}
        rows.append(row)
        print(f"{','.join(maps):<12} {','.join(row['filtered']):<12} {med['guide_s']:7.3f} {med['passes_s']:7.3f} "
              f"{med['stage_s']:7.3f} {row['per_map_s']:8.3f}")
    if args.out:
        Path(args.out).write_text(json.dumps({"mesh": Path(args.mesh).name, "res": args.res, "repeat": args.repeat,
                                              "busy_after": machine_busy_fraction(), "sets": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
