"""Probe (issue 17, ours): one collection cell with AtlasConfig fields changed, and where its surface has gaps.

    .venv/bin/python benchmarks/atlas_config_probe.py COLLECTION --set alpha=0.01 [--set lambda_2d=0.1]
        [--budget 1800] [--preset fast] [--seed 2] [--threads 1]
        [--out benchmarks/results/atlas_config_probe.jsonl]

The table's cells measure presets; this measures one change of a preset's fields (``--set``, values
read as JSON) on the same code path, without a new preset: the atlas package is unchanged, so no
cell of the table goes stale. Each run appends one record (the table's metrics, provenance, the
overrides) to ``--out`` and keeps its atlas under ``benchmarks/cache/atlas_probes/``.

Beside the table's metrics it records the *dense gaps* (:func:`dense_gaps`): the mean distance from
20 000 input samples to 200 000 reconstructed points drawn through P (``gap_in_to_rec``) and back
(``gap_rec_to_in``), ×10⁻², with the same figure between two input samples as ``gap_floor``. At
200 000 points the reconstruction's sampling density no longer matters (on the kept teddy atlas of
seed 0 the input-to-reconstruction mean is 3.20 at 2000 points, 2.05 at 20 000, 1.74 at 200 000,
1.66 at 10⁶ and 1.53 on a 1000² grid over the whole domain), so ``gap_in_to_rec`` measures the parts
of the input that φ's image does not reach at all: what the protocol's Chamfer charges beyond the
sampling.

``--fixed-codes`` keeps the per-shape latent codes at their random initial values (the networks learn, the
codes do not), as the released code's ``run_collection.py`` does: its optimiser takes the model's parameters
and the two code embeddings are not among them. The atlas package is unchanged: the probe's process turns
off the codes' gradients after the model is built (:func:`frozen_codes`).
"""
from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from benchmarks.atlas_metric_probe import probe_parser, run_probe  # noqa: E402

PROBES = HERE / "cache" / "atlas_probes"


def dense_gaps(atlas, *, n_rec: int = 200_000, n_in: int = 20_000, seed: int = 0) -> dict:
    """Mean nearest-neighbour distances (×10⁻², means over shapes) between dense samples.

    ``gap_in_to_rec``: input samples (n_in) to reconstructed points drawn through P (n_rec);
    ``gap_rec_to_in``: the reverse; ``gap_floor``: n_in input samples to n_rec other input samples.
    """
    import numpy as np
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    a, b, f = [], [], []
    for i, sh in enumerate(atlas.shapes):
        _, _, X, _ = atlas.sample(i, n_rec, seed=seed + 7919 * (i + 1))
        Y, _ = sh.sample(n_in, rng)
        Y2, _ = sh.sample(n_rec, rng)
        other = cKDTree(Y2)
        a.append(cKDTree(X).query(Y)[0].mean())
        b.append(other.query(X[:n_in])[0].mean())
        f.append(other.query(Y)[0].mean())
    return {"gap_in_to_rec": 100 * float(np.mean(a)), "gap_rec_to_in": 100 * float(np.mean(b)),
            "gap_floor": 100 * float(np.mean(f))}


@contextlib.contextmanager
def frozen_codes():
    """Within the block: every :class:`~neuralatlas.atlas.model.AtlasModel` built keeps its latent codes
    ``codes_phi``, ``codes_psi`` (n_shapes, L) at their initial values (``requires_grad`` off, so Adam
    never steps them: a parameter without a gradient is skipped). The class is restored on exit."""
    from neuralatlas.atlas import model

    init = model.AtlasModel.__init__

    def __init__(self, *args, **kwargs):
        init(self, *args, **kwargs)
        for c in (self.codes_phi, self.codes_psi):
            if c is not None:
                c.requires_grad_(False)

    model.AtlasModel.__init__ = __init__
    try:
        yield
    finally:
        model.AtlasModel.__init__ = init


def parse_sets(items: list[str]) -> dict:
    """``["alpha=0.01", "points=2000"]`` → ``{"alpha": 0.01, "points": 2000}`` (values as JSON, else strings)."""
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k:
            raise SystemExit(f"--set wants KEY=VALUE (got {it!r})")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv=None) -> int:
    ap = probe_parser(__doc__, budget=1800.0, lam=0.0, out=HERE / "results" / "atlas_config_probe.jsonl")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="an AtlasConfig field for this run (repeatable)")
    ap.add_argument("--fixed-codes", action="store_true",
                    help="keep the latent codes at their initial values (the released code's training)")
    a = ap.parse_args(argv)
    over = parse_sets(a.sets)
    from neuralatlas.atlas import atlas_config
    from neuralatlas.errors import NeuralAtlasError

    try:
        atlas_config(a.preset, a.method, **over)  # refuse unknown fields before training
    except NeuralAtlasError as e:
        ap.error(str(e))
    tag = "_".join([f"{k}-{v}" for k, v in sorted(over.items())] + ["fixed-codes"] * a.fixed_codes) or "none"
    save = PROBES / f"{a.collection}__{a.method}__{a.preset}__{tag}__{a.budget:g}s__seed{a.seed}.atlas.npz"
    with frozen_codes() if a.fixed_codes else contextlib.nullcontext():
        extra = {"probe": "config", **({"fixed_codes": True} if a.fixed_codes else {})}
        rec = run_probe(a.collection, loss=None, budget=a.budget, preset=a.preset, method=a.method, seed=a.seed,
                        threads=a.threads, out=a.out, extra=extra, overrides=over, save=save,
                        after=lambda atlas: dense_gaps(atlas, seed=a.seed))
    print(json.dumps({k: rec.get(k) for k in ("collection", "overrides", "fixed_codes", "steps", "chamfer", "emd",
                                               "chamfer_uniform",
                                               "emd_uniform", "normal_chamfer", "correspondence_l2",
                                               "correspondence_l2_squared", "gap_in_to_rec", "gap_rec_to_in",
                                               "gap_floor")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
