"""Does charting connected components as separate xatlas meshes help on this machine?

    python benchmarks/bench_unwrap_split.py [--meshes beast.obj,ogre.obj,...] [--repeat 3]

xatlas computes the charts of the meshes added to one atlas in parallel (its own task
scheduler, one task per mesh). For each shared mesh: the seconds of ``generate`` (charts
and one pack at 1024²) with the whole mesh added once, and with each connected component
(faces sharing vertices) added as a mesh of its own; the best of ``--repeat`` runs each.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
DEFAULT = "beast.obj,stanford-bunny.obj,ogre.obj,damaged_helmet/DamagedHelmet.glb,rocker-arm.obj"


def components(faces: np.ndarray, n: int) -> np.ndarray:
    """(m,) component label of each face (faces sharing a vertex are connected)."""
    m = len(faces)
    rows = np.repeat(np.arange(m), 3)
    graph = scipy.sparse.coo_matrix((np.ones(3 * m), (rows, faces.ravel())), shape=(m, n)).tocsr()
    face_face = graph @ graph.T
    return scipy.sparse.csgraph.connected_components(face_face, directed=False)[1]


def generate(parts) -> float:
    import xatlas

    t = time.perf_counter()
    atlas = xatlas.Atlas()
    for positions, faces, normals in parts:
        atlas.add_mesh(positions, faces, normals)
    pack = xatlas.PackOptions()
    pack.resolution = 1024
    atlas.generate(pack_options=pack)
    return time.perf_counter() - t


def main() -> None:
    from aobake.formats.meshes import load_mesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default=DEFAULT)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    print("| mesh | faces | components | one mesh s | one mesh per component s | ratio |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name in a.meshes.split(","):
        mesh = load_mesh(SHARED / name)
        p = mesh.positions.astype(np.float32)
        nrm = mesh.normals.astype(np.float32)
        f = mesh.faces.astype(np.uint32)
        label = components(mesh.faces, len(p))
        parts = []
        for c in np.unique(label):
            sub = mesh.faces[label == c]
            used, local = np.unique(sub, return_inverse=True)
            parts.append((p[used], local.reshape(-1, 3).astype(np.uint32), nrm[used]))
        whole = min(generate([(p, f, nrm)]) for _ in range(a.repeat))
        split = min(generate(parts) for _ in range(a.repeat))
        print(f"| {name} | {len(f):,} | {len(parts)} | {whole:.2f} | {split:.2f} | {split / whole:.2f} |", flush=True)


if __name__ == "__main__":
    main()
