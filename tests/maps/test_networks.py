"""Analytic Jacobians of the networks against a slow finite-difference reference."""
import pytest
import torch

from neuralatlas.maps.networks import (MLP, FeatureGridMLP, GridConfig, MLPConfig, ResidualConfig, ResidualMLP,
                                       build_network, network_config)


def fd_jacobian(f, uv, h=1e-6):
    """Slow reference: central differences, one input coordinate at a time."""
    cols = []
    for d in range(2):
        e = torch.zeros_like(uv)
        e[:, d] = h
        cols.append((f(uv + e) - f(uv - e)) / (2 * h))
    return torch.stack(cols, dim=-1)


NETS = {
    "mlp": lambda: MLP(MLPConfig(out_dim=3, hidden=16, layers=3)),
    "residual": lambda: ResidualMLP(ResidualConfig(width=16, blocks=3)),
    "grid": lambda: FeatureGridMLP(GridConfig(resolutions=[4, 8], channels=3, hidden=16, init_scale=0.5)),
    "grid_direct": lambda: FeatureGridMLP(GridConfig(resolutions=[5], channels=2, hidden=8, direct_resolution=7)),
}


@pytest.mark.parametrize("name", list(NETS))
def test_forward_with_jacobian_matches_finite_differences(name):
    torch.manual_seed(0)
    net = NETS[name]().double()
    if getattr(net, "direct", None) is not None:
        with torch.no_grad():
            net.direct.normal_()
            net.linears[-1].weight.normal_()
    uv = torch.rand(64, 2, dtype=torch.float64) * 1.8 - 0.9
    y, J = net.forward_with_jacobian(uv)
    assert torch.allclose(y, net(uv), atol=1e-12)
    assert J.shape == (64, y.shape[1], 2)
    assert torch.allclose(J, fd_jacobian(net, uv), atol=1e-6, rtol=1e-5)
    assert J.abs().max() > 1e-3  # not trivially zero


def test_jacobian_is_differentiable_wrt_parameters():
    torch.manual_seed(0)
    net = NETS["grid"]().double()
    uv = torch.rand(32, 2, dtype=torch.float64) * 2 - 1
    _, J = net.forward_with_jacobian(uv)
    J.square().sum().backward()
    g = [p.grad for p in net.parameters() if p.grad is not None]
    assert g and all(torch.isfinite(t).all() for t in g) and sum(t.abs().sum() for t in g) > 0


def test_build_network_round_trip_and_rejects_typos():
    net = NETS["grid_direct"]()
    again = build_network(network_config(net))
    assert type(again) is FeatureGridMLP and again.cfg == net.cfg
    with pytest.raises(ValueError, match="unknown network kind"):
        build_network({"kind": "mlpp"})
    with pytest.raises(ValueError, match="unknown mlp options"):
        build_network({"kind": "mlp", "hiden": 3})


@pytest.mark.parametrize("in_dim,layers", [(2, 4), (5, 3), (3, 1)])
def test_mlp_jacobian_rows_match_the_per_point_product_and_autograd(in_dim, layers):
    """The stacked-rows Jacobian against a slow reference and autograd, also with extra (non-uv) inputs."""
    torch.manual_seed(0)
    m = MLP(MLPConfig(in_dim=in_dim, out_dim=3, hidden=16, layers=layers, beta=7.0)).double()
    x = torch.randn(40, in_dim, dtype=torch.float64, requires_grad=True)
    y, J = m.forward_with_jacobian(x)
    y_ref, J_ref = m.forward_with_jacobian_reference(x)
    assert torch.allclose(y, m(x)) and torch.allclose(y, y_ref)
    assert torch.allclose(J, J_ref, atol=1e-12)
    auto = torch.autograd.functional.jacobian(lambda z: m(z).sum(0), x).permute(1, 0, 2)[..., :2]
    assert torch.allclose(J, auto, atol=1e-10)
    # second order: gradients of a Jacobian loss w.r.t. the weights agree with the reference's
    ps = list(m.parameters())
    g1 = torch.autograd.grad(J.square().sum(), ps, allow_unused=True, materialize_grads=True)
    g2 = torch.autograd.grad(m.forward_with_jacobian_reference(x)[1].square().sum(), ps, allow_unused=True,
                             materialize_grads=True)
    assert all(torch.allclose(a, b, atol=1e-9) for a, b in zip(g1, g2))
