"""jacobian() and normals(): against finite differences, analytic surfaces, and each other."""
from __future__ import annotations

import pytest
import torch
import torch.nn as nn
from hypothesis import given, settings
from hypothesis import strategies as st

from dg_maps import DT, GridMap, catenoid, catenoid_jacobian, catenoid_normal, mlp, warp
from neuralatlas.diffgeo import (
    JACOBIAN_METHODS,
    first_fundamental_form,
    jacobian,
    normals,
    symmetric_dirichlet,
)

SETTINGS = settings(deadline=None, max_examples=25)
AD_METHODS = ("forward", "backward", "auto")


def _points(seed: int, n: int = 17, lo: float = -1.0, hi: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, 2, generator=g, dtype=DT)


@SETTINGS
@given(seed=st.integers(0, 10_000), n_out=st.sampled_from([2, 3]),
       act=st.sampled_from([nn.Softplus, nn.SiLU, nn.Tanh]))
def test_mlp_matches_finite_differences(seed, n_out, act):
    f = mlp(n_out, seed=seed, act=act)
    uv = _points(seed)
    y_fd, J_fd = jacobian(f, uv, method="finite_difference")
    assert J_fd.shape == (17, n_out, 2) and y_fd.shape == (17, n_out)
    results = {m: jacobian(f, uv, method=m) for m in AD_METHODS}
    for m, (y, J) in results.items():
        assert y.shape == (17, n_out) and J.shape == (17, n_out, 2), m
        torch.testing.assert_close(y, f(uv), rtol=0, atol=1e-14)
        torch.testing.assert_close(J, J_fd, rtol=1e-7, atol=1e-8)
    torch.testing.assert_close(results["forward"][1], results["backward"][1], rtol=1e-12, atol=1e-13)


def test_grid_sample_map():
    """grid_sample has no forward-mode AD (torch 2.13): auto falls back; backward matches FD."""
    f = GridMap(3)
    uv = _points(3, n=40, lo=-0.95, hi=0.95)
    _, J_fd = jacobian(f, uv, method="finite_difference", step=1e-7)
    for m in ("backward", "auto"):
        y, J = jacobian(f, uv, method=m)
        torch.testing.assert_close(y, f(uv))
        torch.testing.assert_close(J, J_fd, rtol=1e-6, atol=1e-7)
    try:
        _, J = jacobian(f, uv, method="forward")
    except NotImplementedError as err:
        assert "method='backward'" in str(err)
    else:  # a future torch with a forward-mode grid_sample must still be right
        torch.testing.assert_close(J, J_fd, rtol=1e-6, atol=1e-7)


def test_grid_sample_second_order_through_uv():
    """Backward mode for a grid model stays differentiable through the sample points (double backward)."""
    f = GridMap(2)
    uv = _points(5, n=12, lo=-0.9, hi=0.9).requires_grad_(True)
    _, J = jacobian(f, uv, method="auto")
    g_uv, *g_grid = torch.autograd.grad(J.square().sum(), [uv, *f.grids])
    assert torch.isfinite(g_uv).all() and g_uv.abs().sum() > 0
    assert all(torch.isfinite(g).all() and g.abs().sum() > 0 for g in g_grid)


@pytest.mark.parametrize("method", JACOBIAN_METHODS)
def test_catenoid_analytic_jacobian_and_normal(method):
    uv = _points(11, n=50, lo=-1.5, hi=1.5)
    y, J = jacobian(catenoid, uv, method=method)
    tol = dict(rtol=1e-8, atol=1e-8) if method == "finite_difference" else dict(rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(y, catenoid(uv), rtol=0, atol=0)
    torch.testing.assert_close(J, catenoid_jacobian(uv), **tol)
    n = normals(J)
    torch.testing.assert_close(n, catenoid_normal(uv), **tol)
    torch.testing.assert_close(n.norm(dim=1), torch.ones(50, dtype=DT))


def test_normals_orientation_and_degenerate_points():
    plane = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]], dtype=DT)
    torch.testing.assert_close(normals(plane), torch.tensor([[0.0, 0.0, 1.0]], dtype=DT))
    J = torch.zeros(3, 3, 2, dtype=DT)
    J[1, :, 0] = torch.tensor([1.0, 2.0, 3.0])
    J[1, :, 1] = torch.tensor([2.0, 4.0, 6.0])  # parallel columns
    J[2] = plane[0] * 1e-9
    J.requires_grad_(True)
    n = normals(J)
    assert torch.isfinite(n).all()
    assert (n.norm(dim=1) <= 1 + 1e-12).all()
    (g,) = torch.autograd.grad(n.sum(), J)
    assert torch.isfinite(g).all()
    with pytest.raises(ValueError):
        normals(torch.zeros(4, 2, 2))


