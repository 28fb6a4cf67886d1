"""Digest every output byte of a fixed set of bakes, to check that a change alters none.

    python benchmarks/output_digest.py before.json        # bakes, writes the digest
    python benchmarks/output_digest.py --compare before.json after.json

Each bake runs ``python -m aobake`` in a subprocess, so pointing ``PYTHONPATH`` at another
checkout's source digests that version with the same script (the refactor check of issue 12:
the commit before against the commit after). Images, meshes and headers are hashed as they
are; JSON reports and batch records are hashed after dropping what measures the run rather
than the bake (timings, rays per second, host names, absolute output paths). The bakes always
run in the same folder (``--work``, emptied first), because the settings stored in every
output name the input files by their paths.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "spot" / "spot.obj"
SKY = ROOT / "examples" / "env" / "sky.exr"

#: Keys whose values describe the run (clock, machine, paths, which tracer the machine
#: allowed), not what was baked.
VOLATILE = re.compile(r"(time|seconds|_s$|mrays|per_s|per_min|host|pid|elapsed|started|finished|duration|worker|"
                      r"^outputs$|^report$|^compile$|path|^tracer)", re.I)


def make_inputs(d: Path, out: Path) -> dict[str, Path]:
    """Meshes the bakes read, made with trimesh alone (no aobake code)."""
    import trimesh

    spot = trimesh.load(SPOT, process=False, force="mesh")
    # Two copies of spot side by side, the second's UVs moved one tile right: UDIM 1001 and 1002.
    # (UVs clipped into the tile: spot's few faces outside [0, 1) would make it no UDIM layout.)
    a = spot.copy()
    a.visual.uv = np.clip(np.asarray(spot.visual.uv), 0.0, 0.999)
    b = a.copy()
    b.apply_translation([2.0, 0.0, 0.0])
    b.visual.uv = np.asarray(a.visual.uv) + [1.0, 0.0]
    udim = trimesh.util.concatenate([a, b])
    paths = {"udim": d / "twin.obj"}
    udim.export(paths["udim"])
    # A denser, slightly bumped copy of spot as the high mesh of a high-to-low bake.
    hv, hf = trimesh.remesh.subdivide(spot.vertices, spot.faces)
    high = trimesh.Trimesh(hv, hf, process=False)
    high.vertices += high.vertex_normals * 0.004 * np.sin(40.0 * high.vertices[:, :1])
    paths["high"] = d / "spot_high.ply"
    high.export(paths["high"])
    # A tangent-space normal map: a gentle ripple, 8-bit unorm, OpenGL convention.
    from PIL import Image

    y, x = np.mgrid[0:64, 0:64] / 64.0
    n = np.stack([0.2 * np.sin(12 * x), 0.2 * np.cos(9 * y), np.ones_like(x)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    paths["normal"] = d / "ripple_normal.png"
    Image.fromarray(np.rint((n * 0.5 + 0.5) * 255).astype(np.uint8)).save(paths["normal"])
    manifest = d / "assets.toml"
    manifest.write_text(f'[defaults]\nres = 64\nsamples = 8\nout-dir = "{(out / "batch").as_posix()}"\n\n'
                        f'[[assets]]\nmesh = "{SPOT.as_posix()}"\nmaps = "ao,bent,error"\n\n'
                        f'[[assets]]\nmesh = "{paths["udim"].as_posix()}"\nsamples = 4\n')
    paths["manifest"] = manifest
    return paths


def bakes(inp: dict[str, Path], out: Path) -> list[tuple[str, list[str]]]:
    s = str(SPOT)
    common = ["--res", "96", "--samples", "16", "--threads", "2", "-q"]
    return [
        ("rays", [s, *common, "--maps", "ao,bent,error"]),
        ("rays_object_cone", [s, *common, "--bent-space", "object", "--bent-cone", "--float32"]),
        ("rays_png_pack_gltf", [s, *common, "--format", "png16", "--pack", "gltf-orm",
                                "--gltf", str(out / "rays_png_pack_gltf" / "spot.glb")]),
        ("rays_png8_dx", [s, *common, "--format", "png8", "--normal-convention", "directx"]),
        ("normal_map", [s, *common, "--normal-map", str(inp["normal"])]),
        ("adaptive_rmse", [s, "--res", "96", "--target-rmse", "0.02", "--threads", "2", "-q"]),
        ("adaptive_texel", [s, "--res", "64", "--target-error", "0.05", "--max-samples", "256", "-q"]),
        ("random_sampler", [s, *common, "--sampler", "random"]),
        ("rules", [s, *common, "--supersample", "4", "--ignore-backfaces", "--ground-plane", "--up", "y",
                   "--max-distance", "0.3", "--falloff", "smooth", "--spread-angle", "120"]),
        ("same_part", [str(inp["udim"]), *common, "--self-occlusion", "same-part"]),
        ("udim", [str(inp["udim"]), *common, "--maps", "ao,bent,error"]),
        ("high_to_low", [s, *common, "--high", str(inp["high"]), "--cage-distance", "0.03,0.02"]),
        ("high_to_low_ss", [s, *common, "--high", str(inp["high"]), "--supersample", "4"]),
        ("bounce", [s, *common, "--bounces", "1", "--albedo", "0.6", "--maps", "ao,bent,indirect"]),
        ("bounce_material", [s, *common, "--bounces", "1", "--albedo-map", "material"]),
        ("disks", [s, "--res", "96", "--method", "disks", "--maps", "ao,bent", "-q"]),
        ("disks_bounce", [s, "--res", "96", "--method", "disks", "--bounces", "1", "--albedo", "0.5",
                          "--maps", "ao,indirect", "-q"]),
        ("per_vertex", [s, "--per-vertex", "--samples", "8", "-q"]),
        ("per_vertex_area", [s, "--per-vertex", "--samples", "8", "--vertex-fit", "area", "-q"]),
        ("unwrap", [s, "--res", "64", "--samples", "8", "--unwrap", "-q"]),
        ("light", ["light", s, "--env", str(SKY), "--res", "64", "--samples", "16", "--reference-samples", "32"]),
        ("preview", ["preview", s, "--env", str(SKY), "-o", str(out / "preview" / "p.png"), "--size", "96x64",
                     "--res", "64", "--samples", "8"]),
        ("convergence", ["convergence", s, "--res", "32", "--samples", "4,16", "--reference-samples", "64"]),
        ("compose", ["compose-normals", str(inp["normal"]), str(inp["normal"]), "--tiling", "2",
                     "-o", str(out / "compose" / "c.png")]),
        ("batch", ["batch", str(inp["manifest"]), "--workers", "1", "--report", str(out / "batch" / "records.jsonl")]),
    ]


def _scrub(value):
    if isinstance(value, dict):
        return {k: _scrub(v) for k, v in value.items() if not VOLATILE.search(k)}
    if isinstance(value, list):
        return [_scrub(v) for v in value]
    return value


def digest_file(path: Path) -> str:
    data = path.read_bytes()
    if path.suffix == ".json":
        data = json.dumps(_scrub(json.loads(data)), sort_keys=True).encode()
    elif path.suffix == ".jsonl":
        # One record per asset as each finishes: the order is the pool's, not the bake's.
        data = b"\n".join(sorted(json.dumps(_scrub(json.loads(line)), sort_keys=True).encode()
                                 for line in data.splitlines() if line.strip()))
    elif path.suffix == ".csv":
        rows = [line.split(",") for line in data.decode().splitlines()]
        keep = [i for i, name in enumerate(rows[0]) if not VOLATILE.search(name)]
        data = "\n".join(",".join(r[i] for i in keep) for r in rows).encode()
    elif path.name.endswith("_convergence.png"):
        return "(a plot of timings: not compared)"
    return hashlib.sha256(data).hexdigest()


def run(digest: Path, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    inp_dir = out / "inputs"
    inp_dir.mkdir(exist_ok=True)
    inp = make_inputs(inp_dir, out)
    result: dict[str, dict] = {}
    for name, args in bakes(inp, out):
        d = out / name
        d.mkdir(exist_ok=True)
        if args[0] not in ("preview", "compose-normals", "batch"):
            args = [*args, "--out-dir", str(d)]
        proc = subprocess.run([sys.executable, "-m", "aobake", *args], capture_output=True, text=True,
                              env={**os.environ, "PYTHONHASHSEED": "0"})
        files = {str(p.relative_to(d)): digest_file(p) for p in sorted(d.rglob("*")) if p.is_file()}
        result[name] = {"exit": proc.returncode, "files": files}
        status = "ok" if proc.returncode == 0 else f"exit {proc.returncode}: {proc.stderr.strip()[-300:]}"
        print(f"{name:20s} {len(files):3d} files  {status}", flush=True)
    digest.write_text(json.dumps(result, indent=1, sort_keys=True))
    return result


def compare(a: Path, b: Path) -> int:
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    bad = 0
    for name in sorted(set(da) | set(db)):
        ra, rb = da.get(name), db.get(name)
        if ra == rb:
            print(f"same     {name} ({len(ra['files'])} files)")
            continue
        bad += 1
        if ra is None or rb is None:
            print(f"MISSING  {name}")
            continue
        for f in sorted(set(ra["files"]) | set(rb["files"])):
            if ra["files"].get(f) != rb["files"].get(f):
                print(f"DIFFERS  {name}/{f}")
        if ra["exit"] != rb["exit"]:
            print(f"DIFFERS  {name}: exit {ra['exit']} vs {rb['exit']}")
    print(f"{len(set(da) | set(db)) - bad} bakes identical, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", type=Path)
    p.add_argument("--compare", action="store_true", help="compare two digests; exit 1 if any bake differs")
    p.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "aobake-output-digest")
    a = p.parse_args()
    sys.exit(compare(*a.paths) if a.compare else (run(a.paths[0], a.work) and 0))
