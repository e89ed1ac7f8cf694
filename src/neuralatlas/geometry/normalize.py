"""Similarity normalisation: centre at the area centroid and scale to total area π.

The disk Ω has area π; scaling the surface to the same area makes an
isometric map between them possible (the paper's convention). The
transform ``x_normalised = scale · (x − center)`` is stored so that every
result can be mapped back to the user's coordinates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .clean import triangle_areas

__all__ = ["Similarity", "area_normalization"]


@dataclass(frozen=True)
class Similarity:
    """x ↦ scale · (x − center). ``center``: (3,), ``scale``: float > 0."""

    center: np.ndarray
    scale: float

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Original → normalised coordinates, (N, 3) → (N, 3)."""
        return (np.asarray(X, dtype=np.float64) - self.center) * self.scale

    def invert(self, X: np.ndarray) -> np.ndarray:
        """Normalised → original coordinates, (N, 3) → (N, 3)."""
        return np.asarray(X, dtype=np.float64) / self.scale + self.center

    def matrix(self) -> np.ndarray:
        """The 4×4 homogeneous matrix of :meth:`apply`."""
        M = np.eye(4) * self.scale
        M[3, 3] = 1.0
        M[:3, 3] = -self.scale * self.center
        return M


def area_normalization(V: np.ndarray, F: np.ndarray, *, target_area: float = math.pi) -> Similarity:
    """The similarity that moves the area-weighted centroid to 0 and makes the total area ``target_area``."""
    A = triangle_areas(V, F)
    total = float(A.sum())
    if not total > 0:
        from ..errors import MeshError

        raise MeshError("the surface has zero area")
    centroids = V[F].mean(axis=1)
    center = (centroids * A[:, None]).sum(axis=0) / total
    return Similarity(center=center, scale=math.sqrt(target_area / total))
