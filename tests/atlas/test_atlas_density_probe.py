"""The density probe's term (benchmarks/atlas_density_probe.py) against its closed form and the domain's density."""
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.atlas_density_probe import density_variance, log_density  # noqa: E402
from neuralatlas.atlas.domain import GaussianMixtureDomain  # noqa: E402


def test_log_density_is_the_domains_density_and_has_gradients():
    dom = GaussianMixtureDomain(16, generator=torch.Generator().manual_seed(0))
    x, _ = dom.sample(300, generator=torch.Generator().manual_seed(1))
    lp = log_density(dom, x.detach())
    assert torch.allclose(lp.exp(), dom.density(x.detach()), rtol=1e-4)
    lp.sum().backward()
    assert dom.means.grad is not None and dom.means.grad.abs().sum() > 0


def test_density_variance_vanishes_exactly_when_the_area_element_follows_p():
    torch.manual_seed(0)
    logp = torch.randn(500, dtype=torch.float64)
    s = (0.5 * logp).exp() * 3.0  # a = s² = 9 P: proportional to P
    J = torch.zeros(500, 3, 2, dtype=torch.float64)
    J[:, 0, 0], J[:, 1, 1] = s, s
    assert density_variance(J, logp) == pytest.approx(0.0, abs=1e-20)
    # an isometry (a = 1) against this P: the variance of log P itself
    J1 = torch.zeros(500, 3, 2, dtype=torch.float64)
    J1[:, 0, 0], J1[:, 2, 1] = 1.0, 1.0
    assert density_variance(J1, logp) == pytest.approx(float(logp.var(unbiased=False)), rel=1e-12)
