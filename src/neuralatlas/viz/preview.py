"""Three-panel PNG preview of a surface parameterisation.

:func:`render_parameterization_preview` writes one image: on the left two
offscreen pyvista renders of the (cut) 3D mesh, textured with a checkerboard
pulled back from the UV coordinates and with the cut seam drawn in red -- a
raised 3/4 "front" view and a view of the side the seam runs on; on the right
the UV layout drawn with matplotlib, filled with the very same checkerboard,
its boundary in red.  Equal, square-looking checker cells on the
3D surface mean low distortion; the colour gradient of the checker (hue along
``u``, brightness along ``v``) shows which part of the surface went where.

pyvista and matplotlib are imported lazily, so importing this module is cheap
and works without them.
"""
from __future__ import annotations

import logging
import os
import pathlib
import tempfile
import time
from typing import Any, Optional, Sequence, Tuple, Union

import numpy as np

from neuralatlas.errors import MeshError, NeuralAtlasError, ParameterizationError

from .checker import checker_image, texture_frame
from .offscreen import BACKGROUND, SEAM_RGB, render_textured_views

__all__ = ["render_parameterization_preview"]

logger = logging.getLogger(__name__)

_BOUNDARIES = ("circle", "square", "free")

#: Most faces for which the UV wireframe is still drawn, per pixel of panel.
_WIREFRAME_FACES_PER_PIXEL = 1.0 / 40.0

PathLike = Union[str, "os.PathLike[str]"]