@pytest.mark.parametrize("method", ["forward", "backward"])
def test_chain_rule_through_evaluation_point(method):
    """J_ψ(h(p)) J_h(p) = J_{ψ∘h}(p), including the gradients w.r.t. h's parameters."""
    h = mlp(2, seed=1, width=8)
    psi = mlp(3, seed=2, width=8)
    p = _points(2, n=9, lo=-0.5, hi=0.5)

    hp, Jh = jacobian(h, p, method=method)
    _, Jpsi = jacobian(psi, hp, method=method)
    J_chain = Jpsi @ Jh
    _, J_direct = jacobian(lambda x: psi(h(x)), p, method=method)
    torch.testing.assert_close(J_chain, J_direct, rtol=1e-12, atol=1e-13)

    params = list(h.parameters())
    g_chain = torch.autograd.grad(J_chain.square().sum(), params)
    g_direct = torch.autograd.grad(J_direct.square().sum(), params)
    for a, b in zip(g_chain, g_direct):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("method", ["forward", "backward"])
def test_gradients_flow_to_parameters(method):
    torch.manual_seed(0)
    model = mlp(3, seed=4)
    uv = _points(4, n=64)
    _, J = jacobian(model, uv, method=method)
    loss = symmetric_dirichlet(first_fundamental_form(J)).mean()
    loss.backward()
    *grads, last_bias = [p.grad for p in model.parameters()]
    # every weight and hidden bias gets a finite, non-zero gradient ...
    assert all(g is not None and torch.isfinite(g).all() and float(g.abs().sum()) > 0 for g in grads)
    # ... while the output bias cannot influence J (no gradient, or exactly zero)
    assert last_bias is None or float(last_bias.abs().sum()) == 0


def test_forward_and_backward_parameter_gradients_agree():
    model = mlp(3, seed=7)
    uv = _points(7, n=32)
    grads = {}
    for m in ("forward", "backward"):
        _, J = jacobian(model, uv, method=m)
        loss = symmetric_dirichlet(first_fundamental_form(J)).mean()
        grads[m] = torch.autograd.grad(loss, list(model.parameters()), allow_unused=True, materialize_grads=True)
    for a, b in zip(grads["forward"], grads["backward"]):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-13)


def test_grid_model_gradients_flow():
    model = GridMap(3)
    uv = _points(8, n=64, lo=-0.9, hi=0.9)
    _, J = jacobian(model, uv, method="auto")
    symmetric_dirichlet(first_fundamental_form(J)).mean().backward()
    for p in model.grids:
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


@pytest.mark.parametrize("method", JACOBIAN_METHODS)
def test_create_graph_false_detaches(method):
    model = mlp(2, seed=3)
    uv = _points(3, n=5)
    y, J = jacobian(model, uv, method=method, create_graph=False)
    assert not y.requires_grad and not J.requires_grad
    _, J2 = jacobian(model, uv, method=method)
    assert J2.requires_grad
    torch.testing.assert_close(J, J2.detach())


def test_map_independent_of_uv_and_float32():
    const = lambda x: torch.ones(x.shape[0], 3, dtype=x.dtype) * 2.0  # noqa: E731
    for m in ("forward", "backward"):
        _, J = jacobian(const, _points(0, n=4), method=m)
        assert torch.equal(J, torch.zeros(4, 3, 2, dtype=DT))
    uv32 = _points(1, n=6).float()
    _, J_fd = jacobian(warp, uv32, method="finite_difference")
    _, J_fw = jacobian(warp, uv32)
    assert J_fw.dtype == torch.float32
    torch.testing.assert_close(J_fw, J_fd, rtol=1e-3, atol=1e-3)


def test_bad_arguments():
    f = mlp(3)
    with pytest.raises(ValueError, match="unknown method"):
        jacobian(f, _points(0), method="magic")
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        jacobian(f, torch.zeros(5, 3, dtype=DT))
    with pytest.raises(TypeError):
        jacobian(f, _points(0), "forward")  # options are keyword-only
    with pytest.raises(ValueError, match="must return a tensor of shape"):
        jacobian(lambda x: x.sum(dim=1), _points(0), method="backward")


class _Counting(nn.Module):
    def __init__(self, inner: nn.Module):
        super().__init__()
        self.inner, self.calls = inner, 0

    def forward(self, x):
        self.calls += 1
        return self.inner(x)


def test_auto_remembers_its_choice():
    uv = _points(9, n=10, lo=-0.9, hi=0.9)
    grid = _Counting(GridMap(3))
    jacobian(grid, uv, method="auto")
    first = grid.calls  # failed forward attempt + backward pass
    jacobian(grid, uv, method="auto")
    assert first == 2 and grid.calls == 3
    net = _Counting(mlp(3))
    jacobian(net, uv, method="auto")
    jacobian(net, uv, method="auto")
    assert net.calls == 2  # forward mode works: one call each
