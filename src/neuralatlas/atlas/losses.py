"""Losses of Eq. 5-11, with nearest neighbours found without gradient.

Every Chamfer term first finds, for each point, its nearest neighbour in the
other set under ``torch.no_grad`` (a k-d tree, scipy's ``cKDTree``, or a
chunked ``torch.cdist`` argmin), then differentiates only the matched pairs:
the gradient is the same as through the full distance matrix's ``min`` (the
argmin is piecewise constant) at a fraction of the memory and time.

Conventions: point sets ``X: (N, d)``, ``Y: (M, d)``; Chamfer variants
``"squared"`` (Eq. 6: mean squared distance, both directions summed) and
``"sqrt"`` (the released code: mean distance, both directions summed).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ..errors import NeuralAtlasError

__all__ = ["nearest_neighbours", "chamfer", "chamfer_terms", "cycle_2d", "cycle_6d", "isometric_energy",
           "CHAMFER_VARIANTS"]

CHAMFER_VARIANTS = ("squared", "sqrt")


@torch.no_grad()
def nearest_neighbours(X: Tensor, Y: Tensor, *, method: str = "auto", chunk: int = 2048) -> Tensor:
    """Index into ``Y`` of the nearest point of each row of ``X``: ``(N,)`` int64 (no gradient).

    ``method``: ``"kdtree"`` (scipy cKDTree), ``"cdist"`` (chunked brute force) or
    ``"auto"`` (on the CPU: k-d tree for dimension ≤ 8 and more than 10⁵ pairs, else brute force;
    the tree is 2× faster than brute force at 2000 × 2000 points in 6D).
    """
    if X.shape[1] != Y.shape[1]:
        raise ValueError(f"point dimensions differ: {X.shape[1]} vs {Y.shape[1]}")
    if method == "auto":
        method = ("kdtree" if (X.device.type == "cpu" and X.shape[1] <= 8 and X.shape[0] * Y.shape[0] > 100_000)
                  else "cdist")  # on a GPU the brute force stays on the device
    if method == "kdtree":
        from scipy.spatial import cKDTree

        tree = cKDTree(Y.detach().cpu().double().numpy())
        _, idx = tree.query(X.detach().cpu().double().numpy(), k=1)
        return torch.as_tensor(np.asarray(idx, dtype=np.int64), device=X.device)
    if method != "cdist":
        raise ValueError(f"unknown nearest-neighbour method {method!r}")
    out = [torch.cdist(X[a:a + chunk], Y).argmin(dim=1) for a in range(0, X.shape[0], chunk)]
    return torch.cat(out)


def _dist(d2: Tensor, variant: str) -> Tensor:
    if variant == "squared":
        return d2
    if variant == "sqrt":
        return torch.sqrt(d2 + 1e-12)
    raise NeuralAtlasError(f"unknown Chamfer variant {variant!r}; choose one of {', '.join(CHAMFER_VARIANTS)}")


def chamfer_terms(X: Tensor, Y: Tensor, *, variant: str = "squared", method: str = "auto"
                  ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Both one-sided Chamfer terms and the matches.

    Returns ``(mean_x min_y d(x, y), mean_y min_x d(y, x), idx_xy (N,), idx_yx (M,))``
    with ``d`` the squared or plain Euclidean distance.
    """
    ixy = nearest_neighbours(X, Y, method=method)
    iyx = nearest_neighbours(Y, X, method=method)
    a = _dist(((X - Y[ixy]) ** 2).sum(1), variant).mean()
    b = _dist(((Y - X[iyx]) ** 2).sum(1), variant).mean()
    return a, b, ixy, iyx


def chamfer(X: Tensor, Y: Tensor, *, variant: str = "squared", method: str = "auto") -> Tensor:
    """Eq. 6 (``variant="squared"``) or the released loss (``"sqrt"``): scalar, both directions summed."""
    a, b, _, _ = chamfer_terms(X, Y, variant=variant, method=method)
    return a + b


def cycle_2d(x: Tensor, x_back: Tensor) -> Tensor:
    """First sum of Eq. 9 without its 1/M (λ_cycle = 1/M carries it): ``Σ ‖x − ψ∘φ̃(x)‖²``."""
    return ((x - x_back) ** 2).sum()


def cycle_6d(y6: Tensor, y6_back: Tensor) -> Tensor:
    """Second sum of Eq. 9 (6D: point and α-scaled normal): ``Σ ‖(x, n) − φ̃∘ψ(x, n)‖²``."""
    return ((y6 - y6_back) ** 2).sum()


def isometric_energy(J: Tensor, *, squared: bool = False) -> Tensor:
    """Eq. 10 per point: ``‖JᵀJ − I‖_F`` for ``J: (N, 3, 2)`` → ``(N,)``.

    (Eq. 10 prints ``J Jᵀ``; for a 3×2 Jacobian only the 2×2 ``JᵀJ`` can equal
    the identity, as in the released code.) ``squared=True`` gives the released
    code's squared Frobenius norm.
    """
    G = J.transpose(-1, -2) @ J
    E = G - torch.eye(2, dtype=J.dtype, device=J.device)
    f2 = (E ** 2).sum(dim=(-1, -2))
    return f2 if squared else torch.sqrt(f2 + 1e-12)
