"""Benchmark: ways to get the Jacobian J (N, 3, 2) of a surface network, with a backward pass through it.

    .venv/bin/python benchmarks/jacobian_benchmark.py

"analytic" is the networks' own ``forward_with_jacobian`` (J propagated
layer by layer); "forward"/"backward" are ``neuralatlas.diffgeo.jacobian``
with forward-mode AD (two JVPs) and reverse mode (one autograd call per
output row). Each timing: the median of 7 calls of J + mean symmetric
Dirichlet of JᵀJ + backward, torch with 2 threads. Writes results/jacobian.md.
"""
from __future__ import annotations

import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent


def main() -> None:
    from neuralatlas.diffgeo import first_fundamental_form, jacobian, symmetric_dirichlet
    from neuralatlas.maps.networks import FeatureGridMLP, GridConfig, ResidualConfig, ResidualMLP

    torch.set_num_threads(2)
    torch.manual_seed(0)
    cases = [("paper ResidualMLP (10×256)", ResidualMLP(ResidualConfig()), 4096),
             ("fast grid 256² + affine", FeatureGridMLP(GridConfig(resolutions=[], channels=0, layers=0,
                                                                    direct_resolution=256)), 16384),
             ("grid 16..128 ×4 + MLP 64×2", FeatureGridMLP(GridConfig()), 16384)]
    lines = ["| network | N | analytic ms | forward-mode ms | reverse-mode ms |", "|---|---|---|---|---|"]
    for name, net, n in cases:
        uv = torch.rand(n, 2) * 2 - 1
        res = {}
        for method in ("analytic", "forward", "backward"):
            def run():
                net.zero_grad(set_to_none=True)
                J = net.forward_with_jacobian(uv)[1] if method == "analytic" else jacobian(net, uv, method=method)[1]
                symmetric_dirichlet(first_fundamental_form(J)).mean().backward()
            try:
                run()
            except NotImplementedError:
                res[method] = None
                continue
            ts = []
            for _ in range(7):
                t = time.perf_counter()
                run()
                ts.append(time.perf_counter() - t)
            res[method] = 1e3 * sorted(ts)[3]
        fmt = lambda v: "n/a" if v is None else f"{v:.0f}"
        lines.append(f"| {name} | {n} | {fmt(res['analytic'])} | {fmt(res['forward'])} | {fmt(res['backward'])} |")
    table = "\n".join(lines)
    print(table)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "jacobian.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
