"""Probe (issue 17, ours, not in the atlas package): a cross-shape metric-consistency term.

    .venv/bin/python benchmarks/atlas_metric_probe.py COLLECTION --budget 300 --lam 1e-3 [--preset fast]
        [--seed 0] [--threads 1] [--out benchmarks/results/atlas_metric_probe.jsonl]

The collections of the atlas table are articulated shapes of one class (SHREC'07 teddies, ants):
the map between two of them is close to an isometry. In the paper's formulation nothing ties
shape i's chart to shape j's but the shared networks, and over a 30-minute run the charts drift
apart (correspondence 8.8-14.7 ×10⁻² against AtlasNet-1's paper figure 2.6). The term asks the
first fundamental forms of every shape at the *same* domain points to agree::

    G_s(x) = J_s(x)ᵀ J_s(x) / a_s,     a_s = mean_x sqrt(det G_s(x))  (scale out each shape's size)
    L_metric = mean_x Σ_s ‖G_s(x) − Ḡ(x)‖²_F,   Ḡ = mean_s G_s

which is zero exactly when every φ_j ∘ φ_i⁻¹ is a similarity in the metric sense (a near-isometric
correspondence through the shared domain). To get J_s at the same x for all shapes at no extra
forward pass, the domain is sampled once per step for the whole collection (the paper's loss draws
M points per shape; both are unbiased). Each probe appends one record (commit, machine, threads,
load before and after, training and evaluation seconds, the same metrics as the table's cells) to
``--out``. Nothing here changes the atlas package: the loss is swapped in this process only, so the
table's cells are not made stale. ``--lam 0`` with ``--shared-x`` measures the shared sampling alone.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Optional

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from benchmarks.atlas_benchmark import METRICS  # noqa: E402
from benchmarks.atlas_provenance import git_commit, machine  # noqa: E402
from benchmarks.common import DATA  # noqa: E402


def metric_consistency(Js: list) -> "torch.Tensor":
    """L_metric of ``Js``: a list over shapes of J_s (M, 3, 2) at the same domain points."""
    import torch

    G = torch.stack([J.transpose(1, 2) @ J for J in Js])              # (S, M, 2, 2)
    det = (G[..., 0, 0] * G[..., 1, 1] - G[..., 0, 1] ** 2).clamp_min(1e-12)
    a = det.sqrt().mean(1).clamp_min(1e-12)                           # (S,) mean area element
    G = G / a[:, None, None, None]
    return ((G - G.mean(0, keepdim=True)) ** 2).sum((-1, -2)).mean(1).sum()


def make_loss(lam: float, shared_x: bool):
    """atlas_loss of neuralatlas.atlas.train with one domain draw per step and ``lam`` × L_metric."""
    import torch

    from neuralatlas.atlas.losses import chamfer, cycle_2d, cycle_6d, isometric_energy

    def atlas_loss(model, pools, config, generator=None):
        M, dom = config.points, model.domain
        per_comp = dom.kind != "squares" and M % dom.K == 0
        terms = {"chamfer": 0.0, "chamfer_2d": 0.0, "cycle": 0.0, "iso": 0.0, "rep": 0.0, "metric": 0.0}
        total = 0.0
        Js = []
        shared = dom.sample(M, generator=generator, per_component=per_comp) if shared_x else None
        for s, pool in enumerate(pools):
            x, patch = shared if shared_x else dom.sample(M, generator=generator, per_component=per_comp)
            y6 = pool[torch.randint(0, pool.shape[0], (M,), generator=generator).to(pool.device)]
            xyz, n, J = model.phi(x, s, patch)
            Js.append(J)
            if config.normals:
                l6 = chamfer(torch.cat([xyz, n], 1), y6, variant=config.chamfer)
            else:
                l6 = chamfer(xyz, y6[:, :3], variant=config.chamfer)
            total = total + config.lambda_6d * l6
            terms["chamfer"] += float(l6.detach())
            if config.chart_map:
                u = model.chart(y6[:, :3], y6[:, 3:], s)
                l2 = chamfer(u, x, variant=config.chamfer)
                x_back = model.chart(xyz, n, s)
                xyz2, n2, _ = model.phi(u, s)
                lc = cycle_2d(x, x_back) + cycle_6d(y6, torch.cat([xyz2, n2], 1))
                total = total + config.lambda_2d * l2 + config.cycle_weight * lc
                terms["chamfer_2d"] += float(l2.detach())
                terms["cycle"] += float(lc.detach()) / M
            if config.isometric:
                li = isometric_energy(J, squared=config.iso_squared).sum()
                total = total + config.iso_weight * li
                terms["iso"] += float(li.detach()) / M
        if lam > 0 and shared_x and len(Js) > 1:
            lm = metric_consistency(Js)
            total = total + lam * lm
            terms["metric"] = float(lm.detach())
        if config.repulsion and dom.learnable:
            rep = dom.repulsion(cutoff=config.repulsion_cutoff)
            total = total + len(pools) * config.lambda_rep * rep
            terms["rep"] = float(rep.detach())
        return total, terms

    return atlas_loss


def run_probe(collection: str, *, loss, budget: float, preset: str = "fast", method: str = "full", seed: int = 0,
              threads: int = 1, out: Path, extra: dict, overrides: Optional[dict] = None,
              save: Optional[Path] = None, after=None) -> dict:
    """Train one collection cell with ``loss`` swapped for ``neuralatlas.atlas.train.atlas_loss`` (in this
    process only; None keeps the package's loss), evaluate it as the table's cells are, append the record
    (``extra`` + provenance) to ``out``.

    ``overrides``: AtlasConfig fields set on top of the preset (recorded); ``save``: where to keep the
    atlas; ``after(atlas) -> dict``: extra measurements added to the record (outside the clock)."""
    import torch

    torch.set_num_threads(threads)
    import neuralatlas.atlas.train as train
    from neuralatlas.atlas import atlas_config, evaluate_atlas, fit_atlas, read_shape

    if loss is not None:
        train.atlas_loss = loss
    files = [DATA / "shrec07" / f"{collection}_{k}.obj" for k in range(1, 5)]
    rec = {"collection": collection, "method": method, "preset": preset, "seed": seed, "budget": budget, **extra,
           "commit": git_commit(), "machine": {**machine(), "threads": threads},
           "started_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "load_before": list(os.getloadavg())}
    shapes = [read_shape(str(f)) for f in files]
    cfg = atlas_config(preset, method, budget_s=budget, **(overrides or {}))
    t0 = time.perf_counter()
    atlas = fit_atlas(shapes, cfg, seed=seed)
    rec["train_seconds"] = round(time.perf_counter() - t0, 1)
    if overrides:
        rec["overrides"] = dict(overrides)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        rec["atlas_file"] = str(atlas.save(save))
    t1 = time.perf_counter()
    ev = evaluate_atlas(atlas, keypoints=[str(f.with_suffix(".vts")) for f in files], seed=seed)
    rec.update({k: ev.get(k) for k in METRICS})
    rec.update({"floor": ev["floor"], "eval_seconds": round(time.perf_counter() - t1, 1), "steps": atlas.train["steps"],
                "seconds_per_step": atlas.train["seconds_per_step"], "pairs": ev.get("pairs"),
                "last_terms": atlas.history[-1] if atlas.history else None,
                "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
                "load_after": list(os.getloadavg())})
    if after is not None:
        rec.update(after(atlas))
        rec["load_after"] = list(os.getloadavg())
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    return rec


def probe_parser(doc: str, *, budget: float, lam: float, out: Path) -> argparse.ArgumentParser:
    """The options every probe shares (collection, budget, λ, preset, method, seed, threads, output)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("collection", choices=["teddy", "ant"])
    ap.add_argument("--budget", type=float, default=budget)
    ap.add_argument("--lam", type=float, default=lam)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--method", default="full")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=out)
    return ap


def probe_cell(a: argparse.Namespace, loss, extra: dict) -> dict:
    """:func:`run_probe` with the options of :func:`probe_parser`."""
    return run_probe(a.collection, loss=loss, budget=a.budget, preset=a.preset, method=a.method, seed=a.seed,
                     threads=a.threads, out=a.out, extra=extra)


def main(argv=None) -> int:
    ap = probe_parser(__doc__, budget=300.0, lam=1e-3, out=HERE / "results" / "atlas_metric_probe.jsonl")
    ap.add_argument("--no-shared-x", dest="shared_x", action="store_false")
    a = ap.parse_args(argv)
    rec = probe_cell(a, make_loss(a.lam, a.shared_x), {"lam_metric": a.lam, "shared_x": a.shared_x})
    print(json.dumps({k: rec[k] for k in ("collection", "lam_metric", "shared_x", "steps", "correspondence_l2",
                                           "correspondence_l2_surface", "chamfer", "emd", "lr_swap_fraction")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
