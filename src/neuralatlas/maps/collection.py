"""Cycle-consistent maps across a collection of surfaces (Neural Surface Maps, Sec. 3.5, Fig. 6).

k fitted surface maps φ_i: Ω_i → R³ (Ω_i the unit disk of shape i) and k small
neural maps from one *common* domain Ω_c (also the unit disk) to each shape's
disk,

    g_i = h_i ∘ R_i: Ω_c → Ω_i,   g_i(u) = h_i(R_i u),

with R_i the rotation fitted to the keypoints of shape i against those of the
reference shape 0 (R_0 = I) and h_i a :class:`~neuralatlas.maps.planar.ResidualPlanarMap`
(identity at initialisation). This is the paper's φ_i^h = φ_i ∘ h_i: every
pairwise map is defined through the common domain,

    F_{i→j} ∘ φ_i ∘ g_i ≜ φ_j ∘ g_j,   i.e.  F_{i→j} = φ_j ∘ g_j ∘ g_i⁻¹ ∘ φ_i⁻¹,

so F_{l→i} ∘ F_{j→l} ∘ F_{i→j} = id for every cycle *by construction* (only
the numerical inversion of g used to *transfer* points from a given shape
enters the measured cycle error; training never inverts anything).

Objective (one step; the sums are over a random subset S of ``shapes_per_step``
shapes and all unordered pairs {i, j} ⊂ S, so a step costs |S| evaluations of
φ_i ∘ g_i, shared by the |S|(|S|−1)/2 pairs that use them, whatever k is):

* D: at common-domain samples u (uniform on the disk Ω_c), the Jacobians
  J_i = J_{φ_i}(g_i(u)) J_{g_i}(u) (3 × 2) give the metric of F_{i→j} in an
  orthonormal frame of S_i, G_ij = :func:`~neuralatlas.diffgeo.relative_metric`
  (J_j, J_i) (Eq. 4 with ψ^h = φ_j ∘ g_j and φ^h = φ_i ∘ g_i). Both energies
  are symmetric under inversion (D(F_{j→i}) at φ_j g_j(u) equals D(F_{i→j}) at
  φ_i g_i(u)), so the sum over the two ordered pairs of the integrals over the
  *source surfaces* is

      ∫_{S_i} D(F_{i→j}) + ∫_{S_j} D(F_{j→i}) = ∫_{Ω_c} (a_i(u) + a_j(u)) D(G_ij(u)) du,

  a_i = √det(J_iᵀJ_i) the area factor of φ_i ∘ g_i. With the gauge fixed (below) the
  samples u are uniform on S_0 by area (density ∝ a_0), so they are weighted by
  (a_i + a_j) / (2 a_0), normalised to mean 1 over the batch and clipped at 10 (variance
  control where one shape is far more stretched than shape 0); without it u is uniform on
  the disk and the weights are (a_i + a_j) / 2. No gradient flows through the weights.
  Samples where g_i leaves Ω_i or φ_i is singular are masked, as in the pair.
* C = λ_C Σ_k |g_i(c_k) − P_{i,k}|² (Eq. 7) for every shape: keypoint k of every
  shape lands at the *same* common point c_k. With the gauge fixed c_k = P_{0,k};
  otherwise the c_k of the cut landmarks are fixed on the circle (the cut puts landmark
  k at the same angle on every disk) and those of interior keypoints are optimised too,
  starting at mean_i R_iᵀ P_{i,k}.
* B = λ_B E_{|u|=1} (|g_i(u)| − 1)² (Eq. 5) plus λ_B (|g_i(u)| − 1)²₊ at the samples;
* G = λ_inv E fold_barrier(J_{g_i}) (Eq. 6);
* S = λ_S E |f_i(g_i(p_a)) − f_i(g_i(p_b))|² over random points of shape 0's cut (copies p_a, p_b
  in Ω_0 = Ω_c, f_i shape i's mesh map; with ``fix_reference`` only): every F_{0→i}, and with it
  every F_{i→j}, is continuous across the cuts (see :class:`PairConfig` ``seam_weight``).

With ``jacobians="mesh"`` (the fast preset) J_{φ_i} is the exact per-face Jacobian of shape
i's prepared mesh at g_i(u), so D is the distortion of the maps ``transfer`` delivers.

Gauge. The pairwise maps only depend on g_j ∘ g_i⁻¹, so the common domain is defined up
to a diffeomorphism σ of the disk (g_i → g_i ∘ σ for all i changes no F_{i→j}). Left free,
the optimiser exploits it: contracting every g_i towards the least distorted parts of the
shapes lowers the *sampled* distortion without changing any map (measured on SHREC ants:
after 60 steps 42 % of ant_1 had no pre-image in the common disk). With ``fix_reference``
(the default) h_0 stays the identity, so Ω_c = Ω_0 and the samples are uniform on S_0 by
area; the objective still sums the distortion of all pairs, and no pair is routed through
shape 0 (F_{i→j} = φ_j ∘ g_j ∘ g_i⁻¹ ∘ φ_i⁻¹ for every i, j).

Weights, energy, learning rate and network come from a
:class:`~neuralatlas.maps.surface_to_surface.PairConfig`; the loss of a pair is
averaged over pairs and the per-shape terms over shapes, so for k = 2 the
objective is the pairwise one (Eq. 8) with the two halves of H = g_1 ∘ g_0⁻¹.

Transfer and evaluation use ``H_{i→j} = g_j ∘ g_i⁻¹: Ω_i → Ω_j``
(:class:`InducedPairMap`, a drop-in H for :func:`evaluate_pair` and
:class:`~neuralatlas.maps.pair.SurfacePair`). g_i⁻¹ is computed in float64 by
Newton's method on the analytic Jacobian, started at the nearest neighbour of a
table of g_i over a dense grid of Ω_c (:class:`DomainInverse`).

The result (``kind = "surface_collection"``) is a folder with ``collection.npz``
(the k surface maps with their prepared surfaces, the weights of the h_i, R_i,
constraints, common keypoints, metrics) and ``collection.png``.
"""
from __future__ import annotations

