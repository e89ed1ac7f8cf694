"""φ's Jacobian normals, Chamfer with matched-pair gradients, EMD, isometric energy."""
import itertools

import numpy as np
import pytest
import torch

from neuralatlas.atlas.evaluate import emd_assignment, point_set_metrics
from neuralatlas.atlas.losses import chamfer, isometric_energy, nearest_neighbours
from neuralatlas.atlas.model import AtlasModel, AtlasSpec
from neuralatlas.diffgeo import jacobian


def _graph_model():
    """φ(u, v) = (u, v, softplus(u + v)) exactly, with a 1-hidden-layer softplus MLP (β = 1)."""
    m = AtlasModel(AtlasSpec(K=4, hidden=5, layers=1, beta=1.0, chart_map=False))
    lin1, lin2 = m.phis[0].linears
    with torch.no_grad():
        lin1.weight.copy_(torch.tensor([[1.0, 0], [-1, 0], [0, 1], [0, -1], [1, 1]]))
        lin1.bias.zero_()
        lin2.weight.copy_(torch.tensor([[1.0, -1, 0, 0, 0], [0, 0, 1, -1, 0], [0, 0, 0, 0, 1]]))
        lin2.bias.zero_()
    return m


def test_normals_from_the_jacobian_match_an_analytic_surface():
    m = _graph_model()
    x = torch.rand(200, 2) * 4 - 2
    xyz, n, J = m.phi(x)
    s = x.sum(1)
    assert torch.allclose(xyz, torch.stack([x[:, 0], x[:, 1], torch.nn.functional.softplus(s)], 1), atol=1e-5)
    fz = torch.sigmoid(s)  # ∂z/∂u = ∂z/∂v
    ref = torch.stack([-fz, -fz, torch.ones_like(fz)], 1)
    ref = ref / ref.norm(dim=1, keepdim=True)
    assert torch.allclose(n, 0.01 * ref, atol=1e-7)  # Eq. 2: unit normal scaled by α = 0.01


def test_phi_jacobian_with_latent_codes_is_the_autograd_one():
    torch.manual_seed(0)
    m = AtlasModel(AtlasSpec(n_shapes=3, K=4, hidden=16, layers=2, latent_dim=5))
    x = torch.rand(30, 2)
    _, _, J = m.phi(x, 2)
    _, Jref = jacobian(lambda uv: m.phi(uv, 2)[0], x, method="backward")
    assert torch.allclose(J, Jref, atol=1e-5)
    assert not torch.allclose(m.phi(x, 0)[0], m.phi(x, 1)[0])  # the codes condition φ


@pytest.mark.parametrize("variant", ["squared", "sqrt"])
def test_chamfer_value_and_gradient_match_the_full_distance_matrix(variant):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(60, 6, generator=g, dtype=torch.float64, requires_grad=True)
    Y = torch.rand(45, 6, generator=g, dtype=torch.float64, requires_grad=True)
    D2 = ((X[:, None] - Y[None]) ** 2).sum(-1)
    D = D2 if variant == "squared" else torch.sqrt(D2 + 1e-12)
    ref = D.min(1).values.mean() + D.min(0).values.mean()
    gref = torch.autograd.grad(ref, (X, Y))
    for method in ("kdtree", "cdist"):
        val = chamfer(X, Y, variant=variant, method=method)
        assert float(val.detach()) == pytest.approx(float(ref.detach()), rel=1e-10)
        gv = torch.autograd.grad(val, (X, Y))
        assert all(torch.allclose(a, b, atol=1e-10) for a, b in zip(gv, gref))


def test_nearest_neighbours_methods_agree():
    X, Y = torch.rand(500, 3), torch.rand(400, 3)
    a = nearest_neighbours(X, Y, method="kdtree")
    b = nearest_neighbours(X, Y, method="cdist", chunk=77)
    d = torch.cdist(X, Y)
    assert torch.allclose(d[torch.arange(500), a], d[torch.arange(500), b])


def test_emd_matches_brute_force_over_permutations():
    rng = np.random.default_rng(3)
    X, Y = rng.random((6, 3)), rng.random((6, 3))
    for sq in (True, False):
        col = emd_assignment(X, Y, squared=sq)
        cost = lambda p: sum((np.linalg.norm(X[i] - Y[p[i]]) ** (2 if sq else 1)) for i in range(6))  # noqa: E731
        best = min(cost(p) for p in itertools.permutations(range(6)))
        assert cost(col) == pytest.approx(best, rel=1e-12)
    N = np.tile([0.0, 0.0, 1.0], (6, 1))
    m = point_set_metrics(X, N, X[::-1].copy(), -N, alpha=0.01)
    assert m["chamfer"] == 0 and m["emd_sqrt"] == 0
    assert m["normal_chamfer"] == pytest.approx(0.02) and m["normal_emd"] == pytest.approx(0.02)  # α‖n − (−n)‖


def test_isometric_energy():
    R = torch.linalg.qr(torch.randn(10, 3, 2)).Q  # orthonormal columns: isometric
    assert isometric_energy(R).max() < 1e-5
    assert isometric_energy(2 * R) == pytest.approx(torch.full((10,), 3 * 2 ** 0.5), rel=1e-5)
    assert isometric_energy(2 * R, squared=True) == pytest.approx(torch.full((10,), 18.0), rel=1e-5)
