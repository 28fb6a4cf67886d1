"""Dense high meshes (issue 26, item 3): a high-to-low bake of spot subdivided 5 and 6 times,
stage by stage, against trimesh's read of the same file and Embree's build of its triangles.

    python benchmarks/bench_dense_high.py                      # 6 M triangles, 3 runs each
    python benchmarks/bench_dense_high.py --levels 5,6 --repeat 3
    python benchmarks/bench_dense_high.py --levels 5 --quality low,medium,high --samples 16,64

The high meshes are made once with trimesh alone (no aobake code) into ``--cache`` (outside
the repository): spot welded, ``trimesh.remesh.subdivide`` L times (5: 6.0 M triangles,
6: 24.0 M), every vertex moved 0.005 along its vertex normal times a smooth pattern, written
as a binary PLY without normals. Every measurement runs in a fresh ``python`` process (this
script with ``--child``), so each peak RSS (``ru_maxrss``) is that measurement's own, and
the kinds alternate within each repeat so a busy machine slows all of them alike:

- ``read``: ``trimesh.load(path, process=False)``, what ``formats.meshes.load_mesh`` calls,
  and a plain numpy read of the same binary PLY (``np.fromfile`` past the header);
- ``embreex``: embreex's own scene of the same triangles (float32 vertices, int32
  indices; ``EmbreeScene`` + ``TriangleMesh``, committed by its first query), and Embree's
  commit alone on the same buffers (``embree.PacketScene``), at each ``--quality``;
- ``bake``: ``aobake.bake('examples/spot/spot.obj', high=PLY, res=2048, samples=S,
  maps=('ao',))`` with the report's stage timings, rays per second and the peak RSS;
- ``low``: the same bake of spot alone (no ``--high``): the low-only trace rate.

Prints one JSON line per measurement (``--json FILE`` keeps them), then medians.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "spot" / "spot.obj"
QUALITIES = {"low": 0, "medium": 1, "high": 2}


def make_high(level: int, cache: Path) -> Path:
    """spot subdivided ``level`` times and displaced, as a binary PLY in ``cache`` (made once)."""
    import numpy as np
    import trimesh

    path = cache / f"spot_sub{level}.ply"
    if path.exists():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    spot = trimesh.load(SPOT, process=False, force="mesh")
    mesh = trimesh.Trimesh(spot.vertices, spot.faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)  # weld the UV seams: one closed surface
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    for _ in range(level):
        v, f = trimesh.remesh.subdivide(v, f)
    high = trimesh.Trimesh(v, f, process=False)
    p = high.vertices
    bump = np.sin(40.0 * p[:, 0]) * np.sin(37.0 * p[:, 1]) * np.sin(31.0 * p[:, 2])
    high.vertices = p + high.vertex_normals * (0.005 * bump)[:, None]
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(high.export(file_type="ply", encoding="binary", vertex_normal=False))
    tmp.replace(path)
    return path


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # kB on Linux


def _read_ply_numpy(path: Path):
    """(vertices (n, 3) float32, faces (m, 3) int32) of a binary little-endian PLY of float
    x y z and uchar-counted int/uint triangles (what ``make_high`` writes)."""
    import numpy as np

    with open(path, "rb") as fh:
        header = []
        while True:
            line = fh.readline().decode("ascii").strip()
            header.append(line)
            if line == "end_header":
                break
        start = fh.tell()
    counts = {w[1]: int(w[2]) for w in (line.split() for line in header) if w[0] == "element"}
    n, m = counts["vertex"], counts["face"]
    props = [line.split() for line in header if line.startswith("property") and "list" not in line]
    vertex_props = len(props)  # all vertex properties are float (x y z)
    raw = np.fromfile(path, dtype=np.uint8, offset=start)
    vertices = raw[:n * 4 * vertex_props].view("<f4").reshape(n, vertex_props)[:, :3]
    tri = raw[n * 4 * vertex_props:n * 4 * vertex_props + m * 13].reshape(m, 13)
    faces = np.ascontiguousarray(tri[:, 1:]).view("<i4").reshape(m, 3)
    return np.ascontiguousarray(vertices), faces


def child_read(path: Path) -> dict:
    import numpy as np
    import trimesh

    t = time.perf_counter()
    mesh = trimesh.load(str(path), process=False)
    trimesh_s = time.perf_counter() - t
    t = time.perf_counter()
    v, f = _read_ply_numpy(path)
    numpy_s = time.perf_counter() - t
    assert np.array_equal(f, mesh.faces) and np.allclose(v, mesh.vertices, atol=0, rtol=1e-7)
    return {"trimesh_read_s": trimesh_s, "numpy_read_s": numpy_s, "triangles": len(f), "vertices": len(v)}


def child_embreex(path: Path, quality: str) -> dict:
    import numpy as np
    import trimesh
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    from aobake import embree

    mesh = trimesh.load(str(path), process=False)
    v = np.ascontiguousarray(mesh.vertices, np.float32)
    f = np.ascontiguousarray(mesh.faces, np.int32)
    del mesh
    out = {"triangles": len(f)}
    if quality == "medium":  # embreex sets no build quality: Embree's default, medium
        t = time.perf_counter()
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene, v, f)
        geometry_s = time.perf_counter() - t
        scene.run(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32), query="OCCLUDED")
        out.update(embreex_s=time.perf_counter() - t, embreex_geometry_s=geometry_s)
        del scene
    if embree.availability().packets:
        t = time.perf_counter()
        embree.PacketScene(v, f.astype(np.uint32), **_quality_kw(quality))
        out["embree_commit_s"] = time.perf_counter() - t
    return out


def _quality_kw(quality: str) -> dict:
    """``PacketScene``'s build quality argument, where this checkout has one."""
    import inspect

    from aobake import embree

    if "quality" in inspect.signature(embree.PacketScene).parameters:
        return {"quality": QUALITIES[quality]}
    if quality != "medium":
        raise SystemExit("this checkout's embree.PacketScene has no build quality")
    return {}


