"""The learned domain: reparameterised sampling, repulsion (Eq. 11), density."""
import math

import numpy as np
import pytest
import torch

from neuralatlas.atlas.domain import GaussianMixtureDomain, repulsion
from neuralatlas.errors import NeuralAtlasError


def _objective(dom, seed):
    x, _ = dom.sample(64, generator=torch.Generator().manual_seed(seed))
    return (torch.sin(3 * x[:, 0]) * x[:, 1] ** 2 + x[:, 0] * x[:, 1]).sum()


def test_reparameterised_gradient_matches_finite_difference():
    torch.set_default_dtype(torch.float64)
    try:
        dom = GaussianMixtureDomain(5, generator=torch.Generator().manual_seed(0))
        dom.means.data = dom.means.data.double()
        _objective(dom, 7).backward()
        g = dom.means.grad.clone()
        h = 1e-6
        for k in range(5):
            for d in range(2):
                with torch.no_grad():
                    dom.means[k, d] += h
                fp = float(_objective(dom, 7).detach())
                with torch.no_grad():
                    dom.means[k, d] -= 2 * h
                fm = float(_objective(dom, 7).detach())
                with torch.no_grad():
                    dom.means[k, d] += h
                assert abs((fp - fm) / (2 * h) - float(g[k, d])) < 1e-5 * max(1.0, abs(float(g[k, d])))
        assert g.abs().sum() > 0
    finally:
        torch.set_default_dtype(torch.float32)


def test_samples_have_the_mixture_statistics():
    dom = GaussianMixtureDomain(4, generator=torch.Generator().manual_seed(0))
    assert dom.sigma == pytest.approx(0.5)
    x, _ = dom.sample(40_000, generator=torch.Generator().manual_seed(1), per_component=True)
    comp = torch.arange(4).repeat(10_000)
    for k in range(4):
        xs = x[comp == k] - dom.means[k]
        assert xs.mean(0).abs().max() < 0.02
        assert xs.std(0).sub(0.5).abs().max() < 0.02
    # points: no noise; squares: inside the unit square, nothing learnable
    pts = GaussianMixtureDomain(6, kind="points")
    xp, _ = pts.sample(100)
    assert (xp[:, None, :] == pts.means.detach()[None]).all(-1).any(1).all()
    sq = GaussianMixtureDomain(10, kind="squares", patches=10)
    xq, pq = sq.sample(1000)
    assert (xq >= 0).all() and (xq <= 1).all() and set(pq.tolist()) == set(range(10))
    assert not list(sq.parameters())


def test_density_integrates_to_one():
    dom = GaussianMixtureDomain(9, generator=torch.Generator().manual_seed(0))
    t = torch.linspace(-1.5, 2.5, 401)
    U, V = torch.meshgrid(t, t, indexing="xy")
    d = dom.density(torch.stack([U.ravel(), V.ravel()], 1))
    assert float(d.sum() * (t[1] - t[0]) ** 2) == pytest.approx(1.0, abs=2e-3)


def _brute(mu, sigma):
    K = len(mu)
    return sum(math.exp(-np.linalg.norm(mu[i] - mu[j]) / sigma) for i in range(K) for j in range(K)) / K ** 2


def test_repulsion_matches_eq11_and_its_cutoff_version():
    rng = np.random.default_rng(0)
    mu = rng.random((40, 2))
    sigma = 1 / math.sqrt(40)
    t = torch.tensor(mu, dtype=torch.float64)
    assert float(repulsion(t, sigma, cutoff=None)) == pytest.approx(_brute(mu, sigma), rel=1e-8)
    assert float(repulsion(t, sigma, cutoff=12.0)) == pytest.approx(_brute(mu, sigma), rel=1e-4)


def test_repulsion_is_minimal_for_spread_means():
    K = 49
    sigma = 1 / math.sqrt(K)
    g = np.linspace(0, 1, 7)
    spread = np.array([(a, b) for a in g for b in g])
    rng = np.random.default_rng(1)
    clustered = 0.5 + 0.05 * rng.standard_normal((K, 2))
    rand = rng.random((K, 2))
    vals = [float(repulsion(torch.tensor(m), sigma, cutoff=None)) for m in (spread, rand, clustered)]
    assert vals[0] < vals[1] < vals[2]
    # gradient descent on the repulsion spreads clustered means (the minimum has them apart)
    mu = torch.tensor(clustered, requires_grad=True)
    opt = torch.optim.SGD([mu], lr=0.05)
    d0 = torch.pdist(mu.detach()).min()
    for _ in range(50):
        opt.zero_grad()
        repulsion(mu, sigma, cutoff=None).backward()
        opt.step()
    assert torch.pdist(mu.detach()).min() > d0
    assert float(repulsion(mu.detach(), sigma, cutoff=None)) < vals[2]


def test_bad_domain_options():
    with pytest.raises(NeuralAtlasError, match="unknown domain kind"):
        GaussianMixtureDomain(4, kind="gaussian")
    with pytest.raises(NeuralAtlasError, match="multiple"):
        GaussianMixtureDomain(4).sample(6, per_component=True)
