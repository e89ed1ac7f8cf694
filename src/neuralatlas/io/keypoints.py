"""Keypoint files: vertex indices, ``x y z`` points, or SHREC ``.vts`` (``index x y z``, 0-based).

Indices and coordinates refer to the user's input mesh *as given* (before
cleaning, normalising and cutting); :func:`keypoints_to_uv` does the
bookkeeping through a :class:`~neuralatlas.prepared.PreparedSurface`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import NeuralAtlasError

__all__ = ["Keypoints", "read_keypoints", "keypoints_to_uv", "KeypointError"]


class KeypointError(NeuralAtlasError):
    """A keypoint file is malformed or does not fit its mesh."""


@dataclass
class Keypoints:
    """K keypoints. ``indices``: (K,) int64 input-vertex ids, or None; ``points``: (K, 3) or None."""

    kind: str  # "indices" | "points" | "vts"
    indices: Optional[np.ndarray]
    points: Optional[np.ndarray]
    source: str = ""

    def __len__(self) -> int:
        return int(self.indices.shape[0] if self.indices is not None else self.points.shape[0])


def read_keypoints(path: str | Path) -> Keypoints:
    """Parse a keypoint file (format detected from the number of columns; ``#`` starts a comment).

    Raises
    ------
    KeypointError
        Missing or empty file, rows of different lengths, non-numbers, NaN, negative indices.
    """
    path = Path(path)
    if not path.is_file():
        raise KeypointError(f"{path}: no such keypoint file")
    rows = []
    for ln, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            rows.append([float(x) for x in parts])
        except ValueError:
            raise KeypointError(f"{path}:{ln}: not a number in {line!r}") from None
    if not rows:
        raise KeypointError(f"{path}: no keypoints in the file")
    ncols = {len(r) for r in rows}
    if len(rows) == 1 and len(rows[0]) not in (3, 4):  # "3 17 42" on one line: indices
        rows = [[x] for x in rows[0]]
        ncols = {1}
    if len(ncols) != 1:
        raise KeypointError(f"{path}: rows have different numbers of columns {sorted(ncols)}")
    A = np.asarray(rows, dtype=np.float64)
    if not np.isfinite(A).all():
        raise KeypointError(f"{path}: non-finite values (NaN/inf)")
    n = A.shape[1]

    def as_index(col):
        if (col != np.round(col)).any() or (col < 0).any():
            raise KeypointError(f"{path}: vertex indices must be non-negative integers")
        return col.astype(np.int64)

    if n == 1:
        return Keypoints("indices", as_index(A[:, 0]), None, str(path))
    if n == 3:
        return Keypoints("points", None, A, str(path))
    if n == 4:
        return Keypoints("vts", as_index(A[:, 0]), A[:, 1:], str(path))
    raise KeypointError(f"{path}: {n} columns per row; expected 1 (vertex index), 3 (x y z) or 4 (index x y z)")


def keypoints_to_uv(kp: Keypoints, surface, *, max_distance_rel: float = 0.02) -> np.ndarray:
    """Domain coordinates (K, 2) of keypoints on a prepared surface.

    Indices (plain or ``.vts``) are located through the cleaning/cutting maps;
    points are snapped to the surface and rejected if farther than
    ``max_distance_rel`` × the bounding-box diagonal.
    """
    diag = surface.bbox_diagonal_input
    if kp.indices is not None:
        n_in = surface.vmap.shape[0]
        bad = kp.indices >= n_in
        if bad.any():
            raise KeypointError(f"{kp.source}: vertex index {int(kp.indices[bad][0])} out of range "
                                f"(the mesh has {n_in} vertices)")
        return surface.uv_of_input_vertices(kp.indices)
    uv, dist = surface.uv_of_input_points(kp.points)
    far = dist > max_distance_rel * diag
    if far.any():
        i = int(np.argmax(far))
        raise KeypointError(f"{kp.source}: keypoint {i} is {dist[i] / diag:.3g} of the diagonal away from the surface "
                            f"(limit {max_distance_rel})")
    return uv