def child_bake(high: Path | None, res: int, samples: int, quality: str) -> dict:
    import aobake
    from aobake import embree

    if os.environ.get("BENCH_COMPACT"):
        embree.COMPACT = True
    if hasattr(embree, "BUILD_QUALITY"):
        embree.BUILD_QUALITY = QUALITIES[quality]
    elif quality != "medium":
        raise SystemExit("this checkout's embree has no BUILD_QUALITY")
    kw = {"high": str(high)} if high is not None else {}
    t = time.perf_counter()
    result = aobake.bake(str(SPOT), res=res, samples=samples, maps=("ao",), **kw)
    wall = time.perf_counter() - t
    rep = result.report
    return {"timings_s": rep["timings_s"], "wall_s": wall, "mrays_per_s": rep["mrays_per_s"],
            "rays_traced": rep["rays_traced"], "threads": rep["threads"], "compile_s": rep["compile"]["seconds"],
            "triangles_high": rep.get("projection", {}).get("high_triangles")}


def run_child(args: list[str]) -> dict:
    done = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, cwd=ROOT)
    if done.returncode:
        sys.stderr.write(done.stderr)
        raise SystemExit(f"child {args} failed ({done.returncode})")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--levels", default="5", help="subdivision levels of the high mesh (5: 6 M, 6: 24 M triangles)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--res", type=int, default=2048)
    p.add_argument("--samples", default="16", help="rays per texel, comma-separated")
    p.add_argument("--quality", default="medium", help="Embree build qualities: low,medium,high")
    p.add_argument("--kinds", default="read,embreex,bake,low")
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "aobake-dense-high")
    p.add_argument("--json", type=Path, help="also append the JSON lines to this file")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        kind, *rest = a.child
        if kind == "read":
            out = child_read(Path(rest[0]))
        elif kind == "embreex":
            out = child_embreex(Path(rest[0]), rest[1])
        else:
            high = None if rest[0] == "-" else Path(rest[0])
            out = child_bake(high, int(rest[1]), int(rest[2]), rest[3])
        out["peak_rss_gb"] = _peak_gb()
        print(json.dumps(out))
        return
    kinds = a.kinds.split(",")
    samples = [int(s) for s in a.samples.split(",")]
    qualities = a.quality.split(",")
    results: dict[tuple, list[dict]] = {}
    for level in (int(x) for x in a.levels.split(",")):
        ply = make_high(level, a.cache)
        jobs = []
        if "read" in kinds:
            jobs.append((("read", level), ["read", str(ply)]))
        for q in qualities:
            if "embreex" in kinds:
                jobs.append((("embreex", level, q), ["embreex", str(ply), q]))
            for s in samples:
                if "bake" in kinds:
                    jobs.append((("bake", level, q, s), ["bake", str(ply), str(a.res), str(s), q]))
        for s in samples:
            if "low" in kinds:
                jobs.append((("low", s), ["bake", "-", str(a.res), str(s), "medium"]))
        for r in range(a.repeat):
            for key, args in jobs:
                if key[0] == "low" and key in results and len(results[key]) > r:
                    continue  # one set of low-only runs serves every level
                out = run_child(args)
                out["key"] = list(key)
                line = json.dumps(out)
                print(line, flush=True)
                if a.json:
                    with open(a.json, "a") as fh:
                        fh.write(line + "\n")
                results.setdefault(key, []).append(out)
    print("\nmedians:")
    for key, runs in results.items():
        flat = []
        for run in runs:
            row = {k: v for k, v in run.items() if isinstance(v, (int, float)) and k != "key"}
            row.update({f"{k}": v for k, v in run.get("timings_s", {}).items()})
            flat.append(row)
        med = {k: round(statistics.median(r[k] for r in flat if k in r), 3) for k in flat[0]}
        print(" ".join(str(k) for k in key), json.dumps(med))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    main()
