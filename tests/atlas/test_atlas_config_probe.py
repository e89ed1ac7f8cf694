"""The config probe's helpers (benchmarks/atlas_config_probe.py): --set parsing and the dense gaps."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.atlas_config_probe import dense_gaps, parse_sets  # noqa: E402


def _sphere(n, rng, keep=None):
    P = rng.normal(size=(4 * n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    if keep is not None:
        P = P[keep(P)]
    return P[:n], P[:n].copy()


class _Shape:
    def sample(self, n, rng):
        return _sphere(n, rng)


class _Atlas:
    """A stand-in with the two methods dense_gaps uses: reconstruction = the sphere, or a part of it."""

    def __init__(self, keep=None):
        self.shapes, self.keep = [_Shape(), _Shape()], keep

    def sample(self, i, n, *, seed=0):
        X, N = _sphere(n, np.random.default_rng(seed), self.keep)
        return np.zeros((n, 2)), np.zeros(n, dtype=np.int64), X, N


def test_parse_sets_reads_json_values_and_refuses_a_missing_equals_sign():
    assert parse_sets(["alpha=0.01", "points=2000", "chamfer=sqrt", 'chamfer="sqrt"', "warm_start=true"]) == {
        "alpha": 0.01, "points": 2000, "chamfer": "sqrt", "warm_start": True}
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        parse_sets(["alpha"])
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        parse_sets(["=1"])


def test_dense_gaps_are_the_floor_for_a_complete_reconstruction_and_see_a_missing_cap():
    full = dense_gaps(_Atlas(), n_rec=20_000, n_in=4_000)
    # the same surface sampled as densely as the floor's second sample: the same mean distance
    assert full["gap_in_to_rec"] == pytest.approx(full["gap_floor"], rel=0.05)
    assert full["gap_rec_to_in"] == pytest.approx(full["gap_floor"], rel=0.05)
    # without the cap z > 0.5 (a quarter of the sphere's area) an input point of the cap at polar
    # angle θ is a chord 2 sin((π/3 − θ)/2) from the nearest reconstructed point (on the circle
    # z = 0.5): its area-weighted mean over the cap is 0.3573 (quadrature), so the cap adds
    # 100 · 0.25 · 0.3573 = 8.93 to the mean, and the rest of the input keeps about the floor
    cut = dense_gaps(_Atlas(keep=lambda P: P[:, 2] <= 0.5), n_rec=20_000, n_in=4_000)
    t = np.linspace(0.0, np.pi / 3, 20_001)
    cap = np.trapezoid(2 * np.sin((np.pi / 3 - t) / 2) * np.sin(t), t) / (1 - np.cos(np.pi / 3))
    assert cap == pytest.approx(0.3573, abs=1e-4)
    assert cut["gap_in_to_rec"] == pytest.approx(25.0 * cap + 0.75 * full["gap_floor"], rel=0.02)
    assert cut["gap_rec_to_in"] == pytest.approx(full["gap_rec_to_in"], rel=0.1)


def test_frozen_codes_keep_the_codes_and_train_the_networks_then_restore_the_class():
    """--fixed-codes (the released code's training): inside the block the codes of a short collection fit
    stay at the values a fit from the same seed starts with, while the networks move; after it, a fit
    steps the codes again."""
    import torch

    from benchmarks.atlas_config_probe import frozen_codes
    from meshes import sphere
    from neuralatlas.atlas import atlas_config, fit_atlas, shape_from_arrays
    from neuralatlas.atlas.model import AtlasModel
    from neuralatlas.atlas.train import _spec

    V, F = sphere(2)
    shapes = [shape_from_arrays(V=V, F=F, name="a"), shape_from_arrays(V=V * [1, 1.3, 0.8], F=F, name="b")]
    cfg = atlas_config("fast", "full", steps=5, points=100, components=100, hidden=16, layers=2, latent_dim=6,
                       pool=800)
    start = fit_atlas(shapes, atlas_config("fast", "full", steps=0, points=100, components=100, hidden=16,
                                           layers=2, latent_dim=6, pool=800), seed=2).model
    with frozen_codes():
        fixed = fit_atlas(shapes, cfg, seed=2).model
    free = fit_atlas(shapes, cfg, seed=2).model
    assert torch.equal(fixed.codes_phi, start.codes_phi) and torch.equal(fixed.codes_psi, start.codes_psi)
    assert not all(torch.allclose(p, q) for p, q in zip(fixed.phis[0].parameters(), start.phis[0].parameters()))
    assert not torch.allclose(free.codes_phi, start.codes_phi)
    assert AtlasModel(_spec(cfg, 2)).codes_phi.requires_grad
