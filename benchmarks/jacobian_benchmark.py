"""Benchmark: ways to get the Jacobian J (N, 3, 2) of a surface network, with a backward pass through it.

    python -m benchmarks run jacobian     # = python benchmarks/jacobian_benchmark.py

"analytic" is the networks' own ``forward_with_jacobian`` (J propagated
layer by layer); "forward"/"backward" are ``neuralatlas.diffgeo.jacobian``
with forward-mode AD (two JVPs) and reverse mode (one autograd call per
output row). Each timing: the median of 7 calls of J + mean symmetric
Dirichlet of JᵀJ + backward, torch with 2 threads. No training: every method
gets the same 7 timed calls after one warm-up. One cell per network in
results/jacobian.cells.jsonl; writes jacobian.json and jacobian.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.common import Benchmark  # noqa: E402

CODE_PATHS = ["benchmarks/jacobian_benchmark.py", "src/neuralatlas/maps/networks.py", "src/neuralatlas/diffgeo"]
CAPTION = ("Time of J (N, 3, 2) + mean symmetric Dirichlet of JᵀJ + backward for three surface networks, median of "
           "7 calls after a warm-up, torch on 2 threads (the machine's load is recorded per cell: on a shared CPU "
           "these timings are noisy).")


def _case(name: str):
    from neuralatlas.maps.networks import FeatureGridMLP, GridConfig, ResidualConfig, ResidualMLP

    torch.manual_seed(0)
    if name == "paper ResidualMLP (10×256)":
        return ResidualMLP(ResidualConfig()), 4096
    if name == "fast grid 256² + affine":
        return FeatureGridMLP(GridConfig(resolutions=[], channels=0, layers=0, direct_resolution=256)), 16384
    return FeatureGridMLP(GridConfig()), 16384


CASES = ["paper ResidualMLP (10×256)", "fast grid 256² + affine", "grid 16..128 ×4 + MLP 64×2"]


def one(name: str) -> dict:
    from neuralatlas.diffgeo import first_fundamental_form, jacobian, symmetric_dirichlet

    torch.set_num_threads(2)
    net, n = _case(name)
    uv = torch.rand(n, 2) * 2 - 1
    res = {}
    for method in ("analytic", "forward", "backward"):
        def call():
            net.zero_grad(set_to_none=True)
            J = net.forward_with_jacobian(uv)[1] if method == "analytic" else jacobian(net, uv, method=method)[1]
            symmetric_dirichlet(first_fundamental_form(J)).mean().backward()
        try:
            call()
        except NotImplementedError:
            res[method] = None
            continue
        ts = []
        for _ in range(7):
            t = time.perf_counter()
            call()
            ts.append(time.perf_counter() - t)
        res[method] = round(1e3 * sorted(ts)[3], 2)
    return {"network": name, "N": n, "ms": res}


def table(cells: list[dict]) -> str:
    fmt = lambda v: "n/a" if v is None else f"{v:.0f}"
    lines = ["| network | N | analytic ms | forward-mode ms | reverse-mode ms | load before |", "|---|---|---|---|---|---|"]
    for c in cells:
        r = c["row"]
        lines.append(f"| {r['network']} | {r['N']} | {fmt(r['ms']['analytic'])} | {fmt(r['ms']['forward'])} "
                     f"| {fmt(r['ms']['backward'])} | {c['load_before'][0] if c['load_before'] else '?'} |")
    return "\n".join(lines)


def run(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="jacobian_benchmark")
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    bench = Benchmark("jacobian", code_paths=CODE_PATHS, caption=CAPTION, fresh=a.fresh)
    for name in CASES:
        bench.cell({"network": name}, lambda: one(name))
    print(bench.render(table))


if __name__ == "__main__":
    run()
