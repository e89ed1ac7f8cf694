"""Distortion of piecewise-linear maps between triangle meshes.

For a triangle mapped affinely from 3D (``V``) to the plane (``UV``), the
Jacobian J is the 2×2 matrix of the map in an orthonormal frame of the
3D triangle. With singular values σ₁ ≥ σ₂:

* symmetric Dirichlet  |J|²_F + |J⁻¹|²_F = σ₁² + σ₂² + σ₁⁻² + σ₂⁻²  (4 at an isometry)
* conformal distortion σ₁/σ₂ + σ₂/σ₁ (2 for a conformal map); see also :func:`conformal_energy`
* flipped: det J ≤ 0
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "triangle_frames",
    "pl_jacobians",
    "pl_surface_jacobians",
    "uv_signed_areas",
    "flipped_triangles",
    "symmetric_dirichlet",
    "conformal_distortion",
    "area_weighted_mean",
]


def triangle_frames(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Each triangle's edges e1 = v1 − v0, e2 = v2 − v0 in an orthonormal frame of its plane.

    Returns (#F, 2, 2): columns are e1 and e2 in the frame (x along e1).
    """
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    l1 = np.linalg.norm(e1, axis=1)
    x = e1 / np.maximum(l1, 1e-300)[:, None]
    n = np.cross(e1, e2)
    y = np.cross(n, e1)
    y = y / np.maximum(np.linalg.norm(y, axis=1), 1e-300)[:, None]
    out = np.zeros((F.shape[0], 2, 2))
    out[:, 0, 0] = l1
    out[:, 0, 1] = np.einsum("ij,ij->i", e2, x)
    out[:, 1, 1] = np.einsum("ij,ij->i", e2, y)
    return out


def pl_jacobians(V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """Jacobian of the affine map of each triangle from 3D to the UV plane, (#F, 2, 2)."""
    A = triangle_frames(V, F)
    B = np.stack([UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]], axis=2)  # (#F, 2, 2) columns
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    Ainv = np.empty_like(A)
    Ainv[:, 0, 0] = A[:, 1, 1]
    Ainv[:, 1, 1] = A[:, 0, 0]
    Ainv[:, 0, 1] = -A[:, 0, 1]
    Ainv[:, 1, 0] = -A[:, 1, 0]
    Ainv /= det[:, None, None]
    return B @ Ainv


def pl_surface_jacobians(V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """Jacobian of the affine map of each UV triangle onto its 3D triangle, (#F, 3, 2).

    ``J_f = [v1 − v0, v2 − v0] [uv1 − uv0, uv2 − uv0]⁻¹``: the exact differential of
    the mesh's own parameterisation uv ↦ x on face f (what a fitted φ approximates).
    """
    E3 = np.stack([V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]], axis=2)      # (#F, 3, 2)
    a, b = UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]
    det = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    inv = np.empty((F.shape[0], 2, 2))
    inv[:, 0, 0], inv[:, 0, 1] = b[:, 1], -b[:, 0]
    inv[:, 1, 0], inv[:, 1, 1] = -a[:, 1], a[:, 0]
    inv /= np.where(det == 0, np.finfo(float).tiny, det)[:, None, None]
    return E3 @ inv


def uv_signed_areas(F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """Signed area of each UV triangle (positive = counter-clockwise), (#F,)."""
    a = UV[F[:, 1]] - UV[F[:, 0]]
    b = UV[F[:, 2]] - UV[F[:, 0]]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def flipped_triangles(F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """Indices of UV triangles with non-positive signed area."""
    return np.where(uv_signed_areas(F, UV) <= 0)[0]


def _singular_values(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.linalg.svd(J, compute_uv=False)
    return s[:, 0], s[:, 1]


def symmetric_dirichlet(V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """Per-triangle symmetric Dirichlet energy |J|²_F + |J⁻¹|²_F, (#F,); inf where degenerate or flipped."""
    J = pl_jacobians(V, F, UV)
    s1, s2 = _singular_values(J)
    with np.errstate(divide="ignore"):
        e = s1**2 + s2**2 + 1.0 / s1**2 + 1.0 / s2**2
    det = np.linalg.det(J)
    return np.where(det > 0, e, np.inf)


def conformal_distortion(V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> np.ndarray:
    """Per-triangle conformal distortion σ₁/σ₂ + σ₂/σ₁ (2 when conformal), (#F,); inf where flipped."""
    J = pl_jacobians(V, F, UV)
    s1, s2 = _singular_values(J)
    with np.errstate(divide="ignore"):
        e = s1 / s2 + s2 / s1
    return np.where(np.linalg.det(J) > 0, e, np.inf)


def area_weighted_mean(values: np.ndarray, areas: np.ndarray) -> float:
    """Σ aᵢ vᵢ / Σ aᵢ."""
    return float(np.sum(values * areas) / np.sum(areas))