import copy
import itertools
import logging
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from ..diffgeo import conformal_energy, det_2x2, first_fundamental_form, fold_barrier, relative_metric
from ..diffgeo import symmetric_dirichlet
from ..errors import FormatError, NeuralAtlasError
from ..io.keypoints import Keypoints
from ..io.npzfile import read_npz, write_npz
from .collection_metrics import _baselines, cycle_errors, evaluate_collection
from .domain_inverse import DomainInverse, InducedPairMap, forward_with_jacobian
from .pair import SurfacePair, _interior_keypoints, inconsistent_keypoints, landmark_constraints
from .parametrize import regular_points
from .planar import PlanarMapConfig, ResidualPlanarMap
from .schedule import StepBudget, StepGuard
from .surface_map import NeuralSurfaceMap
from .surface_to_surface import CompositeMap, PairConfig, _clamped, _mesh_target_jacobians, _sample_source, _seam_points, fit_rotation, pair_preset

__all__ = ["CollectionConfig", "collection_preset", "forward_with_jacobian", "DomainInverse", "InducedPairMap", "SurfaceCollection",
           "optimize_collection", "map_collection", "evaluate_collection", "cycle_errors", "KIND", "VERSION", "FILE_NAME",
           "PICTURE_NAME"]

logger = logging.getLogger(__name__)

KIND = "surface_collection"
VERSION = 1
FILE_NAME = "collection.npz"
PICTURE_NAME = "collection.png"


# ----------------------------------------------------------------------------- configuration
@dataclass
class CollectionConfig:
    """Options of :func:`optimize_collection`: the pair options plus how a step samples the collection.

    ``pair``: energy, budget, steps, batch size (common-domain samples per step), learning
    rate and the weights λ_C, λ_B, λ_inv; ``shapes_per_step``: shapes drawn per step (all
    their pairs are used); ``fix_reference``: keep h_0 = id, i.e. the common domain is shape
    0's disk (fixes the gauge, see the module docstring); ``inverse_grid``: table resolution of :class:`DomainInverse`;
    ``newton_iterations`` / ``newton_tol``: its Newton iterations and residual tolerance.
    """

    pair: PairConfig = field(default_factory=PairConfig)
    shapes_per_step: int = 4
    fix_reference: bool = True
    inverse_grid: int = 192
    newton_iterations: int = 20
    newton_tol: float = 1e-10

    def __post_init__(self):
        if self.shapes_per_step < 2:
            raise NeuralAtlasError(f"shapes_per_step must be at least 2, got {self.shapes_per_step}")


