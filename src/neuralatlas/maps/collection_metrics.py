"""Figures of a collection: every ordered pair's map, the cycle error, and the baselines beside them.

:func:`evaluate_collection` measures every F_{i→j} of a :class:`~neuralatlas.maps.collection.SurfaceCollection`
with :func:`~neuralatlas.maps.surface_to_surface.evaluate_pair` (H = g_j ∘ g_i⁻¹) and the cycle error of
every triangle i → j → l → i (:func:`cycle_errors`); ``_baselines`` measures the independent pairwise
maps and the proxy (rotations only) on the same pairs and cycles.
"""
from __future__ import annotations

import itertools
from dataclasses import asdict
from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np
import torch

from ..io.keypoints import Keypoints, keypoints_to_uv
from .domain_inverse import InducedPairMap, _clamp_disk
from .pair import map_surfaces
from .planar import PlanarMapConfig, ResidualPlanarMap
from .surface_map import NeuralSurfaceMap
from .surface_to_surface import CompositeMap, PairConfig, evaluate_pair, fit_rotation

if TYPE_CHECKING:                                 # pragma: no cover
    from .collection import CollectionConfig, SurfaceCollection

__all__ = ["evaluate_collection", "cycle_errors", "triangles"]


def _diag_of(phi) -> float:
    V = phi.surface.V
    return float(np.linalg.norm(V.max(0) - V.min(0)))


def triangles(k: int) -> list[tuple[int, int, int]]:
    """The cycles i → j → l → i measured: every triple i < j < l."""
    return list(itertools.combinations(range(k), 3))


def cycle_errors(maps: Sequence[NeuralSurfaceMap], transfer, cycles: Sequence[tuple[int, ...]], *,
                 points: int = 2000, seed: int = 11, clamp: bool = True) -> dict:
    """|φ_i(p′) − φ_i(p)| / diagonal_i for p′ = the point p sent around each cycle (i, j, …, i).

    ``transfer(a, b, uv)``: Ω_a points (N, 2) → Ω_b (N, 2). Points p are uniform on S_i by
    area; with ``clamp`` images are clamped into the disk after each map (as
    :meth:`SurfacePair.transfer` does, so a point sent into the sliver outside the disk comes
    back moved). Returns max, 99th percentile, mean and median over all points of all cycles
    and the per-cycle maxima.
    """
    errs, per = [], {}
    for c in cycles:
        i = c[0]
        p = maps[i].surface.sample_surface(points, seed=seed + i).uv
        q = p
        for a, b in zip(c, list(c[1:]) + [i]):
            q = transfer(a, b, q)
            q = _clamp_disk(q) if clamp else q
        e = np.linalg.norm(maps[i].points(q) - maps[i].points(p), axis=1) / _diag_of(maps[i])
        errs.append(e)
        per["->".join(map(str, list(c) + [i]))] = float(e.max())
    if not errs:
        return {"cycle_error_rel_max": None, "cycle_error_rel_p99": None, "cycle_error_rel_mean": None,
                "cycle_error_rel_median": None, "cycles": {}}
    e = np.concatenate(errs)
    return {"cycle_error_rel_max": float(e.max()), "cycle_error_rel_p99": float(np.quantile(e, 0.99)),
            "cycle_error_rel_mean": float(e.mean()),
            "cycle_error_rel_median": float(np.median(e)), "cycles": per}


def _keypoint_data(maps, keypoints, heldout):
    """Per shape: all keypoints' uv (K, 2), their xyz on φ's surface, and the held-out pair, or None."""
    kp_uv = [keypoints_to_uv(kp, m.surface) for kp, m in zip(keypoints, maps)] if keypoints else None
    kp_xyz = [m.surface.evaluate_uv(uv).points for m, uv in zip(maps, kp_uv)] if kp_uv else None
    ho = None
    if heldout is not None:
        ho_uv = [keypoints_to_uv(kp, m.surface) for kp, m in zip(heldout, maps)]
        ho = (ho_uv, [m.surface.evaluate_uv(uv).points for m, uv in zip(maps, ho_uv)])
    return kp_uv, kp_xyz, ho


_MEANS = ("d_iso_median", "d_iso_mean", "d_conf_median", "flipped_fraction", "keypoint_error_rel",
          "heldout_keypoint_error_rel", "coverage", "outside_fraction", "seam_error_rel")


def _pair_figures(pairs: dict) -> dict:
    out = {}
    for key in _MEANS:
        vals = [r[key] for r in pairs.values() if r.get(key) is not None]
        if vals:
            out[key] = float(np.mean(vals))
    return out


