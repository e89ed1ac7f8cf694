"""The 3D views of a report: offscreen pyvista scenes serialised for the embedded vtk.js viewer.

Split from :mod:`neuralatlas.viz.report` (one concept per file): colours from scalars or a texture,
the scene archive of one view (:func:`_scene_zip`), the network-free viewer script and the colour bar.
"""
from __future__ import annotations

import io
import itertools
import json
import math
import logging
import re
import zipfile
from pathlib import Path

import numpy as np

from ..errors import NeuralAtlasError

logger = logging.getLogger("neuralatlas.viz.report")


class ReportError(NeuralAtlasError):
    """Bad input to a report: an empty table, a file that is not a PNG, a mesh of the wrong shape."""


_VTK_ID = re.compile(r'(?<=["{])([0-9a-f]{16})(?=[-"}])')  # "0000562a...", ${0000562a...-dataset}
_SCENE_COUNTER = itertools.count(1)
_SYNC_CONTEXT = re.compile(r"(\w+)=(\w+)\.getSynchronizerContext\(\),(\w+)=\2\.decorate\((\w+)\)")
_FAVICON = re.compile(r"https://kitware\.github\.io/vtk-js/icon/favicon-\$\{\w+\}x\$\{\w+\}\.png")


def _viewer_script() -> str:
    """The JavaScript of vtk.js' OfflineLocalView, as shipped by trame-vtk, made network-free.

    The bundle would add favicon links to kitware.github.io to the page; they
    are replaced by an empty ``data:`` URL.
    """
    from trame_vtk.tools.vtksz2html import HTML_VIEWER_PATH

    page = Path(HTML_VIEWER_PATH).read_text(encoding="utf-8")
    start = page.find('<script type="module">')
    if start < 0:
        raise ReportError(f"{HTML_VIEWER_PATH}: unexpected viewer layout (no module script)")
    start += len('<script type="module">')
    end = page.rfind("</script>")
    js = page[start:end]
    js = _FAVICON.sub("data:,", js)
    # One synchroniser context per view: the bundle uses a single default context for every
    # load, so two views on one page would share object ids and array fetchers.
    js, n = _SYNC_CONTEXT.subn(r"\1=\2.getSynchronizerContext(window.__naContext()),\3=\2.decorate(\4,window.__naContextName)",
                               js)
    if n != 1:
        logger.warning("unexpected vtk.js viewer bundle: several 3D views on one page may interfere")
    if "kitware.github.io/vtk-js/icon" in js:
        raise ReportError("the vtk.js viewer still links to a remote favicon; refusing to embed it")
    # The bundle ends with a call to window.loadDataSet and a fallback that shows a file-drop
    # box on <body> when nothing was loaded; the report's own loader runs first.
    return js.replace("</script", "<\\/script")


def _colors_from_scalars(values: np.ndarray, cmap: str, clim: tuple[float, float] | None,
                         log: bool) -> tuple[np.ndarray, tuple[float, float]]:
    from matplotlib import colormaps, colors

    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    if clim is None:
        if finite.size == 0:
            clim = (0.0, 1.0)
        else:
            lo, hi = float(np.quantile(finite, 0.01)), float(np.quantile(finite, 0.99))
            if log:
                lo = max(lo, 1e-12)
                hi = max(hi, lo * 10)
            elif hi <= lo:
                hi = lo + 1.0
            clim = (lo, hi)
    norm = colors.LogNorm(*clim) if log else colors.Normalize(*clim)
    rgb = colormaps[cmap](norm(np.nan_to_num(v, nan=clim[0], posinf=clim[1], neginf=clim[0])))[:, :3]
    rgb[~np.isfinite(v)] = 0.6
    return (np.clip(rgb, 0, 1) * 255).astype(np.uint8), clim


