"""Fourier features and SIREN initialisation statistics; network shapes."""
import math

import numpy as np
import pytest
import torch

from neuralatlas.implicit.networks import (ChartClassifier, ChartUVNet, ColorNet, FourierFeatures, SDFNet, Siren,
                                           SirenLayer, model_bytes, parameter_count)


def test_fourier_features_values_and_order():
    ff = FourierFeatures(3, 4)
    p = torch.tensor([[0.1, -0.3, 0.7]])
    g = ff(p)
    assert g.shape == (1, 24) and ff.out_dim == 24
    expect = []
    for k in range(4):
        expect += [math.sin(2 ** k * math.pi * x) for x in (0.1, -0.3, 0.7)]
        expect += [math.cos(2 ** k * math.pi * x) for x in (0.1, -0.3, 0.7)]
    np.testing.assert_allclose(g[0].numpy(), expect, atol=1e-5)


def test_fourier_features_statistics():
    """On p uniform in [-1, 1]³ every feature has mean 0 and variance 1/2 (whole periods), and distinct features
    are uncorrelated."""
    torch.manual_seed(0)
    p = torch.rand(200_000, 3) * 2 - 1
    g = FourierFeatures(3, 10)(p).double()
    assert g.shape[1] == 60
    assert g.mean(0).abs().max() < 0.01
    np.testing.assert_allclose(g.var(0).numpy(), 0.5, atol=0.01)
    C = torch.corrcoef(g.T)
    assert (C - torch.eye(60, dtype=C.dtype)).abs().max() < 0.02


def test_siren_hidden_init_keeps_activation_statistics():
    """Sitzmann's init: W ~ U(±√(6/n)/ω₀) gives Var(ω₀Wx) = 2·E[x²]. Arcsine inputs (E[x²] = 1/2) give a unit
    pre-activation variance; for z ~ N(0, v), E[sin²z] = (1 − e^{−2v})/2, so the variances follow
    v ← 1 − e^{−2v} down the layers (a fixed point near 0.80), for any ω₀: no collapse, no blow-up."""
    torch.manual_seed(0)
    x = torch.sin(torch.rand(20_000, 256) * 2 * math.pi)        # arcsine distributed, E[x²] = 1/2
    for omega0 in (10.0, 30.0):
        h, v = x, 1.0
        with torch.no_grad():
            for depth in range(8):
                layer = SirenLayer(256, 256, omega0=omega0)
                pre = layer.omega0 * layer.linear(h)
                assert abs(float(pre.var()) - v) < 0.06 * v + 0.01, (omega0, depth, float(pre.var()), v)
                h = torch.sin(pre)
                assert abs(float((h ** 2).mean()) - (1 - math.exp(-2 * v)) / 2) < 0.02
                v = 1 - math.exp(-2 * v)
    assert abs(v - 0.797) < 0.01
    w = SirenLayer(64, 64, omega0=30.0).linear.weight.detach()
    assert float(w.abs().max()) <= math.sqrt(6 / 64) / 30 + 1e-7
    first = SirenLayer(3, 64, first=True).linear.weight.detach()
    assert float(first.abs().max()) <= 1 / 3 + 1e-7


def test_networks_shapes_and_sizes():
    p = torch.rand(10, 3) * 2 - 1
    sdf = SDFNet(hidden=32, layers=8)
    assert sdf(p).shape == (10,)
    assert parameter_count(sdf) == 3 * 32 + 32 + 7 * (32 * 32 + 32) + 33
    assert model_bytes(sdf) == 4 * parameter_count(sdf)
    clf = ChartClassifier(13, frequencies=10, hidden=64, layers=8)
    assert clf(p).shape == (10, 13)
    uv = ChartUVNet(13, frequencies=10, hidden=64, layers=8)
    assert uv(p, torch.zeros(10, dtype=torch.long)).shape == (10, 2)
    with pytest.raises(ValueError):
        uv(p)
    assert ChartUVNet(0)(p).shape == (10, 2)
    assert ColorNet()(p).shape == (10, 3)
    assert Siren(5, 2, hidden=16, layers=3)(torch.rand(4, 5)).shape == (4, 2)


def test_sdf_geometric_init_is_near_a_sphere():
    torch.manual_seed(0)
    net = SDFNet()
    p = torch.nn.functional.normalize(torch.randn(2000, 3), dim=-1) * 0.8
    with torch.no_grad():
        f = net(p)
    # starts as a rough sphere of radius ~0.5: positive outside at r = 0.8, negative at the centre
        f0 = net(torch.zeros(1, 3))
    assert float(f.mean()) > 0
    assert float(f0) < 0


def test_sparse_bytes():
    net = SDFNet(hidden=8, layers=2)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
    n = parameter_count(net)
    assert model_bytes(net, sparse=True) == sum((p.numel() + 7) // 8 for p in net.parameters())
    assert model_bytes(net) == 4 * n
