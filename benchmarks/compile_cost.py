"""What compiling the numba kernels costs: the README's first command, cold cache then warm.

    PYTHONPATH=. python benchmarks/compile_cost.py [--res 1024] [--json out.json]

Runs ``python -m aobake examples/spot/spot.obj --res RES`` twice in subprocesses with
``NUMBA_CACHE_DIR`` pointing at a fresh temporary folder (so the first run compiles every
kernel it calls and the second loads them all), and prints the wall time of each run, the
stage times of each report, and the seconds each kernel took to compile in the first run
(from numba's event API, exclusive of the kernels it calls; ``aobake._jit.compiled_kernels``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "spot" / "spot.obj"

# Runs the CLI in-process so the compile recorder of aobake._jit can be read afterwards.
CHILD = """
import json, sys, atexit
from aobake import _jit
stats = sys.argv[1]
def dump():
    with open(stats, "w") as fh:
        json.dump({"kernels": _jit.compiled_kernels(), "cache": _jit.cache_location().as_dict()}, fh)
atexit.register(dump)
from aobake.cli import main
sys.argv = ["aobake"] + sys.argv[2:]
main()
"""


def run(cache: Path, out: Path, res: int, stats: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", CHILD, str(stats), str(SPOT), "--res", str(res), "--out-dir", str(out),
                    "-q"], env=env, check=True)
    wall = time.perf_counter() - t
    report = json.loads((out / "spot_bake.json").read_text())
    return {"wall_s": round(wall, 2), "timings_s": report["timings_s"], **json.loads(stats.read_text())}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=1024)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="aobake-compile-cost-") as d:
        d = Path(d)
        cold = run(d / "cache", d / "out", args.res, d / "cold.json")
        warm = run(d / "cache", d / "out", args.res, d / "warm.json")
    kernels = sorted(cold["kernels"].items(), key=lambda kv: -kv[1])
    print(f"first run {cold['wall_s']:.2f} s, warm run {warm['wall_s']:.2f} s, "
          f"ratio {cold['wall_s'] / warm['wall_s']:.2f}")
    print("stages cold:", cold["timings_s"])
    print("stages warm:", warm["timings_s"])
    print(f"compiled in the first run: {sum(v for _, v in kernels):.2f} s in {len(kernels)} kernels; "
          f"in the warm run: {sum(warm['kernels'].values()):.2f} s")
    for name, seconds in kernels:
        print(f"  {seconds:7.3f}  {name}")
    if args.json:
        args.json.write_text(json.dumps({"cold": cold, "warm": warm}, indent=1))


if __name__ == "__main__":
    main()