def _midpoint_subdivide(V: np.ndarray, F: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One 1-to-4 midpoint subdivision of (V (N, 3), F (M, 3)) carrying a per-vertex attribute A (N, k)."""
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(E, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    mid = len(V) + inv.reshape(3, -1).T  # (M, 3): midpoints of edges 01, 12, 20
    V2 = np.concatenate([V, 0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]])])
    A2 = np.concatenate([A, 0.5 * (A[uniq[:, 0]] + A[uniq[:, 1]])])
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    F2 = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]])
    return V2, F2, A2


def _sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear colours (N, 3) uint8 of an (H, W, 3|4) image at uv (N, 2) in [0, 1] (v = 0 at the bottom row)."""
    img = np.asarray(texture)[..., :3].astype(np.float64)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    h, w = img.shape[:2]
    x = np.clip(uv[:, 0], 0, 1) * (w - 1)
    y = (1 - np.clip(uv[:, 1], 0, 1)) * (h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return np.clip(top * (1 - fy) + bot * fy + 0.5, 0, 255).astype(np.uint8)


def _frame_camera(pl, V: np.ndarray, F: np.ndarray) -> None:
    """The raised 3/4 front view of the PNG previews (Y up unless the shape is clearly Z up)."""
    try:
        from .cameras import preview_cameras

        _, position, focal, up = preview_cameras(V, F, np.zeros((0, 2), dtype=np.int64), 640 / 480)[0]
        cam = pl.camera
        cam.focal_point, cam.position, cam.up = tuple(focal), tuple(position), tuple(up)
        pl.reset_camera()  # keeps the direction, fits the bounding sphere (the page's aspect is not known)
        cam.zoom(1.4)
    except Exception:  # pragma: no cover - a degenerate mesh: fall back to pyvista's default view
        pl.view_isometric()
        pl.reset_camera()


def _scene_zip(V: np.ndarray, F: np.ndarray, *, scalars: np.ndarray | None, uv: np.ndarray | None,
               texture: np.ndarray | None, rgb: np.ndarray | None, cmap: str, clim, log: bool,
               points: np.ndarray | None, lines: np.ndarray | None, background,
               static: bool = False) -> tuple[bytes, dict]:
    """A vtk.js synchronisable scene (the ``.vtksz`` zip) of one mesh, serialised with trame-vtk.

    ``static=True``: a PNG screenshot of the same scene instead (when trame-vtk is missing).
    """
    import pyvista as pv

    from .offscreen import prefer_egl_without_display

    info: dict = {}
    V = np.asarray(V, dtype=np.float32)  # half the bytes of float64; plenty for a view
    mesh = pv.PolyData(V, np.c_[np.full(F.shape[0], 3), F].ravel())
    kwargs: dict = dict(smooth_shading=True, ambient=0.2, diffuse=0.85, specular=0.1)
    if rgb is not None:
        if len(rgb) == len(V):
            mesh.point_data["rgb"] = rgb
        else:
            mesh.cell_data["rgb"] = rgb
        kwargs.update(scalars="rgb", rgb=True)
    elif scalars is not None:
        cols, clim = _colors_from_scalars(scalars, cmap, clim, log)
        info["clim"] = clim
        if len(scalars) == len(V):
            mesh.point_data["rgb"] = cols
        else:
            mesh.cell_data["rgb"] = cols
        kwargs.update(scalars="rgb", rgb=True)
    elif uv is not None and texture is not None:
        # vtk.js' offline viewer mis-frames textured actors; bake the texture into vertex colours
        # on a finer copy of the mesh instead (the view only needs to look right).
        V2, F2, uv2 = V, F, np.asarray(uv, dtype=np.float64)
        while len(F2) < 20_000:
            V2, F2, uv2 = _midpoint_subdivide(V2, F2, uv2)
        mesh = pv.PolyData(V2.astype(np.float32), np.c_[np.full(F2.shape[0], 3), F2].ravel())
        mesh.point_data["rgb"] = _sample_texture(texture, uv2)
        kwargs.update(scalars="rgb", rgb=True)
    else:
        kwargs.update(color=(0.82, 0.84, 0.88))
    with prefer_egl_without_display():
        pl = pv.Plotter(off_screen=True, window_size=(640, 480))
    try:
        pl.set_background(background)
        pl.add_mesh(mesh, **kwargs)
        diag = float(np.linalg.norm(V.max(0) - V.min(0))) or 1.0
        if lines is not None and len(lines):
            used = np.unique(lines)
            cells = np.c_[np.full(len(lines), 2), np.searchsorted(used, lines)].ravel()
            pl.add_mesh(pv.PolyData(V[used], lines=cells), color=(0.86, 0.08, 0.08), line_width=3,
                        lighting=False)
        if points is not None and len(points):
            pl.add_mesh(pv.PolyData(np.asarray(points, dtype=np.float64)).glyph(
                geom=pv.Sphere(radius=0.015 * diag, theta_resolution=12, phi_resolution=12),
                scale=False, orient=False), color=(0.85, 0.1, 0.1))
        _frame_camera(pl, V, F)
        pl.render()
        if static:
            from .report import png_bytes

            return png_bytes(np.asarray(pl.screenshot(return_img=True))), info
        from trame_vtk.modules.vtk.serializers import (
            SynchronizationContext,
            extract_array_hash,
            initialize_serializers,
            reference_id,
            serialize,
        )

        initialize_serializers()
        ctx = SynchronizationContext()
        rw = pl.render_window
        rid = reference_id(rw)
        scene = serialize(None, rw, rid, ctx, 1)
        cam = pl.renderer.GetActiveCamera()
        scene["extra"] = {"vtkRefId": rid, "centerOfRotation": cam.GetFocalPoint(), "camera": reference_id(cam)}
        hashes = {}
        for entry in extract_array_hash(scene):
            h = entry.get("hash")
            hashes[h] = dict(**entry, content=ctx.get_cached_data_array(h, False))
        # vtk.js keeps some per-id state across views (a camera is set only once per id), and the
        # ids are VTK object addresses, which repeat from one plotter to the next: make them unique.
        prefix = f"na{next(_SCENE_COUNTER)}_"
        scene_json = _VTK_ID.sub(lambda m: prefix + m.group(1), json.dumps(scene))
        doc = '{"hashes": ' + json.dumps(hashes) + ', "scene": ' + scene_json + "}"
    finally:
        pl.close()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("index.json", doc, compress_type=zipfile.ZIP_DEFLATED)
    return buf.getvalue(), info


def side_by_side(parts: list[dict], *, gap: float = 0.25, min_faces: int = 20_000
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """Several meshes as one, left to right along x, coloured per vertex: one 3D view, so one camera.

    ``parts``: dicts with ``V`` (N, 3), ``F`` (M, 3) and either ``uv`` (N, 2) in [0, 1] with ``texture``
    (H, W, 3|4) uint8, or ``rgb`` (N, 3) uint8. A textured part is subdivided until it has at least
    ``min_faces`` faces and its texture sampled into vertex colours (what the offline viewer frames
    reliably). Each part is centred on its bounding box and moved along x; the gap between two parts
    is ``gap`` × the widest part.

    Returns V (#V, 3), F (#F, 3), rgb (#V, 3) uint8 and the translation (3,) of each part, to move
    that part's markers (keypoints) with it.
    """
    meshes = []
    for part in parts:
        V, F = np.asarray(part["V"], dtype=np.float64), np.asarray(part["F"], dtype=np.int64)
        if part.get("rgb") is not None:
            rgb = np.asarray(part["rgb"], dtype=np.uint8)
        else:
            uv = np.asarray(part["uv"], dtype=np.float64)
            while len(F) < min_faces:
                V, F, uv = _midpoint_subdivide(V, F, uv)
            rgb = _sample_texture(part["texture"], uv)
        meshes.append((V, F, rgb))
    width = max(float(np.ptp(V[:, 0])) for V, _, _ in meshes) or 1.0
    out_V, out_F, out_rgb, shifts, x, base = [], [], [], [], 0.0, 0
    for V, F, rgb in meshes:
        lo, hi = V.min(0), V.max(0)
        shift = -(lo + hi) / 2
        shift[0] += x + (hi[0] - lo[0]) / 2
        x += (hi[0] - lo[0]) + gap * width
        out_V.append(V + shift)
        out_F.append(F + base)
        out_rgb.append(rgb)
        shifts.append(shift)
        base += len(V)
    return np.concatenate(out_V), np.concatenate(out_F), np.concatenate(out_rgb), shifts


def _have_vtkjs() -> bool:
    try:
        import trame_vtk.modules.vtk.serializers  # noqa: F401
        from trame_vtk.tools.vtksz2html import HTML_VIEWER_PATH
    except ImportError:
        return False
    return Path(HTML_VIEWER_PATH).is_file()


def _colorbar_html(cmap: str, lo: float, hi: float, *, log: bool = False, label: str = "value") -> str:
    """A horizontal colour bar (inline HTML/CSS) for a 3D view coloured by scalars over [lo, hi]."""
    import html

    from matplotlib import colormaps

    cm = colormaps[cmap]
    stops = ", ".join(f"rgb({int(255 * r)},{int(255 * g)},{int(255 * b)}) {100 * t:.0f}%"
                      for t in np.linspace(0, 1, 17) for r, g, b, _ in [cm(t)])
    mid = math.sqrt(lo * hi) if log and lo > 0 and hi > 0 else 0.5 * (lo + hi)
    fmt = lambda v: f"{v:.3g}"  # noqa: E731
    return ('<div class="na-colorbar" style="display:flex;align-items:center;gap:6px;font-size:12px;margin:4px 0">'
            f'<span>{html.escape(label)}</span><span>{fmt(lo)}</span>'
            f'<span style="flex:0 0 240px;height:12px;border:1px solid #888;background:linear-gradient(to right, {stops})">'
            f'</span><span>{fmt(hi)}</span><span style="color:#666">(middle {fmt(mid)}{", log scale" if log else ""})'
            '</span></div>')
