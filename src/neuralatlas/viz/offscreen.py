"""Offscreen pyvista rendering shared by the previews, the map pictures and the report's static scenes.

:func:`prefer_egl_without_display` lets VTK render headless without a detour through X;
:func:`render_textured_views` draws a textured mesh and its seam from the front and the seam side
(the 3D panels of :func:`neuralatlas.viz.render_parameterization_preview`). pyvista is imported
lazily.
"""
from __future__ import annotations

import contextlib
import ctypes.util
import os
import sys
from typing import Any, Iterator, Tuple

import numpy as np

from .cameras import VIEW_ANGLE, preview_cameras

__all__ = ["BACKGROUND", "SEAM_RGB", "prefer_egl_without_display", "render_textured_views"]

#: Light grey used behind the panels (RGB in [0, 1]).
BACKGROUND = (0.93, 0.93, 0.94)
#: Seam / boundary colour; deliberately far from every checker colour.
SEAM_RGB = (0.86, 0.08, 0.08)


def _pyvista() -> Any:
    try:
        import pyvista
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("rendering needs the 'pyvista' package; install it with `pip install pyvista`") from exc
    return pyvista


@contextlib.contextmanager
def prefer_egl_without_display() -> Iterator[None]:
    """Let VTK pick EGL directly when there is no X display and EGL loads.

    Without this VTK first tries X, logs "bad X server connection" and only
    then falls back to EGL.  The environment is restored on exit; the window
    class is chosen when the render window is created, inside this block.
    """
    change = (
        sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ
        and ctypes.util.find_library("EGL") is not None
    )
    if change:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
    try:
        yield
    finally:
        if change:
            os.environ.pop("VTK_DEFAULT_OPENGL_WINDOW", None)


def render_textured_views(
    V: np.ndarray,
    F: np.ndarray,
    tcoords: np.ndarray,
    texture_img: np.ndarray,
    E: np.ndarray,
    window: Tuple[int, int],
    supersample: int = 2,
) -> Tuple[list, list]:
    """Offscreen pyvista renders of the textured mesh from the front and the seam side.

    V: (#V, 3), F: (#F, 3), tcoords: (#V, 2) in the texture's [0, 1] frame, texture_img: (H, W, 3) uint8
    with row 0 at v = 0, E: (#E, 2) seam edges (may be empty). Returns ``(images, labels)``: one
    ``(H, W, 3)`` uint8 image per view
    (each ``window`` pixels) and the views' names.  Both views are drawn in one
    render window (two viewports), ``supersample`` times larger (lines
    included) and box-filtered down, which anti-aliases edges, seam and
    texture alike.
    """
    pv = _pyvista()
    ss = max(1, int(supersample))
    width, height = int(window[0]), int(window[1])
    views = preview_cameras(V, F, E, width / max(height, 1))

    faces = np.empty((F.shape[0], 4), dtype=np.int64)
    faces[:, 0] = 3
    faces[:, 1:] = F
    mesh = pv.PolyData(V, faces.ravel())
    mesh.active_texture_coordinates = tcoords.astype(np.float32)

    texture = pv.Texture(texture_img[::-1])  # pyvista puts numpy row 0 at the top
    texture.interpolate = True
    texture.mipmap = True

    diag = float(np.linalg.norm(np.ptp(V, axis=0))) or 1.0
    used = np.unique(E) if len(E) else None
    if used is not None:
        # Build the lines explicitly: pv.PolyData(points) alone would also
        # add a vertex cell per point.
        cells = np.empty((len(E), 3), dtype=np.int64)
        cells[:, 0] = 2
        cells[:, 1:] = np.searchsorted(used, E)
        cells = cells.ravel()

    n = len(views)
    with prefer_egl_without_display():
        plotter = pv.Plotter(off_screen=True, window_size=[n * width * ss, height * ss], shape=(1, n), border=False)
    try:
        plotter.set_background(BACKGROUND)
        for i, (_, position, focal, view_up) in enumerate(views):
            plotter.subplot(0, i)
            plotter.add_mesh(
                mesh,
                texture=texture,
                smooth_shading=True,
                ambient=0.25,
                diffuse=0.8,
                specular=0.08,
                specular_power=20.0,
                reset_camera=False,
            )
            cam = plotter.camera
            cam.view_angle = VIEW_ANGLE
            cam.focal_point = tuple(focal)
            cam.position = tuple(position)
            cam.up = tuple(view_up)
            plotter.renderer.reset_camera_clipping_range()
            if used is not None:
                # Lift the seam a hair towards this view's eye so that it wins
                # the depth test against the surface it lies on (no global VTK
                # state touched).
                to_eye = np.asarray(position, dtype=np.float64)[None, :] - V[used]
                to_eye /= np.maximum(np.linalg.norm(to_eye, axis=1, keepdims=True), 1e-300)
                seam = pv.PolyData(V[used] + 2e-3 * diag * to_eye, lines=cells)
                plotter.add_mesh(
                    seam,
                    color=SEAM_RGB,
                    line_width=ss * max(2.5, min(width, height) / 150.0),
                    lighting=False,
                    reset_camera=False,
                )
                plotter.renderer.reset_camera_clipping_range()
        img = np.asarray(plotter.screenshot(return_img=True))
    finally:
        plotter.close()
    img = img[..., :3].astype(np.float32)
    if ss > 1:
        h, w = (img.shape[0] // ss) * ss, (img.shape[1] // ss) * ss
        img = img[:h, :w].reshape(h // ss, ss, w // ss, ss, 3).mean(axis=(1, 3))
    img = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    step = img.shape[1] // n
    return [np.ascontiguousarray(img[:, i * step:(i + 1) * step]) for i in range(n)], [v[0] for v in views]