def collection_preset(name: str, **overrides) -> CollectionConfig:
    """``pair_preset(name)`` wrapped in a :class:`CollectionConfig`; overrides may name fields of either.

    Unknown preset names and option keys raise :class:`~neuralatlas.errors.NeuralAtlasError`.
    """
    own = {f.name for f in fields(CollectionConfig)} - {"pair"}
    mine = {k: v for k, v in overrides.items() if k in own}
    pair = pair_preset(name, **{k: v for k, v in overrides.items() if k not in own})
    return CollectionConfig(pair=pair, **mine)


# ----------------------------------------------------------------------------- the result
class SurfaceCollection:
    """k surfaces in correspondence through a common domain; see :mod:`neuralatlas.maps.collection`.

    ``maps``: the k :class:`NeuralSurfaceMap` φ_i; ``g``: the k :class:`CompositeMap` g_i: Ω_c → Ω_i;
    ``P``: per shape the (K, 2) constraint pre-images in Ω_i (landmarks first);
    ``C``: (K, 2) their common-domain points; ``meta``: names, configuration, metrics, history.
    """

    KIND = KIND

    def __init__(self, maps: Sequence[NeuralSurfaceMap], g: Sequence[CompositeMap], P: Sequence[np.ndarray],
                 C: np.ndarray, meta: dict, *, config: Optional[CollectionConfig] = None):
        self.maps, self.g, self.P, self.C, self.meta = list(maps), list(g), [np.asarray(x) for x in P], C, meta
        cfg = config or CollectionConfig()
        self._inv_opts = dict(grid=cfg.inverse_grid, iterations=cfg.newton_iterations, tol=cfg.newton_tol)
        self._inverses: dict[int, DomainInverse] = {}
        self._gd = [copy.deepcopy(gi).double().eval() for gi in self.g]

    @property
    def n_shapes(self) -> int:
        return len(self.maps)

    def names(self) -> list[str]:
        return list(self.meta.get("names") or [f"shape{i}" for i in range(self.n_shapes)])

    def _check(self, *idx: int) -> None:
        for i in idx:
            if not (isinstance(i, (int, np.integer)) and 0 <= int(i) < self.n_shapes):
                raise NeuralAtlasError(f"shape index {i} out of range: the collection has shapes 0..{self.n_shapes - 1}")

    def inverse(self, i: int) -> DomainInverse:
        """g_i⁻¹ (built on first use)."""
        self._check(i)
        if i not in self._inverses:
            self._inverses[i] = DomainInverse(self.g[i], **self._inv_opts)
        return self._inverses[i]

    # ------------------------------------------------------------ maps between shapes
    def to_common(self, i: int, uv: np.ndarray) -> np.ndarray:
        """g_i⁻¹: points (N, 2) of Ω_i → the common domain (N, 2)."""
        return self.inverse(i)(uv)[0]

    @torch.no_grad()
    def from_common(self, j: int, u: np.ndarray) -> np.ndarray:
        """g_j: common-domain points (N, 2) → Ω_j (N, 2)."""
        self._check(j)
        return self._gd[j](torch.as_tensor(np.asarray(u, dtype=np.float64))).numpy()

    def transfer_uv(self, i: int, j: int, uv: np.ndarray) -> np.ndarray:
        """H_{i→j} = g_j ∘ g_i⁻¹ on points (N, 2) of Ω_i → (N, 2) of Ω_j (not clamped to the disk)."""
        self._check(i, j)
        if i == j:
            return np.asarray(uv, dtype=np.float64).copy()
        return self.from_common(j, self.to_common(i, uv))

    def pair(self, i: int, j: int) -> SurfacePair:
        """F_{i→j} as a :class:`SurfacePair` (transfer, dense correspondence, texture transfer, pictures)."""
        self._check(i, j)
        if i == j:
            raise NeuralAtlasError(f"--from and --to are the same shape ({i})")
        H = InducedPairMap(self.inverse(i), self._gd[j])
        names = self.names()
        meta = {"metrics": (self.meta.get("metrics", {}).get("pairs", {}) or {}).get(f"{i}->{j}", {}),
                "collection": {"from": i, "to": j, "names": [names[i], names[j]]}}
        return SurfacePair(self.maps[i], self.maps[j], H, self.P[i], self.P[j], meta)

    def transfer(self, i: int, j: int, kp: Keypoints) -> list[dict]:
        """Send keypoints of shape i to shape j; the same dicts as :meth:`SurfacePair.transfer`."""
        return self.pair(i, j).transfer(kp)

    # ------------------------------------------------------------ I/O
    def save(self, directory: str | Path) -> Path:
        """Write ``directory/collection.npz`` (atomic); returns its path."""
        d = Path(directory)
        if d.suffix == ".npz":
            raise NeuralAtlasError(f"{d}: the collection output is a folder, not an .npz file")
        arrays, desc = {}, {}
        meta = dict(self.meta)
        meta["shapes"] = []
        for i, (phi, g, P) in enumerate(zip(self.maps, self.g, self.P)):
            a, ds, m = phi.to_arrays()
            for k, v in a.items():
                arrays[f"shape{i}/{k}"], desc[f"shape{i}/{k}"] = v, f"surface map of shape {i}: " + ds[k]
            meta["shapes"].append(m)
            for k, v in g.h.state_dict().items():
                arrays[f"h{i}/{k}"], desc[f"h{i}/{k}"] = v.detach().cpu().numpy(), f"weight of h_{i}"
            arrays[f"R{i}"], desc[f"R{i}"] = g.R.cpu().double().numpy(), f"2x2 rotation applied to h_{i}'s input"
            arrays[f"P{i}"], desc[f"P{i}"] = P, f"K by 2: constraint pre-images in the domain of shape {i}"
        arrays["C"], desc["C"] = np.asarray(self.C, dtype=np.float64), "K by 2: constraints in the common domain"
        meta["n_shapes"] = self.n_shapes
        meta["summary"] = {"shapes": self.n_shapes, **{k: v for k, v in (self.meta.get("metrics") or {}).items()
                                                       if isinstance(v, (int, float)) and not isinstance(v, bool)}}
        return write_npz(d / FILE_NAME, kind=KIND, version=VERSION, arrays=arrays, descriptions=desc, meta=meta)

    @classmethod
    def load(cls, path: str | Path) -> "SurfaceCollection":
        """Read a collection folder (or its ``collection.npz``); :class:`FormatError` for anything else."""
        p = Path(path)
        if p.is_dir():
            p = p / FILE_NAME
        arrays, meta = read_npz(p, kind=KIND, max_version=VERSION)
        try:
            k = int(meta["n_shapes"])
            cfgd = meta["config"]
            pair = PairConfig(**cfgd["pair"])
            cfg = CollectionConfig(pair=pair, **{f: v for f, v in cfgd.items() if f != "pair"})
            maps, gs, Ps = [], [], []
            for i in range(k):
                pre = f"shape{i}/"
                maps.append(NeuralSurfaceMap.from_arrays({a[len(pre):]: v for a, v in arrays.items() if a.startswith(pre)},
                                                         meta["shapes"][i], source=str(p), device="cpu"))
                h = ResidualPlanarMap(PlanarMapConfig(**pair.network))
                pre = f"h{i}/"
                state = {a[len(pre):]: torch.from_numpy(np.array(v)) for a, v in arrays.items() if a.startswith(pre)}
                h.load_state_dict(state)
                if not all(torch.isfinite(t).all() for t in state.values()):
                    raise FormatError(f"{p}: corrupted surface collection (non-finite weights of h_{i})")
                gs.append(CompositeMap(h, arrays[f"R{i}"]))
                Ps.append(arrays[f"P{i}"])
            C = arrays["C"]
        except FormatError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, NeuralAtlasError) as exc:
            raise FormatError(f"{p}: corrupted surface collection ({exc.__class__.__name__})") from None
        if any(P.shape != C.shape for P in Ps):
            raise FormatError(f"{p}: corrupted surface collection (constraint arrays of different shapes)")
        m = {a: v for a, v in meta.items() if a not in ("format", "kind", "version", "arrays", "shapes", "summary")}
        return cls(maps, gs, Ps, C, m, config=cfg)


