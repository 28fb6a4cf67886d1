"""Texels wrong by themselves, on every shared mesh: the count beside RMSE (issue 25).

    python benchmarks/bench_defects.py --res 512,1024,2048 --out benchmarks/results/defects.jsonl

For each mesh, resolution and layout (its own UVs where it has them, and unwrapped), one
default bake (64 rays, AO and bent normals) and the count of isolated texels
(``aobake.core.defects``: a baked texel more than 0.3 outside the range of its baked
8-neighbours) in the AO and in each component of AO x bent normal (what lighting reads), with the texels listed (up to
20) so each one can be looked at. A UDIM mesh counts over all its tiles. One JSON line per
bake is appended to ``--out`` as it finishes, so an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
MESHES = ["beetle.obj", "suzanne_gltf/Suzanne.gltf", "spot/spot.obj", "teapot.obj", "bob/bob_tri.obj",
          "fandisk.obj", "blub/blub_triangulated.obj", "damaged_helmet/DamagedHelmet.glb", "rocker-arm.obj",
          "beast.obj", "stanford-bunny.obj", "ogre.obj"]


def count(result) -> dict:
    """Isolated texels of a bake's AO and bent maps, over all its tiles."""
    from aobake.core.defects import isolated_texels

    out = {"ao": 0, "bent": 0, "texels": 0, "where": []}
    for tile in result.tiles:
        out["texels"] += int(tile.mask.sum())
        ao = tile.images["ao"]
        # The bent normal as lighting uses it, scaled by the AO: where nearly every ray is
        # blocked its direction is the mean of a ray or two (or the fallback normal), noise
        # that the AO multiplies away, and no defect.
        for name, image in (("ao", ao), ("bent", ao[:, :, None] * tile.images["bent"][:, :, :3])):
            found = isolated_texels(image, tile.mask)
            out[name] += len(found)
            out["where"] += [[name, tile.udim, int(r), int(c)] for r, c in found[:20]]
    return out


def main() -> None:
    import aobake

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", default="512,1024,2048")
    ap.add_argument("--meshes", default=",".join(MESHES))
    ap.add_argument("--layouts", default="own,unwrap", help="own (the file's UVs, where it has them), unwrap")
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--out", default="benchmarks/results/defects.jsonl")
    args = ap.parse_args()
    from aobake.formats.meshes import load_mesh

    for name in args.meshes.split(","):
        path = SHARED / name
        has_uv = load_mesh(path).uv is not None
        for layout in args.layouts.split(","):
            if layout == "own" and not has_uv:
                continue
            for res in [int(r) for r in args.res.split(",")]:
                t = time.perf_counter()
                result = aobake.bake(str(path), res=res, samples=args.samples, unwrap=layout == "unwrap",
                                     maps=("ao", "bent"))
                row = {"mesh": name, "layout": layout, "res": res, "samples": args.samples,
                       "seconds": round(time.perf_counter() - t, 2),
                       "rmse": round(result.report["error"]["ao_estimated_rmse"], 5),
                       "overlapping_uv_texels": result.report.get("warnings", {}).get("overlapping_uv_texels", 0),
                       **count(result)}
                print(json.dumps({k: v for k, v in row.items() if k != "where"}), flush=True)
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
