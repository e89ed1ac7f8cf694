"""The vertex stage of maps, the step guard, and every map preset's smoke test."""
import numpy as np
import pytest
import torch

import neuralatlas as na
from meshes import ring_disk, sphere, write_obj
from neuralatlas.geometry.sampling import UVLocator
from neuralatlas.io.keypoints import read_keypoints
from neuralatlas.maps import fit_surface_map, preset
from neuralatlas.maps.pair import map_surfaces
from neuralatlas.maps.planar import PlanarMapConfig, ResidualPlanarMap
from neuralatlas.maps.refine import VertexRefinedMap
from neuralatlas.maps.schedule import StepGuard
from neuralatlas.maps.surface_to_surface import PAIR_PRESETS, CompositeMap, _clamped, pair_preset

CUT = [0, 5, 11]


class _Disk:
    """A triangulated unit disk with the locate_uv of a prepared surface."""

    def __init__(self, rings=16):
        self.UV, self.F = ring_disk(rings)
        self._loc = UVLocator(self.F, self.UV)

    def locate_uv(self, uv, snap=True):
        return self._loc(uv, snap=snap)


def _disk_points(rng, n):
    r, t = np.sqrt(rng.random(n)) * 0.999, rng.random(n) * 2 * np.pi
    return torch.as_tensor(np.c_[r * np.cos(t), r * np.sin(t)], dtype=torch.float32)


def test_vertex_field_reaches_a_displacement_a_plain_mlp_cannot_in_the_same_steps():
    torch.manual_seed(0)

    def d(p):
        return 0.03 * torch.stack([torch.sin(8 * p[:, 0]) * torch.cos(8 * p[:, 1]),
                                   torch.cos(8 * p[:, 0] + 1) * torch.sin(8 * p[:, 1])], 1)

    def fit(H, params):
        opt, rng = torch.optim.Adam(params, lr=3e-3), np.random.default_rng(0)
        for _ in range(80):
            p = _disk_points(rng, 512)
            loss = ((H(p) - p - d(p)) ** 2).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        p = _disk_points(np.random.default_rng(1), 4000)
        with torch.no_grad():
            return float((H(p) - p - d(p)).norm(dim=1).mean())

    mlp = CompositeMap(ResidualPlanarMap(PlanarMapConfig(beta=30.0)), np.eye(2))
    vm = VertexRefinedMap(CompositeMap(ResidualPlanarMap(PlanarMapConfig(beta=30.0)), np.eye(2)), _Disk())
    e_mlp, e_vm = fit(mlp, list(mlp.h.parameters())), fit(vm, [vm.dQ])
    assert e_vm < 2e-3            # mean |d| is ~0.02: linear interpolation on ~800 vertices
    assert e_mlp > 5 * e_vm


def test_vertex_map_jacobian_matches_finite_differences():
    torch.manual_seed(0)
    disk = _Disk(8)
    vm = VertexRefinedMap(CompositeMap(ResidualPlanarMap(PlanarMapConfig(beta=30.0)), np.eye(2)), disk,
                          0.01 * torch.randn(len(disk.UV), 2)).double()
    p = _disk_points(np.random.default_rng(2), 50).double() * 0.9
    _, J = vm.forward_with_jacobian(p)
    h = 1e-6  # the map is linear on each triangle: a small step stays in it for almost every point
    fd = torch.stack([(vm(p + h * e) - vm(p - h * e)) / (2 * h) for e in torch.eye(2, dtype=p.dtype)], dim=2)
    close = (J - fd).abs().amax(dim=(1, 2)) < 1e-3
    assert close.float().mean() > 0.9


def test_step_guard_undoes_an_exploding_step_and_halves_the_step():
    x = torch.tensor([3.0], requires_grad=True)
    opt = torch.optim.SGD([x], lr=1.5)  # on x²: |x| grows ×2 each step at this rate
    guard = StepGuard([x], opt)
    for _ in range(60):
        for g in opt.param_groups:
            g["lr"] = 1.5 * guard.lr_scale
        loss = (x ** 2).sum()
        if not guard.accept(loss, 0):
            continue
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert guard.reductions >= 1 and guard.events[0]["event"] == "undone"
    assert abs(float(x.detach())) < 1e-3


def test_step_guard_refuses_a_non_finite_start():
    x = torch.tensor([1.0], requires_grad=True)
    guard = StepGuard([x], torch.optim.SGD([x], lr=0.1))
    with pytest.raises(na.errors.NeuralAtlasError):
        guard.accept(torch.tensor(float("nan")), 0)


def _limbed(V, direction, length, width):
    """Push the vertices within ``width`` (radians) of ``direction`` out by ``length``: a long thin limb."""
    u = direction / np.linalg.norm(direction)
    ang = np.arccos(np.clip(V @ u / np.linalg.norm(V, axis=1), -1, 1))
    w = np.clip(1 - ang / width, 0, 1) ** 0.5
    return V + length * w[:, None] * u