def evaluate_collection(col: SurfaceCollection, keypoints: Optional[Sequence[Keypoints]] = None, *,
                        heldout: Optional[Sequence[Keypoints]] = None, samples: int = 50_000,
                        cycle_points: int = 2000) -> dict:
    """Figures of every ordered pair F_{i→j} (:func:`evaluate_pair` with H = g_j ∘ g_i⁻¹), their means, cycle error.

    Returns ``{"pairs": {"i->j": figures}, <means>, cycle_error_rel_max/mean/median, "cycles",
    inverse_residual_max}``.
    """
    k = col.n_shapes
    kp_uv, kp_xyz, ho = _keypoint_data(col.maps, keypoints, heldout)
    pairs = {}
    for i, j in itertools.permutations(range(k), 2):
        H = InducedPairMap(col.inverse(i), col._gd[j])
        pairs[f"{i}->{j}"] = evaluate_pair(H, col.maps[i], col.maps[j], None if kp_uv is None else kp_uv[i],
                                           None if kp_xyz is None else kp_xyz[j], samples=samples,
                                           heldout=None if ho is None else (ho[0][i], ho[1][j]))
    res = max(float(col.inverse(i)(col.maps[i].surface.sample_surface(2000, seed=5).uv)[1].max()) for i in range(k))
    free = cycle_errors(col.maps, col.transfer_uv, triangles(k), points=cycle_points, clamp=False)
    return {"pairs": pairs, **_pair_figures(pairs),
            **cycle_errors(col.maps, col.transfer_uv, triangles(k), points=cycle_points),
            "cycle_error_rel_max_unclamped": free["cycle_error_rel_max"], "inverse_residual_max": res}


def _pairwise_transfer(Hs: dict):
    @torch.no_grad()
    def transfer(a, b, uv):
        return Hs[(a, b)](torch.as_tensor(uv, dtype=torch.float32)).double().numpy()
    return transfer


def _baselines(maps, keypoints, P, cfg: CollectionConfig, *, baseline: str, budget_s: Optional[float], seed: int,
               heldout, samples: int, cycle_points: int) -> dict:
    """The pairwise maps composed around the same cycles (``baseline="pairwise"``) and the proxy maps H = R_ij."""
    k = len(maps)
    kp_uv, kp_xyz, ho = _keypoint_data(maps, keypoints, heldout)
    out = {}
    proxyH, proxy_pairs = {}, {}
    for i, j in itertools.permutations(range(k), 2):
        R = fit_rotation(P[i], P[j]) if len(P[i]) else np.eye(2)
        proxyH[(i, j)] = CompositeMap(ResidualPlanarMap(PlanarMapConfig(**cfg.pair.network)), R)
    if baseline == "pairwise":
        pc = cfg.pair if budget_s is None else PairConfig(**{**asdict(cfg.pair), "budget_s": budget_s})
        Hs, pairs, secs = {}, {}, 0.0
        for i, j in itertools.permutations(range(k), 2):
            sp = map_surfaces(maps[i], maps[j], keypoints[i] if keypoints else None,
                              keypoints[j] if keypoints else None, pc, seed=seed,
                              heldout=None if heldout is None else (heldout[i], heldout[j]))
            Hs[(i, j)] = sp.H
            m = dict(sp.meta["metrics"])
            proxy_pairs[f"{i}->{j}"] = m.pop("proxy")
            pairs[f"{i}->{j}"] = m
            secs += m["seconds"]
        out["pairwise"] = {"pairs": pairs, **_pair_figures(pairs), "seconds": round(secs, 3),
                           "budget_s_per_pair": pc.budget_s,
                           **cycle_errors(maps, _pairwise_transfer(Hs), triangles(k), points=cycle_points),
                           "cycle_error_rel_max_unclamped": cycle_errors(
                               maps, _pairwise_transfer(Hs), triangles(k), points=cycle_points,
                               clamp=False)["cycle_error_rel_max"]}
    if not proxy_pairs:
        for i, j in itertools.permutations(range(k), 2):
            proxy_pairs[f"{i}->{j}"] = evaluate_pair(proxyH[(i, j)], maps[i], maps[j],
                                                     None if kp_uv is None else kp_uv[i],
                                                     None if kp_xyz is None else kp_xyz[j], samples=samples,
                                                     heldout=None if ho is None else (ho[0][i], ho[1][j]))
    out["proxy"] = {"pairs": proxy_pairs, **_pair_figures(proxy_pairs),
                    **cycle_errors(maps, _pairwise_transfer(proxyH), triangles(k), points=cycle_points)}
    return out
