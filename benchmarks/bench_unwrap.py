"""Unwrap coverage and time on the shared meshes, against xatlas's own charting.

    python benchmarks/bench_unwrap.py --res 1024,2048 --repeat 3 --out benchmarks/results/unwrap.json

For each mesh (its own UVs ignored, as with ``--unwrap``) and resolution: the share of the
texture the charts cover, the faces left with zero UV area (and how many of those have zero
area in 3-D too, so nothing to bake), aobake's unwrap seconds, and
the seconds of xatlas's own ``generate`` (charts plus one pack) on the same mesh, which the
unwrap's re-packing adds to. With ``--repeat N`` the two alternate N times and the
seconds are medians, the ratio the ratio of the medians (the machine's noise is seconds).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
MESHES = ["spot/spot.obj", "bob/bob_tri.obj", "blub/blub_triangulated.obj", "fandisk.obj", "rocker-arm.obj",
          "teapot.obj", "beetle.obj", "suzanne_gltf/Suzanne.gltf", "damaged_helmet/DamagedHelmet.glb", "beast.obj",
          "stanford-bunny.obj", "ogre.obj"]


def xatlas_alone(mesh, res: int, padding: int = 0) -> float:
    """Seconds of xatlas's charting plus one pack at ``res`` (texels per unit estimated,
    so the atlas's size is not bounded), with xatlas's default padding unless given."""
    import xatlas

    t = time.perf_counter()
    atlas = xatlas.Atlas()
    atlas.add_mesh(mesh.positions.astype(np.float32), mesh.faces.astype(np.uint32), mesh.normals.astype(np.float32))
    pack = xatlas.PackOptions()
    pack.resolution = res
    if padding:
        pack.padding = padding
    atlas.generate(pack_options=pack)
    return time.perf_counter() - t


def revision_unwrap(rev: str):
    """``unwrap`` from aobake/mesh/uv.py at git revision ``rev`` (the rest of aobake as now)."""
    import importlib.util
    import subprocess
    import tempfile

    repo = Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "-C", str(repo), "show", f"{rev}:aobake/mesh/uv.py"], check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / f"uv_{rev}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(f"uv_{rev}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.unwrap


def centred(mesh):
    """``mesh`` moved and scaled as the unwrap gives it to xatlas: the box of the vertices
    its faces use centred on the origin, its longest side 1."""
    import dataclasses

    used = mesh.positions[np.unique(mesh.faces)]
    low, high = used.min(axis=0), used.max(axis=0)
    return dataclasses.replace(mesh, positions=(mesh.positions - (low + high) / 2) / np.max(high - low))


def main() -> None:
    from aobake.formats.meshes import load_mesh
    from aobake.mesh.uv import coverage, unwrap

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", default="1024,2048")
    ap.add_argument("--repeat", type=int, default=1, help="alternating runs; medians are reported")
    ap.add_argument("--same-gutters", action="store_true",
                    help="give xatlas's generate the unwrap's gutters (padding res/512) instead of its default 0")
    ap.add_argument("--centred", action="store_true",
                    help="give xatlas's generate the mesh centred and about 1 across, as the unwrap does")
    ap.add_argument("--against", help="also time the unwrap of aobake/mesh/uv.py at this git revision (alternating)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--meshes", default=",".join(MESHES), help="comma-separated paths under shared/meshes")
    a = ap.parse_args()
    before = revision_unwrap(a.against) if a.against else None
    rows = []
    print("| mesh | faces | res | coverage | zero-area UV faces (of them zero in 3-D) | unwrap s | xatlas generate s "
          "| ratio |" + (f" unwrap at {a.against} s | its coverage | same layout |" if before else ""))
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |" + (" ---: | ---: | --- |" if before else ""))
    for name in a.meshes.split(","):
        path = SHARED / name
        if not path.is_file():
            continue
        mesh = load_mesh(path)
        for res in (int(r) for r in a.res.split(",")):
            ours, theirs, old = [], [], []
            for _ in range(a.repeat):
                t = time.perf_counter()
                out = unwrap(mesh, res, 8)
                ours.append(time.perf_counter() - t)
                theirs.append(xatlas_alone(centred(mesh) if a.centred else mesh, res,
                                           max(1, res // 512) if a.same_gutters else 0))
                if before:
                    t = time.perf_counter()
                    out_old = before(mesh, res, 8)
                    old.append(time.perf_counter() - t)
            seconds, alone = float(np.median(ours)), float(np.median(theirs))
            covered, flat = coverage(out.uv, out.faces)
            p = out.positions[out.faces]
            area3 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
            flat_3d = int(np.count_nonzero(area3 == 0.0))
            rows.append({"mesh": name, "faces": int(mesh.face_count), "res": res, "coverage": covered,
                         "zero_area_uv_faces": flat, "zero_area_3d_faces": flat_3d, "unwrap_s": seconds,
                         "xatlas_generate_s": alone, "unwrap_runs_s": ours, "xatlas_runs_s": theirs})
            line = (f"| {name} | {mesh.face_count:,} | {res} | {100 * covered:.1f}% | {flat} ({flat_3d}) | "
                    f"{seconds:.2f} | {alone:.2f} | {seconds / alone:.2f} |")
            if before:
                same = bool(np.array_equal(out.uv, out_old.uv) and np.array_equal(out.faces, out_old.faces))
                rows[-1].update({"against": a.against, "against_s": float(np.median(old)), "against_runs_s": old,
                                 "against_coverage": coverage(out_old.uv, out_old.faces)[0], "same_layout": same})
                line += f" {np.median(old):.2f} | {100 * rows[-1]['against_coverage']:.1f}% | {'yes' if same else 'no'} |"
            print(line, flush=True)
    if a.out:
        a.out.write_text(json.dumps({"command": f"python benchmarks/bench_unwrap.py --res {a.res} --repeat {a.repeat}"
                                                + (" --same-gutters" if a.same_gutters else "")
                                                + (" --centred" if a.centred else "")
                                                + (f" --meshes {a.meshes}" if a.meshes != ",".join(MESHES) else "")
                                                + (f" --against {a.against}" if a.against else ""),
                                     "rows": rows},
                                    indent=1))


if __name__ == "__main__":
    main()
