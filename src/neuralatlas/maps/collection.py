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

from ..diffgeo import conformal_energy, det_2x2, first_fundamental_form, fold_barrier, inverse_2x2, relative_metric
from ..diffgeo import symmetric_dirichlet
from ..errors import FormatError, NeuralAtlasError
from ..io.keypoints import Keypoints, keypoints_to_uv
from ..io.npzfile import read_npz, write_npz
from .pair import SurfacePair, _interior_keypoints, inconsistent_keypoints, landmark_constraints, map_surfaces
from .parametrize import regular_points
from .planar import PlanarMapConfig, ResidualPlanarMap
from .schedule import StepBudget, StepGuard
from .surface_map import NeuralSurfaceMap
from .surface_to_surface import CompositeMap, PairConfig, _clamped, _mesh_target_jacobians, _sample_source, _seam_points, evaluate_pair, fit_rotation, pair_preset

__all__ = ["CollectionConfig", "collection_preset", "forward_with_jacobian", "DomainInverse", "InducedPairMap", "SurfaceCollection",
           "optimize_collection", "map_collection", "evaluate_collection", "cycle_errors", "render_collection",
           "add_surface_collection_sections", "KIND", "VERSION", "FILE_NAME"]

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


# ----------------------------------------------------------------------------- g and its Jacobian
def forward_with_jacobian(g: CompositeMap, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(g(u) (N, 2), J_g(u) (N, 2, 2)) for g = h ∘ R: ``g.forward_with_jacobian(u)``, kept as a function
    (the MLP carries the tangent vectors as extra rows of its matrix products)."""
    return g.forward_with_jacobian(u)


# ----------------------------------------------------------------------------- inversion
def _disk_grid(n: int, radius: float) -> np.ndarray:
    t = np.linspace(-radius, radius, n)
    X, Y = np.meshgrid(t, t)
    U = np.c_[X.ravel(), Y.ravel()]
    return U[(U ** 2).sum(1) <= radius ** 2]


class DomainInverse:
    """g⁻¹ for a map g: Ω_c → Ω (a :class:`CompositeMap`), in float64.

    ``inverse(p)``: p (N, 2) → (u (N, 2), residual |g(u) − p| (N,)). Start: the nearest
    of g's values on a ``grid`` × ``grid`` table over the disk of radius 1.05; then
    ``chord_iterations`` chord steps u ← u − J_g(u₀)⁻¹ (g(u) − p) with the tabulated Jacobian
    (one forward pass each), then Newton u ← u − J_g(u)⁻¹ (g(u) − p) on the points not yet
    converged (steps capped at 0.25, iterates kept within radius 1.25) until the residual is
    below ``tol`` or ``iterations`` are done.
    """

    def __init__(self, g: torch.nn.Module, *, grid: int = 192, iterations: int = 20, tol: float = 1e-10,
                 chord_iterations: int = 8):
        from scipy.spatial import cKDTree

        self.g = copy.deepcopy(g).double().eval()
        for q in self.g.parameters():
            q.requires_grad_(False)
        self.iterations, self.tol, self.chord_iterations = iterations, tol, chord_iterations
        self.cache: dict = {}  # preimages of the last few inputs (see InducedPairMap)
        self.U = _disk_grid(grid, 1.05)
        with torch.no_grad():
            G, J = forward_with_jacobian(self.g, torch.from_numpy(self.U))
            self.Jinv = torch.nan_to_num(inverse_2x2(J), nan=0.0, posinf=0.0, neginf=0.0)
        self.tree = cKDTree(G.numpy())

    @torch.no_grad()
    def __call__(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        _, idx = self.tree.query(p)
        u = torch.from_numpy(self.U[idx].copy())
        pt = torch.from_numpy(p)
        # chord iterations with the table's Jacobian at the start point (forward passes only; the
        # contraction factor is |J(u₀)⁻¹ (J(u₀) − J(u))|, small at the table's spacing), then Newton
        Jinv = self.Jinv[idx]
        res = torch.full((len(p),), np.inf, dtype=torch.float64)
        active = torch.arange(len(p))
        for it in range(self.chord_iterations + self.iterations + 1):
            r = self.g(u[active]) - pt[active]
            res[active] = r.norm(dim=1)
            keep = res[active] > self.tol
            active, r = active[keep], r[keep]
            if active.numel() == 0 or it == self.chord_iterations + self.iterations:
                break
            if it < self.chord_iterations:
                du = (Jinv[active] @ r.unsqueeze(-1)).squeeze(-1)
            else:
                _, J = forward_with_jacobian(self.g, u[active])
                du = (inverse_2x2(J) @ r.unsqueeze(-1)).squeeze(-1)
            du = torch.nan_to_num(du, nan=0.0, posinf=0.0, neginf=0.0)
            du = du * torch.clamp(0.25 / du.norm(dim=1, keepdim=True).clamp_min(1e-300), max=1.0)
            un = u[active] - du
            rn = un.norm(dim=1, keepdim=True)
            u[active] = torch.where(rn > 1.25, un / rn * 1.25, un)
        return u.numpy(), res.numpy()


class InducedPairMap(torch.nn.Module):
    """H_{i→j} = g_j ∘ g_i⁻¹: Ω_i → Ω_j with ``forward_with_jacobian`` (J = J_{g_j}(u) J_{g_i}(u)⁻¹, u = g_i⁻¹(p)).

    Evaluated without gradients, in float64, returned in the input's dtype; g_i⁻¹ of the
    last few inputs is cached (an evaluation asks for H and its Jacobian at the same points,
    and every target j of one source i at the same samples).
    """

    def __init__(self, inv_i: DomainInverse, g_j: torch.nn.Module):
        super().__init__()
        self.inv_i, self.gj = inv_i, g_j

    def preimage(self, p: torch.Tensor) -> torch.Tensor:
        a = p.detach().cpu().double().numpy()
        key = (a.shape, hash(a.tobytes()))
        cache = self.inv_i.cache
        if key not in cache:
            if len(cache) >= 8:
                cache.pop(next(iter(cache)))
            cache[key] = torch.from_numpy(self.inv_i(a)[0])
        return cache[key]

    @torch.no_grad()
    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.gj(self.preimage(p)).to(p.dtype)

    @torch.no_grad()
    def forward_with_jacobian(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = self.preimage(p)
        y, Jj = forward_with_jacobian(self.gj, u)
        _, Ji = forward_with_jacobian(self.inv_i.g, u)
        return y.to(p.dtype), (Jj @ inverse_2x2(Ji)).to(p.dtype)


# ----------------------------------------------------------------------------- the result
def _clamp_disk(q: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(q, axis=1)
    return np.where((r > 1)[:, None], q / np.maximum(r, 1e-12)[:, None] * (1 - 1e-9), q)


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


# ----------------------------------------------------------------------------- evaluation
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


# ----------------------------------------------------------------------------- pictures
def render_collection(col: SurfaceCollection, path: str | Path, *, squares: int = 12,
                      panel: tuple[int, int] = (420, 460)) -> Path:
    """PNG: every shape side by side wearing one checkerboard drawn on the common domain.

    Face f of shape i gets the checker colour of g_i⁻¹(its uv centroid), so the same
    square covers corresponding regions on all shapes; constraint keypoints are red dots.
    """
    import pyvista as pv

    from ..viz.maps import _checker_rgb, _render_panels, save_titled_png

    k = col.n_shapes
    panels = []
    for i, phi in enumerate(col.maps):
        s = phi.surface
        u = col.to_common(i, s.UV[s.F].mean(axis=1))
        kp = phi.points(col.P[i]) if len(col.P[i]) else None
        panels.append((s.V, s.F, _checker_rgb(u, squares), kp))

    def draw(pl, n):
        V, F, rgb, kp = panels[n]
        mesh = pv.PolyData(V, np.c_[np.full(F.shape[0], 3), F].ravel())
        mesh.cell_data["rgb"] = rgb
        pl.add_mesh(mesh, scalars="rgb", rgb=True, smooth_shading=False)
        if kp is not None:
            diag = float(np.linalg.norm(V.max(0) - V.min(0)))
            pl.add_mesh(pv.PolyData(kp).glyph(geom=pv.Sphere(radius=0.012 * diag), scale=False, orient=False),
                        color=(0.85, 0.1, 0.1))
        pl.view_isometric()

    w, h = panel[0] * k, panel[1]
    img = _render_panels(k, (w, h - 60), draw)
    m = col.meta.get("metrics", {})
    title = f"{k} shapes ({', '.join(col.names())}): one checkerboard on the common domain"
    if m.get("d_iso_median") is not None:
        title += (f"\nmean D_iso median {m['d_iso_median']:.2f}, flipped {100 * m.get('flipped_fraction', 0):.2f}%, "
                  f"cycle error max {m.get('cycle_error_rel_max') or 0:.1e}")
    return save_titled_png(img, title, path, size=(w, h), image_height=0.88)


# ----------------------------------------------------------------------------- report
def _table_rows(m: dict) -> dict:
    rows = {"ours (collection)": m}
    for name, b in (m.get("baselines") or {}).items():
        rows[{"pairwise": "independent pairwise maps", "proxy": "proxy (rotations)"}.get(name, name)] = b
    keys = [("d_iso_median", "D_iso median"), ("d_iso_mean", "D_iso mean"), ("flipped_fraction", "flipped %"),
            ("keypoint_error_rel", "keypoint error"), ("heldout_keypoint_error_rel", "held-out error"),
            ("seam_error_rel", "seam gap"), ("cycle_error_rel_max", "cycle error max"), ("cycle_error_rel_mean", "cycle error mean"),
            ("seconds", "seconds")]
    out = {}
    for name, r in rows.items():
        row = {}
        for key, label in keys:
            v = r.get(key)
            row[label] = None if v is None else (100 * v if key == "flipped_fraction" else v)
        out[name] = row
    return out


def add_surface_collection_sections(rep, col: SurfaceCollection, *, name: Optional[str] = None, **_) -> object:
    """Report section of a :class:`SurfaceCollection`: method, means next to the baselines, per-pair table, picture."""
    import tempfile

    m = col.meta.get("metrics", {})
    cfg = col.meta.get("config", {}).get("pair", {})
    names = col.names()
    rep.add_section(f"Cycle-consistent collection: {name or ', '.join(names)}",
                    f"{col.n_shapes} shapes mapped through one common domain (F_i→j = φ_j ∘ g_j ∘ g_i⁻¹ ∘ φ_i⁻¹), "
                    f"{cfg.get('energy', 'iso')} energy, {cfg.get('name', '?')} preset, {m.get('iterations', '?')} "
                    f"iterations in {m.get('seconds', '?')} s, {m.get('pairs_per_step', '?')} pairs per step. "
                    f"Cycle errors are measured by sending random points around every triangle i → j → l → i.")
    rep.add_table("Means over all ordered pairs", _table_rows(m),
                  note="keypoint errors relative to the target's bounding-box diagonal; flipped in %")
    rows = []
    for key, r in (m.get("pairs") or {}).items():
        i, j = map(int, key.split("->"))
        pw = ((m.get("baselines") or {}).get("pairwise") or {}).get("pairs", {}).get(key, {})
        rows.append({"pair": f"{names[i]} → {names[j]}", "D_iso median": r.get("d_iso_median"),
                     "flipped %": 100 * r.get("flipped_fraction", 0.0), "keypoint error": r.get("keypoint_error_rel"),
                     "held-out error": r.get("heldout_keypoint_error_rel"),
                     "pairwise D_iso median": pw.get("d_iso_median"),
                     "pairwise held-out error": pw.get("heldout_keypoint_error_rel")})
    if rows:
        rep.add_table("Per ordered pair", rows)
    with tempfile.TemporaryDirectory() as d:
        png = render_collection(col, Path(d) / "c.png")
        rep.add_image("One checkerboard carried through the collection", png.read_bytes(),
                      caption="each face coloured by the common-domain checkerboard at g_i⁻¹ of its uv")
    return rep