@pytest.fixture(scope="module")
def limbs(tmp_path_factory):
    d = tmp_path_factory.mktemp("limbs")
    V, F = sphere(3)
    body = V * np.array([1.6, 0.8, 0.8])  # a capsule-like body
    a = _limbed(body, np.array([0.3, 1.0, 0.0]), 1.6, 0.35)
    b = _limbed(body * np.array([1.2, 1.0, 0.9]), np.array([-0.2, 1.0, 0.3]), 2.0, 0.3)
    cut = d / "cut.txt"
    cut.write_text("\n".join(map(str, CUT)))
    kp = read_keypoints(cut)
    maps = [fit_surface_map(na.prepare(write_obj(d / f"{n}.obj", X, F), cut_through=cut), preset("fast", steps=5))
            for n, X in (("a", a), ("b", b))]
    return maps, kp


def test_vertex_stage_leaves_no_flips_on_thin_limbs_where_the_mlp_map_tails(limbs):
    (src, tgt), kp = limbs
    # measured (40 MLP steps, 100 vertex steps): MLP alone p99 23.0, mean 5.19, 0.07 % flipped;
    # with the vertex stage p99 9.0, mean 4.40, nothing flipped
    mlp = map_surfaces(src, tgt, kp, kp, pair_preset("fast-mlp", steps=40, batch_size=1024), seed=0).meta["metrics"]
    new = map_surfaces(src, tgt, kp, kp, pair_preset("fast", steps=40, refine_steps=100, batch_size=1024),
                       seed=0).meta["metrics"]
    assert new["vm_flipped_area"] <= 1e-3 and new["vm_collapsed_area"] <= 1e-3
    assert new["vm_coverage"] >= 0.95
    assert new["vm_sd_p99"] < 0.7 * mlp["vm_sd_p99"]
    assert new["vm_sd_mean"] < mlp["vm_sd_mean"]


def test_a_learning_rate_100x_too_large_recovers_by_itself(limbs):
    (src, tgt), kp = limbs
    cfg = dict(steps=60, batch_size=1024)
    ok = map_surfaces(src, tgt, kp, kp, pair_preset("fast-mlp", **cfg), seed=0)
    hot = map_surfaces(src, tgt, kp, kp, pair_preset("fast-mlp", lr=0.3, **cfg), seed=0)
    assert hot.meta["metrics"]["lr_reductions"] >= 1
    assert any(e["event"] == "undone" for e in hot.meta["events"])
    a, b = ok.meta["metrics"], hot.meta["metrics"]
    assert b["vm_sd_mean"] == pytest.approx(a["vm_sd_mean"], rel=0.15)
    assert b["keypoint_error_rel"] < a["keypoint_error_rel"] + 0.01


@pytest.mark.parametrize("name", sorted(PAIR_PRESETS))
def test_every_map_preset_runs_two_steps_and_round_trips(limbs, name, tmp_path):
    (src, tgt), kp = limbs
    pair = map_surfaces(src, tgt, kp, kp, pair_preset(name, steps=2, batch_size=256), seed=0)
    m = pair.meta["metrics"]
    assert m["iterations"] >= 2 and np.isfinite(m["vm_sd_mean"]) and np.isfinite(m["d_iso_mean"])
    again = na.load(pair.save(tmp_path / "p.npz"))
    uv = src.surface.sample_surface(50, seed=1).uv
    assert np.allclose(again.transfer_uv(uv), pair.transfer_uv(uv), atol=1e-6)


def _seam_gaps(pair, src, tgt) -> np.ndarray:
    """(#Vcut,): distance of each cut-mesh vertex's target image from its first copy's (0 off the seam)."""
    ss = src.surface
    q = _clamped(torch.as_tensor(pair.transfer_uv(ss.UV))).numpy() * (1 - 1e-9)   # onto the disk, as transfer does
    X = tgt.surface.points_of_uv(q)
    first = np.full(int(ss.J.max()) + 1, -1)
    first[ss.J[::-1]] = np.arange(len(ss.J))[::-1]
    return np.linalg.norm(X - X[first[ss.J]], axis=1)


