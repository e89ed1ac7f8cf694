"""benchmarks/map_authalic_start.py: the area-balanced disk and the start map built on it."""
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import grid_disk

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.map_authalic_start import BalancedStart, _Chart, balanced_uv, signed_areas  # noqa: E402


def _squeezed_square(n=8):
    """A flat square surface V and a parameterisation UV of it that squeezes the left half into a strip:
    u = x² (the left columns' faces get far less uv area than surface area), the boundary on the square."""
    V, F = grid_disk(n)
    V = V.copy()
    V[:, 2] = 0.0
    UV = np.c_[V[:, 0] ** 2, V[:, 1]]
    bnd = np.flatnonzero((V[:, 0] == 0) | (V[:, 0] == 1) | (V[:, 1] == 0) | (V[:, 1] == 1))
    return V, F, UV, bnd


def _log_err(V, F, X):
    a = 0.5 * np.abs(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[:, 2])
    s = signed_areas(X, F)
    return np.abs(np.log(s / s.sum() / (a / a.sum())))


def test_balanced_uv_moves_the_areas_towards_the_surface_keeps_the_boundary_and_flips_nothing():
    V, F, UV, bnd = _squeezed_square()
    X, info = balanced_uv(V, F, UV, bnd, gamma=1.0)
    assert (signed_areas(X, F) > 0).all()
    np.testing.assert_array_equal(X[bnd], UV[bnd])
    before, after = _log_err(V, F, UV), _log_err(V, F, X)
    assert np.median(after) < 0.3 * np.median(before)
    assert info["median_after"] == pytest.approx(np.median(after), abs=1e-4)


def test_balanced_uv_at_gamma_zero_is_the_given_disk():
    # γ = 0 asks for the disk's own area shares: the log term is zero and its gradient too, the SD term is
    # at its minimum (the identity): nothing moves
    V, F, UV, bnd = _squeezed_square()
    X, _ = balanced_uv(V, F, UV, bnd, gamma=0.0)
    np.testing.assert_allclose(X, UV, atol=1e-9)


class _Surface:
    """The part of a prepared surface that BalancedStart uses: F, UV and locate_uv."""

    def __init__(self, F, UV):
        self.F, self.UV = F, UV
        self._chart = _Chart(UV, F)

    def locate_uv(self, p, snap=True):
        return self._chart.locate(p)


def test_chart_barycentrics_rebuild_the_points_and_the_start_is_the_identity_on_unchanged_disks():
    V, F, UV, bnd = _squeezed_square()
    rng = np.random.default_rng(0)
    p = rng.uniform(0.02, 0.98, size=(200, 2))
    f, b = _Chart(UV, F).locate(p)
    assert (b >= -1e-12).all()
    np.testing.assert_allclose((b[:, :, None] * UV[F[f]]).sum(1), p, atol=1e-12)
    s = _Surface(F, UV)
    start = BalancedStart(s, s, np.eye(2), UV, UV)       # B_S = B_T = identity, R = I
    np.testing.assert_allclose(start(p), p, atol=1e-12)
    # with a balanced target disk, B_T⁻¹ undoes it: sending the balanced points back gives the originals
    X, _ = balanced_uv(V, F, UV, bnd, gamma=1.0)
    back = BalancedStart(s, s, np.eye(2), X, X)          # B_S = B_T: the composition is the identity again
    np.testing.assert_allclose(back(p), p, atol=1e-9)


def test_balanced_start_is_the_composition_of_the_source_map_the_rotation_and_the_inverse_target_map():
    # target: its balanced disk is the square turned by R (applied as y @ R.T), its own uv the square; so
    # H₀ = B_T⁻¹ ∘ R ∘ B_S sends p to B_S(p): swapping the disks or applying R.T would not
    V, F, UV, bnd = _squeezed_square()
    Xs, _ = balanced_uv(V, F, UV, bnd, gamma=1.0)
    t = np.radians(90.0)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    s = _Surface(F, UV)
    start = BalancedStart(s, s, R, Xs, UV @ R.T)
    np.testing.assert_allclose(start(UV), Xs, atol=1e-9)
    p = np.random.default_rng(1).uniform(0.02, 0.98, size=(100, 2))
    f, b = _Chart(UV, F).locate(p)
    np.testing.assert_allclose(start(p), (b[:, :, None] * Xs[F[f]]).sum(1), atol=1e-9)


def test_the_patched_vertex_stage_starts_from_the_balanced_map_and_pays_for_it_out_of_its_budget(monkeypatch):
    import torch

    import neuralatlas.maps.refine as refine
    from benchmarks.map_authalic_start import patch_vertex_stage

    V, F, UV, bnd = _squeezed_square()

    class Fitted:
        def __init__(self):
            self.surface = _Surface(F, UV)
            self.surface.V, self.surface.boundary = V, bnd

    class Base(torch.nn.Module):
        R = torch.eye(2)
        h = None

    calls = []
    monkeypatch.setattr(refine, "refine_vertex_map", lambda base, *a, **kw: calls.append((base, kw)) or "H")
    base, proxy = Base(), object()
    for auto in (False, True):
        log = patch_vertex_stage(1.0, auto, {})
        assert refine.refine_vertex_map(base, Fitted(), Fitted(), None, None, None, budget_s=100.0, elapsed_s=5.0,
                                        alternatives=[("proxy", proxy)], name="mlp") == "H"
        got, kw = calls[-1]
        spent = log["balance_seconds"]
        assert kw["budget_s"] == pytest.approx(100.0 - spent, abs=0.01) and kw["elapsed_s"] == pytest.approx(5.0 + spent, abs=0.01)
        if auto:   # the unchanged base, the balanced start among the candidates
            assert got is base and [n for n, _ in kw["alternatives"]] == ["proxy", "balanced"] and kw["name"] == "mlp"
        else:      # the balanced start alone: B⁻¹ ∘ B on one surface, the identity
            assert got is not base and kw["alternatives"] == () and kw["name"] == "balanced"
            np.testing.assert_allclose(got(torch.as_tensor(UV)).numpy(), UV, atol=1e-6)
        refine.refine_vertex_map = lambda base, *a, **kw: calls.append((base, kw)) or "H"   # unwrap for the next