# ----------------------------------------------------------------------------
# lazy imports
# ----------------------------------------------------------------------------
def _require(module: str) -> Any:
    """Import ``module`` or raise an :class:`ImportError` naming it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        package = module.split(".")[0]
        raise ImportError(
            f"render_parameterization_preview needs the '{package}' package; "
            f"install it with `pip install {package}`"
        ) from exc


# ----------------------------------------------------------------------------
# input validation
# ----------------------------------------------------------------------------
def _as_arrays(
    V: Any, F: Any, UV: Any, seam_edges: Any
) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 3:
        raise MeshError(f"V must be a #V by 3 array with #V >= 3, got shape {V.shape}")
    if not np.all(np.isfinite(V)):
        raise MeshError("V contains NaN or infinite coordinates")

    F_in = np.asarray(F)
    if F_in.ndim != 2 or F_in.shape[1] != 3 or F_in.shape[0] < 1:
        raise MeshError(f"F must be a #F by 3 integer array with #F >= 1, got shape {F_in.shape}")
    if not np.issubdtype(F_in.dtype, np.integer):
        if not np.all(np.isfinite(F_in)) or np.any(F_in != np.round(F_in)):
            raise MeshError("F must contain integer vertex indices")
    F = F_in.astype(np.int64)
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise MeshError(f"F indices must lie in [0, {V.shape[0] - 1}], got [{F.min()}, {F.max()}]")

    UV = np.asarray(UV, dtype=np.float64)
    if UV.ndim != 2 or UV.shape != (V.shape[0], 2):
        raise ParameterizationError(f"UV must be a #V by 2 array (#V = {V.shape[0]}), got shape {UV.shape}")
    if not np.all(np.isfinite(UV)):
        raise ParameterizationError("UV contains NaN or infinite coordinates")
    if np.ptp(UV[:, 0]) <= 0 and np.ptp(UV[:, 1]) <= 0:
        raise ParameterizationError("UV is degenerate: all vertices map to the same point")

    if seam_edges is None:
        E = np.zeros((0, 2), dtype=np.int64)
    else:
        E_in = np.asarray(seam_edges)
        if E_in.size == 0:
            E = np.zeros((0, 2), dtype=np.int64)
        else:
            if E_in.ndim != 2 or E_in.shape[1] != 2:
                raise MeshError(f"seam_edges must be a #E by 2 integer array, got shape {E_in.shape}")
            E = E_in.astype(np.int64)
            if E.min() < 0 or E.max() >= V.shape[0]:
                raise MeshError(f"seam_edges indices must lie in [0, {V.shape[0] - 1}]")
    return V, F, UV, E


def _check_options(boundary: str, checker_squares: int, size: Sequence[int]) -> Tuple[int, int, int]:
    if boundary not in _BOUNDARIES:
        raise NeuralAtlasError(f"boundary must be one of {', '.join(_BOUNDARIES)}; got {boundary!r}")
    try:
        n = int(checker_squares)
    except (TypeError, ValueError):
        raise NeuralAtlasError(f"checker_squares must be an integer, got {checker_squares!r}") from None
    if n != checker_squares or not 1 <= n <= 512:
        raise NeuralAtlasError(f"checker_squares must be an integer in [1, 512], got {checker_squares!r}")
    try:
        width, height = (int(s) for s in size)
    except (TypeError, ValueError):
        raise NeuralAtlasError(f"size must be a (width, height) pair of integers, got {size!r}") from None
    if width < 200 or height < 100 or width > 10000 or height > 10000:
        raise NeuralAtlasError(f"size must be between (200, 100) and (10000, 10000) pixels, got {size!r}")
    return n, width, height


# ----------------------------------------------------------------------------
# boundary loops
# ----------------------------------------------------------------------------
def _boundary_loops(F: np.ndarray) -> Tuple[list, bool]:
    """Boundary loops of a triangle mesh, oriented like its faces.

    Returns ``(loops, clean)``: a list of vertex index arrays, and whether every
    loop closed without ambiguity (a manifold boundary).
    """
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=0)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    bdry = directed[counts[inverse.ravel()] == 1]
    if len(bdry) == 0:
        return [], True
    clean = len(np.unique(bdry[:, 0])) == len(bdry)
    nxt = dict(zip(bdry[:, 0].tolist(), bdry[:, 1].tolist()))
    loops = []
    unvisited = set(nxt)
    while unvisited:
        start = unvisited.pop()
        loop = [start]
        v = nxt[start]
        while v != start and v in unvisited:
            unvisited.discard(v)
            loop.append(v)
            v = nxt[v]
        if v != start:
            clean = False
        if len(loop) >= 2:
            loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops, clean


# ----------------------------------------------------------------------------
# the panels
# ----------------------------------------------------------------------------
def _draw_uv(
    ax: Any,
    F: np.ndarray,
    UV: np.ndarray,
    texture_img: np.ndarray,
    lo: np.ndarray,
    side: float,
    boundary: str,
    panel_pixels: float,
) -> None:
    """Draw the UV layout filled with the checker texture onto ``ax``."""
    from matplotlib.patches import Circle, PathPatch
    from matplotlib.path import Path

    loops, clean = _boundary_loops(F)
    tri_count = F.shape[0]

    if loops and clean:
        # The checker image clipped to the layout: exact and fast for any #F.
        verts, codes = [], []
        for loop in loops:
            pts = UV[loop]
            verts.append(np.vstack([pts, pts[:1]]))
            c = np.full(len(pts) + 1, Path.LINETO, dtype=np.uint8)
            c[0], c[-1] = Path.MOVETO, Path.CLOSEPOLY
            codes.append(c)
        clip = PathPatch(Path(np.concatenate(verts), np.concatenate(codes)), transform=ax.transData)
        im = ax.imshow(
            texture_img,
            origin="lower",
            extent=(lo[0], lo[0] + side, lo[1], lo[1] + side),
            interpolation="antialiased",
            zorder=1,
        )
        im.set_clip_path(clip)
    else:
        # Ragged or closed boundary: colour each face by its UV centroid.
        logger.debug("UV boundary is not a set of clean loops; using per-face colours")
        n = texture_img.shape[0]
        cen = UV[F].mean(axis=1)
        idx = np.clip(((cen - lo) / side * n).astype(np.int64), 0, n - 1)
        colours = texture_img[idx[:, 1], idx[:, 0]] / 255.0
        from matplotlib.collections import PolyCollection

        ax.add_collection(PolyCollection(UV[F], facecolors=colours, edgecolors="face", linewidths=0.2, zorder=1))

    if tri_count <= panel_pixels * _WIREFRAME_FACES_PER_PIXEL:
        ax.triplot(UV[:, 0], UV[:, 1], F, color=(0.15, 0.15, 0.2), linewidth=0.35, alpha=0.35, zorder=2)

    for loop in loops:
        pts = UV[np.append(loop, loop[0])]
        ax.plot(pts[:, 0], pts[:, 1], color=SEAM_RGB, linewidth=1.8, solid_joinstyle="round", zorder=3)

    xmin, ymin = UV.min(axis=0)
    xmax, ymax = UV.max(axis=0)
    if boundary == "circle":
        ax.add_patch(Circle((0.0, 0.0), 1.0, fill=False, linestyle=(0, (5, 4)), linewidth=1.0,
                            edgecolor=(0.35, 0.35, 0.4), zorder=4))
        xmin, ymin = min(xmin, -1.0), min(ymin, -1.0)
        xmax, ymax = max(xmax, 1.0), max(ymax, 1.0)
    pad = 0.04 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_axis_off()


# ----------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------
def render_parameterization_preview(
    V: np.ndarray,
    F: np.ndarray,
    UV: np.ndarray,
    path: PathLike,
    *,
    seam_edges: Optional[np.ndarray] = None,
    boundary: str = "circle",
    title: Optional[str] = None,
    checker_squares: int = 16,
    size: Tuple[int, int] = (1500, 600),
) -> pathlib.Path:
    """Write a three-panel PNG preview of a parameterisation.

    The two left panels are the 3D mesh rendered offscreen with pyvista,
    textured with a checkerboard pulled back from ``UV`` and with the cut seam
    drawn as thick red lines: a raised 3/4 "front" view (up is +Y, or +Z for a
    shape that is clearly Z-up) and a "seam side" view looking at the seam's
    centroid along the mean outward normal of the seam vertices (without a
    seam, the back).  The right panel is the UV layout drawn with matplotlib,
    filled with the same checkerboard, its boundary loop in red and, for
    ``boundary="circle"``, the unit circle dashed for reference.

    Parameters
    ----------
    V : numpy.ndarray
        #V by 3 float, vertex positions of the (cut) mesh.
    F : numpy.ndarray
        #F by 3 int, triangle vertex indices into ``V``.
    UV : numpy.ndarray
        #V by 2 float, the (bijective) parameterisation of every vertex, e.g.
        onto the unit disk, a square or a free-boundary polygon.
    path : str or os.PathLike
        Where to write the PNG.  Missing parent directories are created; the
        file is written atomically (temporary file in the same directory, then
        :func:`os.replace`).
    seam_edges : numpy.ndarray, optional
        #E by 2 int, mesh edges (indices into ``V``) forming the cut seam, drawn
        in red on the 3D views.  ``None`` or empty draws no seam.
    boundary : {"circle", "square", "free"}
        Kind of UV domain; ``"circle"`` adds the dashed unit circle.
    title : str, optional
        Text written above all panels.
    checker_squares : int
        Number of checker squares across the longer side of the UV bounding
        box (the squares are square in UV).
    size : tuple of int
        ``(width, height)`` of the PNG in pixels; each of the three panels
        gets a third of the width.

    Returns
    -------
    pathlib.Path
        ``path``, as a :class:`pathlib.Path`.

    Raises
    ------
    ImportError
        If pyvista or matplotlib is not installed.
    neuralatlas.errors.MeshError
        If ``V``, ``F`` or ``seam_edges`` have the wrong shape or bad values.
    neuralatlas.errors.ParameterizationError
        If ``UV`` has the wrong shape, non-finite values or is degenerate.
    neuralatlas.errors.NeuralAtlasError
        If an option (``boundary``, ``checker_squares``, ``size``) is invalid.
    """
    t0 = time.perf_counter()
    V, F, UV, E = _as_arrays(V, F, UV, seam_edges)
    n_squares, width, height = _check_options(boundary, checker_squares, size)
    out = pathlib.Path(os.fspath(path))

    _require("pyvista")
    _require("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    import matplotlib as mpl

    texture_img = checker_image(n_squares, mpl.colormaps["viridis"])
    lo, side = texture_frame(UV)
    tcoords = (UV - lo) / side  # in [0, 1] x [0, aspect], squares stay square

    dpi = 100.0
    title_px = int(round(min(0.09 * height, 56))) if title else 0
    caption_px = int(round(min(0.05 * height, 30)))
    view_w = width // 3  # each of the two 3D views
    panel_w = 2 * view_w  # both 3D views together; the UV layout gets the rest
    panel_h = height - title_px

    t1 = time.perf_counter()
    shots, labels = render_textured_views(V, F, tcoords, texture_img, E, (view_w, panel_h - caption_px))
    t2 = time.perf_counter()

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor=BACKGROUND)
    FigureCanvasAgg(fig)

    fs = max(7.0, min(11.0, height / 60.0))
    for i, (shot, label) in enumerate(zip(shots, labels)):
        ax3d = fig.add_axes((i * view_w / width, caption_px / height, view_w / width,
                             (panel_h - caption_px) / height))
        ax3d.imshow(shot, interpolation="antialiased", aspect="auto")
        ax3d.set_axis_off()
        ax3d.text(0.03, 0.985, label, transform=ax3d.transAxes, fontsize=fs * 0.95, color=(0.42, 0.42, 0.47),
                  ha="left", va="top", fontstyle="italic")

    margin = 0.035 * min(width - panel_w, panel_h)
    ax_uv = fig.add_axes(
        (
            (panel_w + margin) / width,
            (caption_px + margin * 0.5) / height,
            (width - panel_w - 2 * margin) / width,
            (panel_h - caption_px - 1.5 * margin) / height,
        )
    )
    ax_uv.set_facecolor(BACKGROUND)
    _draw_uv(ax_uv, F, UV, texture_img, lo, side, boundary, float((width - panel_w) * panel_h))

    # Thin dividers (fainter between the two 3D views) and captions.
    for x, shade in ((view_w, 0.86), (panel_w, 0.78)):
        fig.add_artist(
            mpl.lines.Line2D([x / width] * 2, [0.03, panel_h / height - 0.03], transform=fig.transFigure,
                             color=(shade, shade, shade + 0.02), linewidth=1.0)
        )
    seam_txt = f" · seam {len(E):,} edges" if len(E) else ""
    fig.text(0.012, 0.015, f"3D · {V.shape[0]:,} vertices · {F.shape[0]:,} faces{seam_txt}",
             fontsize=fs, color=(0.3, 0.3, 0.35), ha="left", va="bottom")
    fig.text(0.988, 0.015, f"UV · {boundary} boundary · {n_squares}×{n_squares} checker",
             fontsize=fs, color=(0.3, 0.3, 0.35), ha="right", va="bottom")
    if title:
        fig.text(0.5, 1.0 - 0.5 * title_px / height, title, fontsize=max(10.0, min(18.0, title_px * 0.45)),
                 ha="center", va="center", color=(0.12, 0.12, 0.15), fontweight="bold")

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.", suffix=".png", delete=False)
    tmp_path = pathlib.Path(tmp.name)
    try:
        with tmp:
            fig.savefig(tmp, format="png", dpi=dpi, facecolor=BACKGROUND)
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, out)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    t3 = time.perf_counter()
    logger.info(
        "wrote parameterisation preview %s (%d faces; prepare %.2fs, 3D %.2fs, layout+save %.2fs)",
        out, F.shape[0], t1 - t0, t2 - t1, t3 - t2,
    )
    return out
