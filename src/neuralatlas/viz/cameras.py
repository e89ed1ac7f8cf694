"""Cameras of the PNG previews: which way is up, the front view and the view of the seam's side.

:func:`preview_cameras` frames a mesh for :mod:`neuralatlas.viz.preview` (both 3D panels) and
:mod:`neuralatlas.viz.scene` (the report's first view). Pure numpy: no renderer is needed.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

__all__ = ["preview_cameras", "VIEW_ANGLE"]

#: Vertical field of view of both 3D views, in degrees (VTK's default).
VIEW_ANGLE = 30.0
#: Elevation of the front view above the horizon, in degrees.
_FRONT_ELEVATION = 22.0
#: Azimuths (degrees from the front axis towards the right axis) tried for the
#: front view; the one showing the largest projected area wins.
_FRONT_AZIMUTHS = (30.0, 45.0, 60.0)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted (unnormalised, twice the area) normals, flipped to point outwards.

    "Outwards" is decided by the sign of the enclosed volume, which is exact
    for a closed or cut-open surface and sensible for open ones.
    """
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    volume = float(np.einsum("ij,ij->", V[F[:, 0]] - V.mean(axis=0), fn))
    return -fn if volume < 0 else fn


def _up_axis(V: np.ndarray, F: np.ndarray, fn: np.ndarray) -> int:
    """Index of the world axis pointing up: +Y unless the mesh is clearly Z-up.

    Most OBJ models are Y-up.  A model is taken to be Z-up (scans, busts,
    CAD) only when it is clearly tallest along Z *and* stands on a flat base
    facing -Z that is larger than any base facing -Y.
    """
    ext = np.ptp(V, axis=0)
    if not (ext[2] > 1.25 * ext[1] and ext[2] >= ext[0]):
        return 1
    area = np.linalg.norm(fn, axis=1)
    total = float(area.sum()) or 1.0
    centres = V[F].mean(axis=1)
    lo, tol = V.min(axis=0), 0.03 * float(ext.max())

    def base(axis: int) -> float:
        near = centres[:, axis] - lo[axis] < tol
        down = -fn[:, axis] > 0.9 * area
        return float(area[near & down].sum()) / total

    z_base, y_base = base(2), base(1)
    return 2 if z_base > 0.02 and z_base > 2.0 * y_base else 1


def _head_end_signs(V: np.ndarray, up: np.ndarray, front: np.ndarray, right: np.ndarray) -> Tuple[float, float]:
    """Signs ``(s_front, s_right)`` choosing the quadrant the front view is seen from.

    The default is the ``+front``/``+right`` quadrant.  For a shape that is
    long horizontally (an animal rather than a figure or a bust) the view is
    turned towards the end whose top is clearly higher, which is its head far
    more often than not.
    """
    signs = [1.0, 1.0]
    h = V @ up
    height = float(np.ptp(h)) or 1.0
    coords = [V @ front, V @ right]
    ext = [float(np.ptp(c)) for c in coords]
    k = int(np.argmax(ext))
    if ext[k] < 0.9 * height or ext[k] < 1.25 * ext[1 - k]:
        return signs[0], signs[1]
    c = coords[k]
    lo, hi = float(c.min()), float(c.max())
    top_lo = float(h[c <= lo + 0.2 * ext[k]].max())
    top_hi = float(h[c >= hi - 0.2 * ext[k]].max())
    if abs(top_hi - top_lo) > 0.1 * height:
        signs[k] = 1.0 if top_hi > top_lo else -1.0
    return signs[0], signs[1]


def _front_direction(V: np.ndarray, fn: np.ndarray, up: np.ndarray, front: np.ndarray) -> np.ndarray:
    """Unit vector from the centre towards the eye of the 3/4 front view.

    A raised 3/4 view from the ``front``/``right`` quadrant (turned towards
    the head of long shapes), at the azimuth that shows the most surface.  A
    flat shape is looked at nearly face-on instead.
    """
    ext = np.ptp(V, axis=0)
    flat = int(np.argmin(ext)) if ext.min() < 0.05 * ext.max() else None
    elevation, azimuths = _FRONT_ELEVATION, _FRONT_AZIMUTHS
    if flat is not None and abs(float(up[flat])) > 0.5:  # lying flat: look down on it
        elevation, azimuths = 65.0, (30.0,)
    elif flat is not None:  # standing flat: look at its face, slightly from above
        front = np.eye(3)[flat]
        elevation, azimuths = 15.0, (15.0,)
    right = np.cross(up, front)
    if flat is None:
        s_front, s_right = _head_end_signs(V, up, front, right)
        front, right = s_front * front, s_right * right
    el = np.radians(elevation)
    best, best_area = None, -1.0
    for az in np.radians(azimuths):
        d = np.cos(el) * (np.cos(az) * front + np.sin(az) * right) + np.sin(el) * up
        area = float(np.abs(fn @ d).sum())  # twice the projected (silhouette-ish) area
        if area > best_area * 1.08:  # prefer the more frontal view unless clearly smaller
            best, best_area = d, area
    return _unit(best)