# ----------------------------------------------------------------------------- optimisation
def _uniform_disk(n: int, rng: np.random.Generator) -> np.ndarray:
    r = np.sqrt(rng.random(n))
    t = 2 * np.pi * rng.random(n)
    return np.c_[r * np.cos(t), r * np.sin(t)]


def _shape_terms(g, phi, u: torch.Tensor, jacobians: str = "fitted"):
    """Everything a step needs from one shape at common samples u (N, 2).

    ``jacobians="mesh"``: J_{φ_i} is that of shape i's mesh map at the face containing g_i(u)
    (the map the collection delivers); ``"fitted"``: the fitted φ_i's.
    """
    q, Jg = forward_with_jacobian(g, u)
    r = q.norm(dim=1)
    inside = r <= 1.0
    qc = torch.where(inside[:, None], q, q / r.clamp_min(1e-12)[:, None])
    if jacobians == "mesh":
        Jphi = _mesh_target_jacobians(phi, qc)
    else:
        _, Jphi = phi.forward_with_jacobian(qc)
    J = Jphi @ Jg
    with torch.no_grad():
        regular = regular_points(Jphi) if jacobians != "mesh" else torch.ones_like(inside)
        area = torch.sqrt(det_2x2(first_fundamental_form(J)).clamp_min(0.0))
        area = area / area[inside & regular].mean().clamp_min(1e-12) if (inside & regular).any() else area
    return {"J": J, "ok": inside & regular, "area": area, "fold": fold_barrier(Jg).mean(),
            "out": ((r - 1.0).clamp_min(0.0) ** 2).mean()}


