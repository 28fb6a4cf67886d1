"""Accuracy of the two estimators at equal rays, on the sphere-over-plane scene.

    python benchmarks/bench_estimator.py --samples 16,24,64,100,256,1024 --estimators net,replicates

Plane texels (128²) against the closed-form accessibility: the measured RMSE, the reported
RMSE over the measured, the rate the net's error was scaled with, and the reported over
measured RMSE in four rings of distance from the sphere's foot (per-region calibration).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import aobake

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenes import plane_under_sphere, sphere_over_plane_ao  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", default="16,64,256")
    ap.add_argument("--estimators", default="net,replicates")
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    mesh = plane_under_sphere()
    print("estimator  spp  measured  reported/measured  gamma  rings (reported/measured)")
    for est in a.estimators.split(","):
        for spp in (int(x) for x in a.samples.split(",")):
            r = aobake.bake(mesh, res=a.res, samples=spp, maps=("ao", "error"), padding=0, seed=a.seed,
                            estimator=est)
            rows, cols = np.nonzero(r.mask)
            x = ((cols + 0.5) / a.res * 2 - 1) * 4.0
            y = ((1 - (rows + 0.5) / a.res) * 2 - 1) * 4.0
            rho = np.hypot(x, y)
            err = r.images["ao"][rows, cols] - sphere_over_plane_ao(rho)
            se = r.error[rows, cols].astype(np.float64)
            measured = float(np.sqrt(np.mean(err**2)))
            rings = [np.sqrt(np.mean(se[s] ** 2) / np.mean(err[s] ** 2))
                     for s in ((rho >= lo) & (rho < lo + 1) for lo in range(4))]
            print(f"{est:10s} {spp:4d}  {measured:.5f}  {np.sqrt(np.mean(se**2)) / measured:.3f}  "
                  f"{r.report['variance_exponent']:.3f}  " + " ".join(f"{v:.2f}" for v in rings))


if __name__ == "__main__":
    main()
