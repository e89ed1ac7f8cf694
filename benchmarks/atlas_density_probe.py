"""Probe (issue 17, ours, not in the atlas package): a density term, so that points drawn through P are
uniform on the surface.

    .venv/bin/python benchmarks/atlas_density_probe.py COLLECTION --budget 1800 --lam 0.1 [--preset fast]
        [--seed 0] [--threads 1] [--out benchmarks/results/atlas_density_probe.jsonl]

Points x ~ P mapped by φ̃_s have the surface density ρ_s(φ̃_s(x)) = P(x) / a_s(x), with
a_s = sqrt(det J_sᵀJ_s) the area element. The isometric term pulls a_s to 1 everywhere while P is a
sum of Gaussians that falls off at the edge of its support, so the reconstructed points thin out
where P does, and EMD (which pairs every input point with one reconstructed point) charges that
however well the surface fits (`evaluate_atlas`'s ``emd_uniform`` against ``emd``). The term asks
the density to be constant on the support of P::

    L_density = Σ_s Var_{x ~ P} [ log a_s(x) − log P(x) ]

(scale-free: zero exactly when a_s ∝ P), drawn on one extra set of M domain points per step (a second
φ̃ forward with Jacobians per shape, paid out of the same wall-clock budget). P's density is
differentiable in the means. The rest of the loss is the package's ``atlas_loss`` unchanged; nothing
here changes the atlas package, so the table's cells are not made stale. Records as the metric probe's.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from benchmarks.atlas_metric_probe import probe_cell, probe_parser  # noqa: E402


def log_density(dom, x):
    """log P(x) (N,) of a Gaussian-mixture domain of one patch, differentiable in x and the means."""
    import torch

    s2 = dom.sigma ** 2
    d2 = torch.cdist(x, dom.means) ** 2
    return torch.logsumexp(-0.5 * d2 / s2, dim=1) - math.log(dom.K * 2 * math.pi * s2)


def density_variance(J, logp):
    """Var_x [log a(x) − log P(x)] for J (M, 3, 2) and log P (M,)."""
    G = J.transpose(1, 2) @ J
    det = (G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] ** 2).clamp_min(1e-12)
    d = 0.5 * det.log() - logp
    return ((d - d.mean()) ** 2).mean()


def make_loss(lam: float):
    """The package's atlas_loss plus ``lam`` × L_density (gaussian domains with one patch; else unchanged)."""
    from neuralatlas.atlas.train import atlas_loss as paper_loss

    def atlas_loss(model, pools, config, generator=None):
        total, terms = paper_loss(model, pools, config, generator)
        dom = model.domain
        if lam > 0 and dom.kind == "gaussians" and dom.patches == 1:
            x, patch = dom.sample(config.points, generator=generator)
            logp = log_density(dom, x)
            ld = 0.0
            for s in range(len(pools)):
                _, _, J = model.phi(x, s, patch)
                ld = ld + density_variance(J, logp)
            total = total + lam * ld
            terms["density"] = float(ld.detach())
        elif lam > 0:
            raise ValueError("the density term needs a Gaussian domain with one patch")
        return total, terms

    return atlas_loss


def main(argv=None) -> int:
    a = probe_parser(__doc__, budget=1800.0, lam=0.1, out=HERE / "results" / "atlas_density_probe.jsonl").parse_args(argv)
    rec = probe_cell(a, make_loss(a.lam), {"lam_density": a.lam})
    print(json.dumps({k: rec.get(k) for k in ("collection", "lam_density", "steps", "correspondence_l2",
                                               "correspondence_l2_squared", "chamfer", "emd", "emd_uniform")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
