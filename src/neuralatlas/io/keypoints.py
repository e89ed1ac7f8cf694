"""Keypoint files: vertex indices, ``x y z`` points, or SHREC ``.vts`` rows (``index x y z``).

Format rules (:func:`read_keypoints`):

* **one keypoint per line**; ``#`` starts a comment; blank lines are skipped;
  values are separated by spaces, tabs or commas;
* a line is either ``index`` (a vertex of the input mesh, 0-based), or
  ``x y z`` (a point, snapped to the surface), or ``index x y z`` (a SHREC
  ``.vts`` row: the index is used, the point is informative); every line of a
  file has the same form;
* a file named ``*.vts`` holds ``index x y z`` rows only;
* an index is a non-negative integer below 2^53, written as digits (``17``)
  or as an integer-valued number (``17.0``); anything else (``1.5``, ``-1``,
  ``1e20``) is refused, quoting the value as written;
* a file of one line with several values is ambiguous when they could be a
  list of indices: ``0 7 63`` (three indices or one point?) and ``0 7 63 8``
  (four indices or one ``.vts`` row?) are refused; write one index per line,
  or write a single point with a decimal point (``0.0 7 63``). One line of
  2 or 5+ values is refused too.

Indices and coordinates refer to the user's input mesh *as given* (before
cleaning, normalising and cutting); :func:`keypoints_to_uv` does the
bookkeeping through a :class:`~neuralatlas.prepared.PreparedSurface`.
"""
from __future__ import annotations

import math
import re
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

    def take(self, order) -> "Keypoints":
        """These keypoints in another order (or a subset): rows ``order`` (K',)."""
        order = np.asarray(order, dtype=np.int64)
        return Keypoints(self.kind, None if self.indices is None else self.indices[order],
                         None if self.points is None else self.points[order], self.source)


_MAX_INDEX = 2 ** 53
_INT_TOKEN = re.compile(r"^\+?[0-9]+$")


def _parse_index(tok: str, where: str) -> int:
    """A vertex index from its text, or a one-line KeypointError quoting the text."""
    if _INT_TOKEN.match(tok):
        v = int(tok)
    else:
        try:
            f = float(tok)
        except ValueError:
            raise KeypointError(f"{where}: vertex index {tok!r} is not a number") from None
        if not math.isfinite(f) or f != math.floor(f) or f < 0:
            raise KeypointError(f"{where}: vertex index {tok!r} is not a non-negative integer")
        if f >= _MAX_INDEX:
            raise KeypointError(f"{where}: vertex index {tok!r} is too large (at most {_MAX_INDEX - 1})")
        v = int(f)
    if v >= _MAX_INDEX:
        raise KeypointError(f"{where}: vertex index {tok!r} is too large (at most {_MAX_INDEX - 1})")
    return v


def read_keypoints(path: str | Path) -> Keypoints:
    """Parse a keypoint file following the module's format rules.

    Returns
    -------
    Keypoints : kind ``"indices"`` (K,) int64, ``"points"`` (K, 3) float64 or ``"vts"`` (both).

    Raises
    ------
    KeypointError
        Missing, unreadable or empty file, rows of different lengths, non-numbers, NaN/inf,
        negative, fractional or huge indices, ambiguous one-line lists. One line, naming the file
        (and the line where there is one).
    """
    path = Path(path)
    if not path.is_file():
        raise KeypointError(f"{path}: {'is a directory, expected a keypoint file' if path.is_dir() else 'no such keypoint file'}")
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise KeypointError(f"{path}: cannot read the keypoint file ({exc.strerror})") from None
    rows: list[tuple[int, list[str]]] = []
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        rows.append((ln, line.replace(",", " ").split()))
    if not rows:
        raise KeypointError(f"{path}: no keypoints in the file")
    ncols = sorted({len(r) for _, r in rows})
    if len(ncols) != 1:
        raise KeypointError(f"{path}: rows have different numbers of columns {ncols}; one keypoint per line")
    n = ncols[0]
    vts = path.suffix.lower() == ".vts"
    if vts and n != 4:
        raise KeypointError(f"{path}: {n} columns per row; a .vts file has rows 'index x y z'")
    if n not in (1, 3, 4):
        what = "values on one line; put one keypoint per line" if len(rows) == 1 else "columns per row"
        raise KeypointError(f"{path}: {n} {what} (expected 1: vertex index, 3: x y z, or 4: index x y z)")
    if len(rows) == 1 and not vts and n in (3, 4) and all(_INT_TOKEN.match(t) for t in rows[0][1]):
        what = "one x y z point" if n == 3 else "one .vts row (index x y z)"
        raise KeypointError(f"{path}: the one line {' '.join(rows[0][1])!r} is ambiguous: {n} vertex indices or "
                            f"{what}? Put one index per line, or write a point with a decimal point")
    indices = [] if n in (1, 4) else None
    coords = [] if n in (3, 4) else None
    for ln, toks in rows:
        where = f"{path}:{ln}"
        if indices is not None:
            indices.append(_parse_index(toks[0], where))
        if coords is not None:
            try:
                xyz = [float(t) for t in toks[-3:]]
            except ValueError:
                raise KeypointError(f"{where}: not a number in {' '.join(toks)!r}") from None
            if not all(math.isfinite(x) for x in xyz):
                raise KeypointError(f"{where}: non-finite values (NaN/inf) in {' '.join(toks)!r}")
            coords.append(xyz)
    I = None if indices is None else np.asarray(indices, dtype=np.int64)
    P = None if coords is None else np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    kind = {1: "indices", 3: "points", 4: "vts"}[n]
    return Keypoints(kind, I, P, str(path))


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