def _seam_direction(V: np.ndarray, F: np.ndarray, fn: np.ndarray, E: np.ndarray,
                    fallback: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``(focal point, unit eye direction)`` of the view that shows the seam."""
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    if not len(E):
        return centre, fallback
    used = np.unique(E)
    focal = V[used].mean(axis=0)
    vn = np.zeros_like(V)
    for k in range(3):
        for c in range(3):
            vn[:, c] += np.bincount(F[:, k], weights=fn[:, c], minlength=len(V))
    vn = vn[used]
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    mean = vn.mean(axis=0)
    if np.linalg.norm(mean) > 0.25:  # the seam normals agree on a side
        return focal, _unit(mean)
    # Normals cancel (e.g. a seam running all around a rim): look from the
    # side the seam lies on, seen from the centre of the shape.
    away = focal - centre
    if np.linalg.norm(away) > 1e-3 * float(np.linalg.norm(np.ptp(V, axis=0))):
        return focal, _unit(away)
    return focal, fallback


def _view_up(direction: np.ndarray, up: np.ndarray, front: np.ndarray) -> np.ndarray:
    """World up made orthogonal to ``direction``; ``front`` when looking straight up or down."""
    for cand in (up, front, np.cross(up, front)):
        ortho = cand - float(cand @ direction) * direction
        if np.linalg.norm(ortho) > 0.35:
            return _unit(ortho)
    return _unit(ortho)  # pragma: no cover - unreachable for an orthonormal frame


def _fit_distance(V: np.ndarray, focal: np.ndarray, direction: np.ndarray, view_up: np.ndarray,
                  aspect: float, margin: float = 1.06) -> float:
    """Camera distance from ``focal`` along ``direction`` that frames all of ``V``."""
    rel = V - focal
    right = np.cross(direction, view_up)  # screen right (direction points at the eye)
    tan_half = np.tan(np.radians(VIEW_ANGLE) / 2.0)
    depth = rel @ direction
    need = np.maximum(np.abs(rel @ view_up), np.abs(rel @ right) / max(aspect, 1e-6)) * margin / tan_half
    dist = float(np.max(depth + need))
    diag = float(np.linalg.norm(np.ptp(V, axis=0))) or 1.0
    return max(dist, float(depth.max()) + 0.05 * diag)


def preview_cameras(V: np.ndarray, F: np.ndarray, E: np.ndarray, aspect: float) -> list:
    """``[(label, position, focal, view_up), ...]`` for the front and the seam view.

    ``V``: #V by 3 positions, ``F``: #F by 3 faces, ``E``: #E by 2 seam edges (may be empty),
    ``aspect``: width / height of the panel. ``position``, ``focal`` and ``view_up`` are (3,) arrays.
    """
    fn = _face_normals(V, F)
    up_i = _up_axis(V, F, fn)
    up = np.eye(3)[up_i]
    front = np.array([0.0, 0.0, 1.0]) if up_i == 1 else np.array([0.0, -1.0, 0.0])
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))

    d_front = _front_direction(V, fn, up, front)
    back = -d_front
    back = _unit(back - 2.0 * float(back @ up) * up)  # behind, but still from above
    focal_seam, d_seam = _seam_direction(V, F, fn, E, back)

    views = []
    for label, focal, d in (("front", centre, d_front),
                            ("seam side" if len(E) else "back", focal_seam, d_seam)):
        vu = _view_up(d, up, front if float(d @ up) < 0 else -front)
        dist = _fit_distance(V, focal, d, vu, aspect)
        views.append((label, focal + dist * d, focal, vu))
    return views