def optimize_collection(maps: Sequence[NeuralSurfaceMap], P: Sequence[np.ndarray], n_landmarks: int,
                        config: Optional[CollectionConfig] = None, *, seed: int = 0, callback=None
                        ) -> tuple[list[CompositeMap], np.ndarray, dict]:
    """Optimise the k maps g_i: Ω_c → Ω_i (see the module docstring for the objective).

    ``P``: k arrays (K, 2) of constraint pre-images (the first ``n_landmarks`` are cut
    landmarks, fixed on the circle in the common domain). Returns (g, C (K, 2), info).
    ``callback(step, g, loss=float)`` is called after every step.
    """
    cfg = config or CollectionConfig()
    pc = cfg.pair
    k = len(maps)
    if k < 2:
        raise NeuralAtlasError(f"a collection needs at least two shapes, got {k}")
    P = [np.asarray(x, dtype=np.float64) for x in P]
    if len({x.shape for x in P}) != 1:
        raise NeuralAtlasError(f"keypoint counts differ across shapes: {[len(x) for x in P]}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    K = P[0].shape[0]
    R = [np.eye(2)] + [fit_rotation(P[0], P[i]) if K else np.eye(2) for i in range(1, k)]
    g = [CompositeMap(ResidualPlanarMap(PlanarMapConfig(**pc.network)), R[i]) for i in range(k)]
    for m in maps:
        for q in m.parameters():
            q.requires_grad_(False)
    if cfg.fix_reference:  # Ω_c = Ω_0: the common points are shape 0's keypoints
        fixed = torch.as_tensor(P[0], dtype=torch.float32)
        init = np.zeros((0, 2))
    else:
        fixed = torch.as_tensor(P[0][:n_landmarks], dtype=torch.float32)
        init = np.mean([P[i][n_landmarks:] @ R[i] for i in range(k)], axis=0) if K > n_landmarks else np.zeros((0, 2))
    free = torch.nn.Parameter(torch.as_tensor(init, dtype=torch.float32))
    trained = list(range(1, k)) if cfg.fix_reference else list(range(k))
    Pt = [torch.as_tensor(x, dtype=torch.float32) for x in P]
    params = [q for gi in (g[1:] if cfg.fix_reference else g) for q in gi.h.parameters()] + [free]
    opt = torch.optim.Adam(params, lr=pc.lr)
    s = min(k, cfg.shapes_per_step)
    energy = (lambda M: symmetric_dirichlet(M, eps=pc.eps)) if pc.energy == "iso" else conformal_energy
    t0 = time.perf_counter()
    budget = StepBudget(steps=pc.steps, budget_s=pc.budget_s, final_ratio=pc.lr_final_ratio)
    # continuity across shape 0's cut (Ω_c = Ω_0): both copies of a cut point of S_0 land on one
    # point of every S_i, so every F_{0→i}, and with it every F_{i→j}, is continuous across the cuts
    seam = pc.seam_weight > 0 and cfg.fix_reference and maps[0].surface.seam_twins.shape[0] > 0
    step, history = 0, []
    guard = StepGuard(params, opt)
    while not budget.done(step):
        for grp in opt.param_groups:
            grp["lr"] = pc.lr * budget.scale(step) * guard.lr_scale
        S = sorted(rng.choice(k, size=s, replace=False).tolist())
        if cfg.fix_reference:  # samples uniform on S_0 by area (as the pair samples its source)
            u = torch.as_tensor(_sample_source(maps[0], pc.batch_size, rng), dtype=torch.float32)
        else:
            u = torch.as_tensor(_uniform_disk(pc.batch_size, rng), dtype=torch.float32)
        t = 2 * np.pi * rng.random(pc.boundary_samples)
        ub = torch.as_tensor(np.c_[np.cos(t), np.sin(t)], dtype=torch.float32)
        terms = {i: _shape_terms(g[i], maps[i], u, pc.jacobians) for i in S}
        # u's density is a_ref (area factor of the reference: 1 on Ω_c, a_0 with fix_reference)
        ref = terms[0]["area"] if 0 in terms else (_shape_terms(g[0], maps[0], u, pc.jacobians)["area"] if cfg.fix_reference
                                                   else None)
        Ds = []
        for i, j in itertools.combinations(S, 2):
            a, b = terms[i], terms[j]
            D = energy(relative_metric(b["J"], a["J"]))
            ok = a["ok"] & b["ok"]
            w = 0.5 * (a["area"] + b["area"])
            if ref is not None:
                w = w / ref.clamp_min(1e-12)
            w = (w / w[ok].mean().clamp_min(1e-12)).clamp(max=10.0) if ok.any() else w
            Ds.append(torch.where(ok, w * D.clamp(max=1e6), torch.zeros_like(D)).mean())
        D = torch.stack(Ds).mean()
        St = [i for i in S if i in trained]
        G = torch.stack([terms[i]["fold"] for i in St]).mean()
        out = torch.stack([terms[i]["out"] for i in St]).mean()
        B = torch.stack([((g[i](ub).norm(dim=1) - 1.0) ** 2).mean() for i in St]).mean()
        Cfull = torch.cat([fixed, free])
        C = (torch.stack([((g[i](Cfull) - Pt[i]) ** 2).sum() for i in trained]).mean() if K
             else torch.zeros(()))
        loss = D + pc.fold_weight * G + pc.boundary_weight * (B + out) + pc.keypoint_weight * C
        if seam:
            ua, ub = (torch.as_tensor(x, dtype=torch.float32) for x in _seam_points(maps[0].surface, pc.seam_samples, rng))
            Sg = torch.stack([((maps[i].surface.points_of_uv(_clamped(g[i](ua)))
                                - maps[i].surface.points_of_uv(_clamped(g[i](ub)))) ** 2).sum(1).mean() for i in St]).mean()
            loss = loss + pc.seam_weight * Sg
        if not guard.accept(loss, step):  # a non-finite or exploding loss: undone, step size halved
            if guard.stopped:
                break
            step += 1
            continue
        opt.zero_grad(set_to_none=True)
        loss.backward()
        guard.after_backward(step)
        opt.step()
        step += 1
        if step % 25 == 0 or step == 1:
            history.append({"step": step, "seconds": round(time.perf_counter() - t0, 3), "loss": float(loss.detach()),
                            "distortion": float(D.detach()), "keypoints": float(C.detach()),
                            "boundary": float(B.detach()), **({"seam": float(Sg.detach())} if seam else {})})
        if callback is not None:
            callback(step, g, loss=float(loss.detach()))
    C_np = torch.cat([fixed, free]).detach().double().numpy()
    return g, C_np, {"iterations": step, "seconds": round(time.perf_counter() - t0, 3), "history": history,
                     "rotations": [r.tolist() for r in R], "shapes_per_step": s,
                     "pairs_per_step": s * (s - 1) // 2, "stop_reason": budget.stop_reason,
                     "events": guard.events, "lr_reductions": guard.reductions}


# ----------------------------------------------------------------------------- the pipeline
def _constraints(maps: Sequence[NeuralSurfaceMap], keypoints: Optional[Sequence[Keypoints]]
                 ) -> tuple[list[np.ndarray], int, list[str]]:
    """Per shape the constraint pre-images (landmarks first), the landmark count, and cut warnings."""
    k = len(maps)
    lms = [landmark_constraints(m.surface) for m in maps]
    nl = {L.shape[0] for L, _ in lms}  # rows on the boundary: the cut keypoints k₁…k_n, k_{n−1}…k₂
    if len(nl) != 1:
        raise NeuralAtlasError(f"the shapes were cut through different numbers of keypoints "
                               f"({', '.join(str(len(c)) for _, c in lms)})")
    Ps = [[L] for L, _ in lms]
    if keypoints is not None:
        if len(keypoints) != k:
            raise NeuralAtlasError(f"{len(keypoints)} keypoint files for {k} shapes: give one per shape, in order")
        counts = [len(kp) for kp in keypoints]
        if len(set(counts)) != 1:
            raise NeuralAtlasError(f"keypoint counts differ across shapes: {', '.join(map(str, counts))} "
                                   "(every shape needs the same keypoints in the same order)")
        inter = [_interior_keypoints(kp, m.surface, cut) for kp, m, (_, cut) in zip(keypoints, maps, lms)]
        keep = np.logical_and.reduce([kk for _, kk in inter])
        for i, (uv, _) in enumerate(inter):
            Ps[i].append(uv[keep])
    P = [np.concatenate(x) for x in Ps]
    n_l = nl.pop()
    warnings = []
    for i, j in itertools.combinations(range(k), 2):
        for w in inconsistent_keypoints(P[i][n_l:], P[j][n_l:]):
            warnings.append(f"shapes {i} and {j}: {w}")
    return P, n_l, warnings


def map_collection(maps: Sequence[NeuralSurfaceMap], keypoints: Optional[Sequence[Keypoints]] = None,
                   config: Optional[CollectionConfig] = None, *, seed: int = 0,
                   heldout: Optional[Sequence[Keypoints]] = None, baseline: str = "proxy",
                   baseline_budget_s: Optional[float] = None, names: Optional[Sequence[str]] = None,
                   samples: int = 50_000, cycle_points: int = 2000, callback=None) -> SurfaceCollection:
    """Optimise a cycle-consistent collection of maps between k ≥ 2 fitted surfaces and measure it.

    ``keypoints``: one :class:`Keypoints` per shape (same count and order); cut landmarks
    and all other keypoints are constraints. ``heldout``: keypoints only measured.
    ``baseline``: ``"pairwise"`` (k(k−1) independent :func:`map_surfaces` maps of
    ``baseline_budget_s`` seconds each, default: the collection's budget split evenly),
    ``"proxy"`` (rotations only, no optimisation) or ``"none"``. ``meta["metrics"]`` holds
    per-pair figures, their means, the cycle error, seconds and the baselines.
    """
    if baseline not in ("pairwise", "proxy", "none"):
        raise NeuralAtlasError(f"unknown baseline {baseline!r}; choose pairwise, proxy or none")
    cfg = config or CollectionConfig()
    k = len(maps)
    if k < 2:
        raise NeuralAtlasError(f"a collection needs at least two shapes, got {k}")
    if heldout is not None:
        if len(heldout) != k or len({len(h) for h in heldout}) != 1:
            raise NeuralAtlasError(f"held-out keypoint counts differ across shapes: {[len(h) for h in heldout]}")
    P, n_l, warnings = _constraints(maps, keypoints)
    for w in warnings:
        logger.warning(w)
    g, C, info = optimize_collection(maps, P, n_l, cfg, seed=seed, callback=callback)
    names = list(names) if names is not None else [
        Path((m.surface.meta.get("provenance") or {}).get("input", f"shape{i}")).stem for i, m in enumerate(maps)]
    meta = {"names": names, "config": asdict(cfg), "seed": seed, "warnings": warnings, "history": info["history"],
            "events": info.get("events", []),
            "rotations": info["rotations"],
            "keypoints": {"constraints": int(P[0].shape[0]), "landmarks": int(n_l)}}
    col = SurfaceCollection(maps, g, P, C, meta, config=cfg)
    t0 = time.perf_counter()
    metrics = evaluate_collection(col, keypoints, heldout=heldout, samples=samples, cycle_points=cycle_points)
    metrics.update({"seconds": info["seconds"], "iterations": info["iterations"], "lr_reductions": info["lr_reductions"],
                    "shapes_per_step": info["shapes_per_step"], "pairs_per_step": info["pairs_per_step"],
                    "seconds_per_step": round(info["seconds"] / max(info["iterations"], 1), 5),
                    "eval_seconds": round(time.perf_counter() - t0, 3)})
    if baseline != "none":
        if baseline_budget_s is None:
            baseline_budget_s = cfg.pair.budget_s / (k * (k - 1))
        metrics["baselines"] = _baselines(maps, keypoints, P, cfg, baseline=baseline, budget_s=baseline_budget_s,
                                          seed=seed, heldout=heldout, samples=samples, cycle_points=cycle_points)
    col.meta["metrics"] = metrics
    return col