def test_the_repair_of_the_worst_vertices_never_folds_more_nor_raises_the_energy_for_nothing(limbs):
    """Same seed and fixed steps: the runs differ only by the repair after the vertex steps."""
    (src, tgt), kp = limbs
    cfg = dict(steps=20, refine_steps=15, batch_size=1024)
    p_off = map_surfaces(src, tgt, kp, kp, pair_preset("fast", refine_repair_rounds=0, **cfg), seed=0)
    p_on = map_surfaces(src, tgt, kp, kp, pair_preset("fast", refine_repair_rounds=5, **cfg), seed=0)
    off, on = p_off.meta["metrics"], p_on.meta["metrics"]
    assert off["repair"]["sweeps"] == 0 and on["repair"]["sweeps"] >= 1 and on["repair"]["moved"] >= 1
    assert on["repair"]["slid"] >= 1      # vertices of the cut moved too, so the seam check bites
    # the seam stays closed: copies of a cut vertex (slid along ∂Ω_T when on the cut) keep one image
    diag = float(np.linalg.norm(np.ptp(tgt.surface.V, axis=0)))       # the target's normalised units
    assert np.all(_seam_gaps(p_on, src, tgt) <= _seam_gaps(p_off, src, tgt) + 1e-3 * diag)
    # every accepted move folds less of its ring, or as much at a lower energy: the folded area
    # never grows, and the mean grows only when some fold was undone
    assert on["vm_flipped_area"] <= off["vm_flipped_area"] + 1e-9
    assert on["vm_collapsed_area"] <= off["vm_collapsed_area"] + 1e-9
    if on["repair"]["unfolded"] == 0:
        assert on["vm_sd_mean"] <= off["vm_sd_mean"] * (1 + 1e-6)
    else:
        assert on["vm_flipped_area"] < off["vm_flipped_area"]
    assert on["keypoint_error_rel"] == pytest.approx(off["keypoint_error_rel"], abs=1e-6)  # keypoint faces untouched
    again = map_surfaces(src, tgt, kp, kp, pair_preset("fast", refine_repair_rounds=5, **cfg), seed=0).meta["metrics"]
    assert again["vm_sd_mean"] == on["vm_sd_mean"] and again["repair"] == on["repair"]   # fixed steps: reproducible


def test_repair_options_are_checked():
    with pytest.raises(Exception, match="refine_repair_fraction"):
        pair_preset("fast", refine_repair_fraction=1.0)
    with pytest.raises(Exception, match="refine_repair_rounds"):
        pair_preset("fast", refine_repair_rounds=-1)


def test_the_vertex_stage_starts_from_the_start_with_the_lower_objective(limbs):
    """A start that folds everything (h = identity, R a reflection) loses to the proxy, and keeps its
    place when the proxy is the alternative that folds: the choice is the argmin of the objectives."""
    from neuralatlas.maps.refine import refine_vertex_map
    from neuralatlas.maps.surface_to_surface import proxy_map

    (src, tgt), _ = limbs
    net = PlanarMapConfig(beta=30.0)
    proxy = CompositeMap(ResidualPlanarMap(net), np.eye(2))
    mirror = CompositeMap(ResidualPlanarMap(net), np.diag([1.0, -1.0]))
    none = np.zeros((0, 2))
    cfg = pair_preset("fast", refine_repair_rounds=0)
    H, info = refine_vertex_map(mirror, src, tgt, none, none, cfg, budget_s=0.0, steps=0,
                                alternatives=[("proxy", proxy)])
    c = info["start"]["candidates"]
    assert info["start"]["map"] == "proxy"
    assert c["mlp"]["folded"] > 0.9 and c["proxy"]["folded"] < 0.05
    assert c["proxy"]["objective"] < c["mlp"]["objective"]
    uv = torch.as_tensor(src.surface.UV[::7], dtype=torch.float32)
    with torch.no_grad():
        assert torch.allclose(H(uv), proxy(uv), atol=1e-6)     # no steps: H is the start it took
    _, info = refine_vertex_map(proxy, src, tgt, none, none, cfg, budget_s=0.0, steps=0,
                                alternatives=[("mirror", mirror)])
    assert info["start"]["map"] == "mlp"
    _, info = refine_vertex_map(mirror, src, tgt, none, none, cfg, budget_s=0.0, steps=0)
    assert info["start"]["map"] == "mlp" and list(info["start"]["candidates"]) == ["mlp"]
    # proxy_map keeps R and drops h, and leaves its argument as it was
    bent = CompositeMap(ResidualPlanarMap(net), np.array([[0.0, -1.0], [1.0, 0.0]]))
    with torch.no_grad():
        bent.h.mlp.linears[-1].weight.normal_(0, 0.1)
        before = bent(uv).clone()
        assert torch.allclose(proxy_map(bent)(uv), uv @ torch.tensor([[0.0, 1.0], [-1.0, 0.0]]), atol=1e-6)
        assert torch.equal(bent(uv), before)


def test_map_records_the_vertex_stage_start_and_refine_start_is_checked(limbs):
    (src, tgt), kp = limbs
    cfg = dict(steps=10, refine_steps=5, batch_size=512, refine_repair_rounds=0)
    auto = map_surfaces(src, tgt, kp, kp, pair_preset("fast", **cfg), seed=0).meta["metrics"]["vertex_start"]
    assert set(auto["candidates"]) == {"mlp", "proxy"}
    assert auto["map"] == min(auto["candidates"], key=lambda k: auto["candidates"][k]["objective"])
    mlp = map_surfaces(src, tgt, kp, kp, pair_preset("fast", refine_start="mlp", **cfg), seed=0).meta["metrics"]
    assert mlp["vertex_start"]["map"] == "mlp" and list(mlp["vertex_start"]["candidates"]) == ["mlp"]
    with pytest.raises(na.errors.NeuralAtlasError, match="refine_start"):
        pair_preset("fast", refine_start="best")
    prox = map_surfaces(src, tgt, kp, kp, pair_preset("fast", refine_start="proxy", **cfg), seed=0).meta["metrics"]
    assert list(prox["vertex_start"]["candidates"]) == ["proxy"]
