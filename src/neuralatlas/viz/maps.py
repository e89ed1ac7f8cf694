"""Pictures of neural surface maps: the overfit surface coloured by its error."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..io.npzfile import atomic_path

__all__ = ["render_error_map", "render_pair", "exported_mesh_errors", "save_titled_png"]

logger = logging.getLogger(__name__)


def _render_panels(n: int, window: tuple[int, int], draw) -> np.ndarray:
    """Offscreen pyvista screenshot (H, W, 3) of ``n`` side-by-side viewports; ``draw(plotter, k)`` fills viewport k."""
    import pyvista as pv

    from .offscreen import prefer_egl_without_display

    with prefer_egl_without_display():
        pl = pv.Plotter(off_screen=True, shape=(1, n), window_size=window, border=False)
    try:
        for k in range(n):
            pl.subplot(0, k)
            pl.set_background((0.93, 0.93, 0.94))
            draw(pl, k)
            pl.reset_camera()
        return pl.screenshot(return_img=True)
    finally:
        pl.close()


def exported_mesh_errors(phi, *, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """φ's exported mesh and the error of each of its vertices.

    Returns ``V`` (#V by 3, normalised coordinates), ``F`` (#F by 3) and ``err`` (#V):
    |φ(p) − f(p)| / diagonal against the prepared surface's PL map f at the same uv
    (NaN where the uv falls outside the prepared triangulation).
    """
    from ..geometry.sampling import locate_uv
    from ..maps.export import export_mesh

    surf = phi.surface
    V, F, UV = export_mesh(phi, resolution=resolution, space="normalized")
    faces, bary = locate_uv(surf.F, surf.UV, UV)
    ok = faces >= 0
    target = np.zeros_like(V)
    target[ok] = np.einsum("nk,nkd->nd", bary[ok], surf.V[surf.F[faces[ok]]])
    diag = float(np.linalg.norm(surf.V.max(0) - surf.V.min(0)))
    return V, F, np.where(ok, np.linalg.norm(V - target, axis=1) / diag, np.nan)


def render_error_map(phi, path: str | Path, *, resolution: int = 192, size: tuple[int, int] = (1000, 520)) -> Path:
    """PNG: φ's exported mesh coloured by |φ(p) − f(p)| / diagonal (log scale), with a colour bar.

    Two views (front and back). The error of each exported vertex is measured
    against the prepared surface's PL map f at the same uv.
    """
    import pyvista as pv
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib import cm, colormaps, colors

    V, F, err = exported_mesh_errors(phi, resolution=resolution)
    finite = err[np.isfinite(err)]
    lo = max(float(np.quantile(finite, 0.01)), 1e-7)
    hi = max(float(np.quantile(finite, 0.99)), lo * 10)
    norm = colors.LogNorm(vmin=lo, vmax=hi)
    rgb = (colormaps["inferno"](norm(np.nan_to_num(err, nan=hi)))[:, :3] * 255).astype(np.uint8)
    mesh = pv.PolyData(V, np.c_[np.full(F.shape[0], 3), F].ravel())
    mesh.point_data["rgb"] = rgb
    w, h = size

    def draw(pl, k):
        pl.add_mesh(mesh, scalars="rgb", rgb=True, smooth_shading=True)
        pl.view_xy()
        pl.camera.azimuth = (30, 210)[k]
        pl.camera.elevation = 20

    img = _render_panels(2, (w, h - 80), draw)
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0.2, 1, 0.73])
    ax.imshow(img)
    ax.axis("off")
    cax = fig.add_axes([0.2, 0.13, 0.6, 0.035])
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap="inferno"), cax=cax, orientation="horizontal",
                 label="|φ(p) − f(p)| / bounding-box diagonal")
    m = phi.meta.get("metrics", {})
    title = "neural surface map error"
    if m:
        title += f": mean {m['mean_error_rel']:.1e}, normals {m['normal_error_deg_mean']:.2f}°"
    fig.suptitle(title, fontsize=13, fontweight="bold")
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    logger.info("wrote %s", path)
    return path


def _checker_rgb(q: np.ndarray, squares: int = 12) -> np.ndarray:
    """Colours (N, 3) uint8 of a checkerboard over Ω ([−1, 1]²), hue along u so the layout can be followed."""
    from matplotlib import colormaps

    k = np.floor((q + 1.0) / 2.0 * squares).astype(int)
    odd = (k[:, 0] + k[:, 1]) % 2 == 1
    base = colormaps["viridis"](np.clip((q[:, 0] + 1) / 2, 0, 1))[:, :3]
    rgb = np.where(odd[:, None], 0.35 + 0.65 * base, 0.93)
    return (rgb * 255).astype(np.uint8)


def render_pair(pair, path: str | Path, *, size: tuple[int, int] = (1200, 560)) -> Path:
    """PNG: source and target side by side, one checkerboard carried from the target through the map,
    and the constraint keypoints as numbered markers on both."""
    import pyvista as pv
    import torch

    ss = pair.src.surface
    Vs = ss.V
    cen_uv = ss.UV[ss.F].mean(axis=1)
    q_src = pair.transfer_uv(cen_uv)
    if getattr(pair.tgt, "surface", None) is not None:
        ts = pair.tgt.surface
        Vt, Ft, q_tgt = ts.V, ts.F, ts.UV[ts.F].mean(axis=1)
    else:
        from ..maps.export import domain_triangulation

        t = np.linspace(0, 2 * np.pi, 256, endpoint=False)
        UV, Ft = domain_triangulation(np.c_[np.cos(t), np.sin(t)], 160)
        with torch.no_grad():
            Vt = pair.tgt(torch.as_tensor(UV, dtype=torch.float32)).double().numpy()
        q_tgt = UV[Ft].mean(axis=1)
    with torch.no_grad():
        kp_s = pair.src(torch.as_tensor(pair.P, dtype=torch.float32)).double().numpy() if len(pair.P) else None
        kp_t = pair.tgt(torch.as_tensor(pair.Q, dtype=torch.float32)).double().numpy() if len(pair.Q) else None
    w, h = size
    panels = ((Vs, ss.F, q_src, kp_s), (Vt, Ft, q_tgt, kp_t))

    def draw(pl, k):
        V, F, q, kp = panels[k]
        mesh = pv.PolyData(V, np.c_[np.full(F.shape[0], 3), F].ravel())
        mesh.cell_data["rgb"] = _checker_rgb(q)
        pl.add_mesh(mesh, scalars="rgb", rgb=True, smooth_shading=False)
        if kp is not None:
            diag = float(np.linalg.norm(V.max(0) - V.min(0)))
            pl.add_mesh(pv.PolyData(kp).glyph(geom=pv.Sphere(radius=0.012 * diag), scale=False, orient=False),
                        color=(0.85, 0.1, 0.1))
            pl.add_point_labels(kp, [str(i) for i in range(len(kp))], font_size=12, point_size=1,
                                shape_opacity=0.5, always_visible=True)
        pl.view_isometric()

    img = _render_panels(2, (w, h - 60), draw)
    m = pair.meta.get("metrics", {})
    title = "source (left) → target (right): the target's checkerboard carried by the map"
    if m:
        title += f"\nD_iso mean {m['d_iso_mean']:.2f} (proxy {m['proxy']['d_iso_mean']:.2f}), flipped {100 * m['flipped_fraction']:.2f}%"
    return save_titled_png(img, title, path, size=(w, h), image_height=0.9)


def save_titled_png(img: np.ndarray, title: str, path: str | Path, *, size: tuple[int, int],
                    image_height: float) -> Path:
    """Write ``img`` (H, W, 3) under a title as a PNG of ``size`` pixels, atomically.

    ``image_height``: the fraction of the figure's height the image takes (the title has the rest).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = size
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, image_height])
    ax.imshow(img)
    ax.axis("off")
    fig.suptitle(title, fontsize=11)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
