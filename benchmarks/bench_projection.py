"""Which high surface high-to-low baking picks, against answers known without it (issue 25).

Two kinds of high mesh, both made from a low mesh (spot by default):

* **Displaced copies** (``--copies``, shares of the bounding-box diagonal, either sign): every
  vertex moved that far along its unit normal, the faces, UVs and normals kept. The line from a
  low texel's point along its interpolated normal meets the copy's face at the same
  barycentrics, so the right answer is the copy's own bake on those UVs: same resolution,
  samples and seed, hence the same rays per texel. A texel of the high-to-low bake more than
  ``--threshold`` from it baked another surface; the script also counts isolated texels
  (``aobake.core.defects``) of the high-to-low map.
* **The issue's reproduction** (``--subdivided``, world units): the low mesh welded,
  subdivided twice (linear, so on the same surface) and moved along its own vertex normals.
  Its right answer is not known exactly; it is compared with the low-only bake, which a
  displacement of 0.01 barely changes, except where the displaced surfaces cross (spot's ear
  sinks into its head). The texels over the threshold are sorted by what they baked
  (``classify``): the corresponding surface buried inside the high solid (dark in any bake
  of it), the corresponding surface in the open, or another surface.

For both, the texels over the threshold that the report did not count as ambiguous are
counted too (the per-texel flags are read from the projection; the report only sums them).

One JSON object per high mesh is printed and written to ``--out`` (a JSON list).

Usage::

    python benchmarks/bench_projection.py [--res 512] [--samples 64] [--threshold 0.3]
        [--copies -0.01,-0.0025,0.001,0.0025,0.01] [--subdivided 0.01] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import aobake  # noqa: E402
from aobake.core.defects import isolated_texels  # noqa: E402

SPOT = ROOT / "examples" / "spot" / "spot.obj"


def displaced_copy(mesh: Path, share: float) -> Path:
    """``mesh`` with each vertex moved ``share`` of the diagonal along its normal, as OBJ
    with the same faces, UVs and normals, in the system temp directory (the test suite's
    ``test_specks.displaced_copy``)."""
    from test_specks import displaced_copy as write_copy

    return write_copy(mesh, share, Path(tempfile.gettempdir()) / f"{mesh.stem}_copy{share:+g}.obj")


def subdivided_high(mesh: Path, displace: float, subdivisions: int = 2) -> Path:
    """``mesh`` welded (UV seams closed), subdivided ``subdivisions`` times and moved
    ``displace`` along its vertex normals, written as PLY to the system temp directory."""
    import trimesh

    tm = trimesh.load(mesh, force="mesh", process=False)
    tm.merge_vertices(merge_tex=True, merge_norm=True)
    v, f = np.asarray(tm.vertices, float), np.asarray(tm.faces)
    for _ in range(subdivisions):
        v, f = trimesh.remesh.subdivide(v, f)
    high = trimesh.Trimesh(v, f, process=False)
    high = trimesh.Trimesh(v + displace * np.asarray(high.vertex_normals), f, process=False)
    out = Path(tempfile.gettempdir()) / f"{mesh.stem}_sub{subdivisions}_disp{displace:g}.ply"
    high.export(out)
    return out


def bake_recording_ambiguous(*args, **kw):
    """``aobake.bake``, and the linear indices of the texels whose projection was counted as
    ambiguous (``Projection.ambiguous``, which the report only sums), read by wrapping
    ``core.project.project`` and ``Projector.apply`` for the one call."""
    from aobake.core import project as mod

    found, last = [], []
    project, apply = mod.project, mod.Projector.apply

    def recording_project(*a, **k):
        last.append(project(*a, **k))
        return last[-1]

    def recording_apply(self, texels):
        out = apply(self, texels)
        if texels.positions is None:  # one point per texel (no supersampling)
            found.append((texels.index, last[-1]))
        return out

    mod.project, mod.Projector.apply = recording_project, recording_apply
    try:
        result = aobake.bake(*args, **kw)
    finally:
        mod.project, mod.Projector.apply = project, apply
    return result, found


def ambiguous_texels(found) -> np.ndarray:
    """Linear indices of the texels counted as ambiguous, from ``bake_recording_ambiguous``."""
    return np.concatenate([index[p.ambiguous] for index, p in found] or [np.zeros(0, np.int64)])


def classify(found, wrong: np.ndarray, high: Path, shape: tuple[int, int]) -> dict:
    """Which surface the texels ``wrong`` ((w, 2) rows, cols) baked, for a subdivided high mesh.

    Its surface for a low point is the same point moved ``displace`` along the normal, so a
    hit whose |distance| is within 30% of the median over all hits (nearly all texels land
    there) is on the corresponding surface, and any other hit is on another one. A hit is
    buried when a point just outside it (1e-4 of the diagonal along its face normal) lies
    inside the high mesh (trimesh's ``contains``): that surface is inside the high solid, and
    dark in any bake of it.
    """
    import trimesh

    index = np.concatenate([i for i, _ in found])
    face = np.concatenate([p.face for _, p in found])
    bary = np.concatenate([p.bary for _, p in found])
    dist = np.abs(np.concatenate([p.distance for _, p in found]))
    hit = np.concatenate([p.hit for _, p in found])
    typical = float(np.median(dist[hit]))
    tm = trimesh.load(high, force="mesh", process=False)
    v, f = np.asarray(tm.vertices, float), np.asarray(tm.faces)
    lin = wrong[:, 0] * shape[1] + wrong[:, 1]
    at = np.searchsorted(index, lin)
    assert np.array_equal(index[at], lin)
    corr = hit[at] & (np.abs(dist[at] - typical) <= 0.3 * typical)
    corners = v[f[face[at]]]
    q = np.einsum("kj,kjd->kd", bary[at], corners)
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    diagonal = float(np.linalg.norm(v.max(0) - v.min(0)))
    buried = tm.contains(q + 1e-4 * diagonal * n) if tm.is_watertight else np.zeros(len(q), bool)
    return {"high_watertight": bool(tm.is_watertight),
            "over_threshold_corresponding_buried": int((corr & buried).sum()),
            "over_threshold_corresponding_open": int((corr & ~buried).sum()),
            "over_threshold_other_surface": int((~corr).sum()),
            "over_threshold_other_surface_not_ambiguous": int((~corr & ~np.isin(lin, ambiguous_texels(found))).sum())}


def compare(h2l, truth, threshold: float, ambiguous=None) -> dict:
    both = h2l.mask & truth.mask
    diff = np.abs(h2l.images["ao"] - truth.images["ao"])
    wrong = np.argwhere((diff > threshold) & both)
    proj = h2l.report["projection"]
    flagged = np.zeros(both.shape, bool)
    if ambiguous is not None:
        flagged.reshape(-1)[ambiguous] = True
    return {
        "texels": int(both.sum()),
        "texels_over_threshold": len(wrong),
        # Of those, the ones the report did not count as ambiguous.
        "over_threshold_not_ambiguous": (int((~flagged[wrong[:, 0], wrong[:, 1]]).sum())
                                         if ambiguous is not None else None),
        "mean_abs_diff": round(float(diff[both].mean()), 5),
        "isolated_texels": len(isolated_texels(h2l.images["ao"], h2l.mask)),
        "texels_missed": proj["texels_missed"],
        "texels_ambiguous": proj["texels_ambiguous"],
        "project_s": round(h2l.report["timings_s"]["project"], 3),
        "wrong_rows": [int(wrong[:, 0].min()), int(wrong[:, 0].max())] if len(wrong) else None,
        "wrong_cols": [int(wrong[:, 1].min()), int(wrong[:, 1].max())] if len(wrong) else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mesh", type=Path, default=SPOT)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--threshold", type=float, default=0.3)
    ap.add_argument("--copies", default="-0.01,-0.0025,0.001,0.0025,0.01")
    ap.add_argument("--subdivided", default="0.01")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    kw = dict(res=a.res, samples=a.samples, padding=0, maps=("ao",), seed=1)
    results = []
    for share in [float(s) for s in a.copies.split(",") if s]:
        high = displaced_copy(a.mesh, share)
        h2l, ambiguous = bake_recording_ambiguous(str(a.mesh), high=str(high), **kw)
        row = {"high": "copy", "share_of_diagonal": share,
               **compare(h2l, aobake.bake(str(high), **kw), a.threshold, ambiguous_texels(ambiguous))}
        print(json.dumps(row), flush=True)
        results.append(row)
    if a.subdivided:
        low = aobake.bake(str(a.mesh), **kw)
        for d in [float(s) for s in a.subdivided.split(",")]:
            high = subdivided_high(a.mesh, d)
            h2l, ambiguous = bake_recording_ambiguous(str(a.mesh), high=str(high), **kw)
            row = {"high": "subdivided x2", "displace": d,
                   **compare(h2l, low, a.threshold, ambiguous_texels(ambiguous))}
            wrong = np.argwhere((np.abs(h2l.images["ao"] - low.images["ao"]) > a.threshold) & h2l.mask & low.mask)
            row.update(classify(ambiguous, wrong, high, low.mask.shape))
            print(json.dumps(row), flush=True)
            results.append(row)
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"mesh": a.mesh.name, "res": a.res, "samples": a.samples,
                                     "threshold": a.threshold, "runs": results}, indent=1) + "\n")


if __name__ == "__main__":
    main()
