"""Regenerate the tables in benchmarks/results/: ``python -m benchmarks run [NAME ...] [-- ARGS]``.

    python -m benchmarks list                 # the benchmarks, their results files and code paths
    python -m benchmarks run                  # all of them, smallest first (resumable: finished cells are kept)
    python -m benchmarks run fit implicit     # some of them
    python -m benchmarks run fit -- --fresh   # extra arguments go to every benchmark named

Each benchmark runs as its own process (``benchmarks/NAME_benchmark.py``), one after the
other, so they do not compete for the CPU. ``make benchmarks`` is ``python -m benchmarks run``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

# Smallest first. Each entry: the script and the results stem it writes.
BENCHMARKS = {
    "keypoints": "keypoints_benchmark.py",
    "jacobian": "jacobian_benchmark.py",
    "fit": "fit_benchmark.py",
    "param": "param_benchmark.py",
    "implicit": "implicit_benchmark.py",
    "map": "map_benchmark.py",
    "collection": "collection_benchmark.py",
    "batch": "batch_benchmark.py",
    "texture_bake": "texture_bake.py",
    "atlas": "atlas_benchmark.py",
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    extra: list[str] = []
    if "--" in rest:
        i = rest.index("--")
        rest, extra = rest[:i], rest[i + 1:]
    present = {k: v for k, v in BENCHMARKS.items() if (HERE / v).exists()}
    if cmd == "list":
        for k, v in present.items():
            print(f"{k:12s} benchmarks/{v} -> benchmarks/results/{k}.json")
        return 0
    if cmd != "run":
        print(f"unknown command {cmd!r}; use run or list", file=sys.stderr)
        return 2
    bad = [n for n in rest if n not in present]
    if bad:
        print(f"unknown benchmark {', '.join(bad)}; choose from {', '.join(present)}", file=sys.stderr)
        return 2
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")]))}
    # one torch thread unless a benchmark sets its own (as `make benchmarks` does): a driver that spawns its
    # cells would otherwise record torch's default thread count in its machine record, not the cells' one
    env.setdefault("OMP_NUM_THREADS", "1")
    failed = []
    for name in rest or list(present):
        t = time.perf_counter()
        print(f"[{time.strftime('%H:%M:%S')}] benchmark {name}", flush=True)
        r = subprocess.run([sys.executable, str(HERE / present[name]), *extra], cwd=ROOT, env=env)
        print(f"[{time.strftime('%H:%M:%S')}] benchmark {name}: exit {r.returncode} after "
              f"{time.perf_counter() - t:.0f} s", flush=True)
        if r.returncode:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
