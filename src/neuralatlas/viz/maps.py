"""Pictures of neural surface maps: the overfit surface coloured by its error."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..io.npzfile import atomic_path

__all__ = ["render_error_map"]

logger = logging.getLogger(__name__)


def render_error_map(phi, path: str | Path, *, resolution: int = 192, size: tuple[int, int] = (1000, 520)) -> Path:
    """PNG: φ's exported mesh coloured by |φ(p) − f(p)| / diagonal (log scale), with a colour bar.

    Two views (front and back). The error of each exported vertex is measured
    against the prepared surface's PL map f at the same uv.
    """
    import pyvista as pv
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib import cm, colormaps, colors

    from ..maps.export import export_mesh

    surf = phi.surface
    V, F, UV = export_mesh(phi, resolution=resolution, space="normalized")
    from ..geometry.sampling import locate_uv

    faces, bary = locate_uv(surf.F, surf.UV, UV)
    ok = faces >= 0
    target = np.zeros_like(V)
    target[ok] = np.einsum("nk,nkd->nd", bary[ok], surf.V[surf.F[faces[ok]]])
    diag = float(np.linalg.norm(surf.V.max(0) - surf.V.min(0)))
    err = np.where(ok, np.linalg.norm(V - target, axis=1) / diag, np.nan)
    finite = err[np.isfinite(err)]
    lo = max(float(np.quantile(finite, 0.01)), 1e-7)
    hi = max(float(np.quantile(finite, 0.99)), lo * 10)
    norm = colors.LogNorm(vmin=lo, vmax=hi)
    rgb = (colormaps["inferno"](norm(np.nan_to_num(err, nan=hi)))[:, :3] * 255).astype(np.uint8)
    mesh = pv.PolyData(V, np.c_[np.full(F.shape[0], 3), F].ravel())
    mesh.point_data["rgb"] = rgb
    from .preview import _prefer_egl_without_display

    w, h = size
    with _prefer_egl_without_display():
        pl = pv.Plotter(off_screen=True, shape=(1, 2), window_size=(w, h - 80), border=False)
    try:
        for k, az in enumerate((30, 210)):
            pl.subplot(0, k)
            pl.set_background((0.93, 0.93, 0.94))
            pl.add_mesh(mesh, scalars="rgb", rgb=True, smooth_shading=True)
            pl.view_xy()
            pl.camera.azimuth = az
            pl.camera.elevation = 20
            pl.reset_camera()
        img = pl.screenshot(return_img=True)
    finally:
        pl.close()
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
