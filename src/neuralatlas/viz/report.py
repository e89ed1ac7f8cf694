"""Self-contained HTML reports: one file that opens from disk with no network.

A :class:`Report` collects blocks -- text, tables, images, matplotlib
figures and interactive 3D views -- and :meth:`Report.write` turns them into
``DIR/report.html``. Everything is inlined: the CSS, every image (base64
PNG) and, for the 3D views, vtk.js (the OfflineLocalView viewer shipped by
the ``trame-vtk`` package) together with each scene, serialised from an
offscreen pyvista plotter. Nothing is fetched when the page is opened.

>>> rep = Report("spot", command="neuralatlas fit spot.obj -o spot.map.npz",
...              parameters={"preset": "fast"})                       # doctest: +SKIP
>>> rep.add_table("accuracy", {"ours": {"mean": 1e-3}, "paper preset": {"mean": 5e-4}})  # doctest: +SKIP
>>> rep.add_mesh("surface", V, F, scalars=err)                          # doctest: +SKIP
>>> rep.write("out")                                                     # doctest: +SKIP
PosixPath('out/report.html')

Each result kind adds its own sections with ``add_<kind>_sections(rep,
result)`` (see :mod:`neuralatlas.viz.sections`).
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import json
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..io.npzfile import atomic_path

__all__ = ["Report", "ReportError", "REPORT_FILENAME", "png_bytes"]

logger = logging.getLogger(__name__)

#: Name of the page :meth:`Report.write` writes inside its directory.
REPORT_FILENAME = "report.html"

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: Most vertices an interactive view accepts (a report must stay a few MB).
MAX_MESH_VERTICES = 400_000


from .scene import ReportError  # noqa: E402  (defined with the 3D views, which raise it too)


@dataclass(frozen=True)
class _Block:
    kind: str  # "section", "text", "table", "image", "mesh"
    heading: str | None
    html: str


# ----------------------------------------------------------------------------
# small formatting helpers
# ----------------------------------------------------------------------------
def _esc(s: Any) -> str:
    return html.escape(str(s), quote=True)


def _format_value(v: Any) -> str:
    """One table cell as text: 4 significant digits for floats, '–' for missing values."""
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}".replace(",", "\u2009")
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        if 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}"
        return f"{v:.3e}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_format_value(x) for x in v)
    if isinstance(v, Mapping):
        return json.dumps(v, default=str)
    return str(v)


_INLINE = [
    (re.compile(r"`([^`]+)`"), r"<code>\1</code>"),
    (re.compile(r"\*\*([^*]+)\*\*"), r"<strong>\1</strong>"),
]


def _inline_markup(text: str) -> str:
    out = _esc(text)
    for pat, rep in _INLINE:
        out = pat.sub(rep, out)
    return out


def _text_html(text: str) -> str:
    """A tiny, safe subset of Markdown: paragraphs, ``- `` lists, ```code```, **bold**, fenced blocks."""
    parts = []
    blocks = re.split(r"\n\s*\n", str(text).strip("\n"))
    for block in blocks:
        lines = block.splitlines()
        if not lines:
            continue
        if lines[0].startswith("```"):
            body = "\n".join(line for line in lines[1:] if not line.startswith("```"))
            parts.append(f"<pre>{_esc(body)}</pre>")
        elif all(line.lstrip().startswith(("- ", "* ")) for line in lines):
            items = "".join(f"<li>{_inline_markup(line.lstrip()[2:])}</li>" for line in lines)
            parts.append(f"<ul>{items}</ul>")
        else:
            parts.append(f"<p>{'<br>'.join(_inline_markup(line) for line in lines)}</p>")
    return "\n".join(parts)


def png_bytes(png: Any) -> bytes:
    """PNG file contents from a path, PNG bytes or an ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)`` uint8 array.

    Raises :class:`ReportError` for a file that is not a PNG or an array of another shape or dtype.
    """
    if isinstance(png, (bytes, bytearray, memoryview)):
        data = bytes(png)
        if not data.startswith(_PNG_MAGIC):
            raise ReportError("image bytes are not a PNG file")
        return data
    if isinstance(png, (str, os.PathLike)):
        p = Path(png)
        if not p.is_file():
            raise ReportError(f"{p}: no such image")
        data = p.read_bytes()
        if not data.startswith(_PNG_MAGIC):
            raise ReportError(f"{p}: not a PNG file")
        return data
    a = np.asarray(png)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)) or a.size == 0:
        raise ReportError(f"an image array must be (H, W), (H, W, 3) or (H, W, 4); got shape {a.shape}")
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and a.min() >= 0 and a.max() <= 1:
            a = np.round(a * 255).astype(np.uint8)
        else:
            raise ReportError(f"an image array must be uint8 (or float in [0, 1]); got {a.dtype}")
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a)).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _table_rows(rows: Any) -> tuple[list[str] | None, list[str], list[list[Any]]]:
    """``(row names or None, column names, cell values)`` of a list of dicts or a dict of dicts."""
    if isinstance(rows, Mapping):
        if not rows:
            raise ReportError("a table needs at least one row")
        names = [str(k) for k in rows]
        dicts = list(rows.values())
    elif isinstance(rows, Sequence) and not isinstance(rows, (str, bytes)):
        if len(rows) == 0:
            raise ReportError("a table needs at least one row")
        names = None
        dicts = list(rows)
    else:
        raise ReportError(f"table rows must be a list of dicts or a dict of dicts, got {type(rows).__name__}")
    columns: list[str] = []
    for d in dicts:
        if not isinstance(d, Mapping):
            raise ReportError(f"every table row must be a dict, got {type(d).__name__}")
        for k in d:
            if str(k) not in columns:
                columns.append(str(k))
    if not columns:
        raise ReportError("a table needs at least one column")
    cells = [[next((v for k, v in d.items() if str(k) == c), None) for c in columns] for d in dicts]
    return names, columns, cells


# ----------------------------------------------------------------------------
# the 3D viewer (vtk.js) and scenes
# ----------------------------------------------------------------------------

from .scene import _have_vtkjs, _scene_zip, _viewer_script  # noqa: E402  (the 3D views live in .scene)


# ----------------------------------------------------------------------------
# the report
# ----------------------------------------------------------------------------
class Report:
    """An HTML report built block by block and written as one self-contained file.

    Parameters
    ----------
    title : str
        Page title and top heading.
    command : str, optional
        The command line (or Python call) that produced the results; shown first.
    parameters : dict, optional
        Options of that command, shown as a two-column table.
    """

    def __init__(self, title: str, *, command: str | None = None, parameters: Mapping[str, Any] | None = None):
        self.title = str(title)
        self.command = command
        self.parameters = dict(parameters or {})
        self._blocks: list[_Block] = []
        self._scenes: list[str] = []  # base64 zips, one per interactive view
        self._ids = 0

    # -- content -----------------------------------------------------------
    def __len__(self) -> int:
        return len(self._blocks)

    @property
    def headings(self) -> list[str]:
        """Headings of the blocks added so far, in order (sections included)."""
        return [b.heading for b in self._blocks if b.heading]

    def _next_id(self) -> str:
        self._ids += 1
        return f"b{self._ids}"

    def add_section(self, title: str, text: str | None = None) -> "Report":
        """Start a new top-level section (listed in the table of contents); later blocks belong to it."""
        body = _text_html(text) if text else ""
        self._blocks.append(_Block("section", str(title), body))
        return self

    def add_text(self, heading: str | None, text: str) -> "Report":
        """A paragraph block. ``text`` is plain text with a little Markdown (``- `` lists, ```code```, **bold**)."""
        self._blocks.append(_Block("text", heading, _text_html(text)))
        return self

    def add_table(self, heading: str | None, rows: Any, *, note: str | None = None) -> "Report":
        """A table from ``rows``: a list of dicts (one per row, same keys) or ``{row name: {column: value}}``.

        Baselines go side by side as rows, e.g. ``{"ours": {...}, "SLIM": {...}}``.
        Floats are shown with 4 significant digits; missing cells as '–'.
        """
        names, columns, cells = _table_rows(rows)
        head = "".join(f"<th>{_esc(c)}</th>" for c in ([""] if names is not None else []) + columns)
        body = []
        for i, row in enumerate(cells):
            tds = "".join(f'<td class="{"num" if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else "txt"}">'
                          f"{_esc(_format_value(v))}</td>" for v in row)
            th = f'<th scope="row">{_esc(names[i])}</th>' if names is not None else ""
            body.append(f"<tr>{th}{tds}</tr>")
        out = f'<table><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'
        if note:
            out += f'<p class="note">{_inline_markup(note)}</p>'
        self._blocks.append(_Block("table", heading, out))
        return self

    def add_image(self, heading: str | None, png: Any, *, caption: str | None = None) -> "Report":
        """An image embedded as base64 PNG; ``png`` is a path, PNG bytes or an (H, W, 3|4) uint8 array."""
        data = png_bytes(png)
        alt = caption or heading or "image"
        out = (f'<figure><img alt="{_esc(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'
               + (f"<figcaption>{_inline_markup(caption)}</figcaption>" if caption else "") + "</figure>")
        self._blocks.append(_Block("image", heading, out))
        return self

    def add_figure(self, heading: str | None, fig: Any, *, caption: str | None = None, dpi: int = 100) -> "Report":
        """A matplotlib Figure, embedded as PNG; the figure is closed afterwards."""
        buf = io.BytesIO()
        try:
            fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
        finally:
            if getattr(fig.canvas, "manager", None) is not None:
                import matplotlib.pyplot as plt

                plt.close(fig)
        return self.add_image(heading, buf.getvalue(), caption=caption)

    def add_mesh(self, heading: str | None, V: Any, F: Any, *, scalars: Any = None, uv: Any = None,
                 texture: Any = None, caption: str | None = None, rgb: Any = None, cmap: str = "viridis",
                 clim: tuple[float, float] | None = None, log: bool = False, points: Any = None,
                 lines: Any = None, scalar_label: str | None = None, height: int = 480) -> "Report":
        """An interactive 3D view of a triangle mesh (vtk.js, embedded; drag to rotate, scroll to zoom).

        Parameters
        ----------
        V : (N, 3) float, F : (M, 3) int
            The mesh.
        scalars : (N,) or (M,) float, optional
            Per-vertex or per-face values, coloured with ``cmap`` over ``clim`` (default: the 1–99 %
            quantiles; ``log=True`` for a log scale). The range is printed under the view.
        uv : (N, 2) float in [0, 1] and texture : (H, W, 3|4) uint8 or a PNG path, optional
            A textured surface (used when no ``scalars``/``rgb`` are given).
        rgb : (N, 3) or (M, 3) uint8, optional
            Colours given directly.
        points : (K, 3) float, optional
            Marked as red spheres (keypoints, numbered in ``caption`` order).
        lines : (E, 2) int, optional
            Mesh edges drawn in red (a seam).
        """
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3 or not np.all(np.isfinite(V)):
            raise ReportError(f"V must be a finite (N, 3) array with N >= 3, got shape {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or not np.issubdtype(F.dtype, np.integer):
            raise ReportError(f"F must be an (M, 3) integer array, got shape {F.shape} and dtype {F.dtype}")
        F = F.astype(np.int64)
        if F.min() < 0 or F.max() >= len(V):
            raise ReportError(f"F indices must lie in [0, {len(V) - 1}]")
        if len(V) > MAX_MESH_VERTICES:
            raise ReportError(f"{len(V)} vertices is too many for an interactive view (at most {MAX_MESH_VERTICES})")
        for name, a in (("scalars", scalars), ("rgb", rgb)):
            if a is not None and len(a) not in (len(V), len(F)):
                raise ReportError(f"{name} must have one value per vertex ({len(V)}) or per face ({len(F)}), "
                                  f"got {len(a)}")
        if scalars is not None:
            scalars = np.asarray(scalars, dtype=np.float64).reshape(-1)
        if rgb is not None:
            rgb = np.asarray(rgb)
            if rgb.ndim != 2 or rgb.shape[1] != 3:
                raise ReportError(f"rgb must be (N, 3) or (M, 3), got shape {rgb.shape}")
            if rgb.dtype != np.uint8:
                rgb = (np.clip(np.asarray(rgb, dtype=np.float64), 0, 1) * 255).astype(np.uint8)
        if uv is not None:
            uv = np.asarray(uv, dtype=np.float64)
            if uv.shape != (len(V), 2):
                raise ReportError(f"uv must be (N, 2) with N = {len(V)}, got shape {uv.shape}")
        if texture is not None and not isinstance(texture, np.ndarray):
            from PIL import Image

            texture = np.asarray(Image.open(io.BytesIO(png_bytes(texture))).convert("RGB"))
        if (uv is None) != (texture is None) and scalars is None and rgb is None:
            raise ReportError("a textured view needs both uv and texture")
        if points is not None:
            points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if lines is not None:
            lines = np.asarray(lines, dtype=np.int64).reshape(-1, 2)
        bid = self._next_id()
        notes = []
        if caption:
            notes.append(_inline_markup(caption))
        static = not _have_vtkjs()
        data, info = _scene_zip(V, F, scalars=scalars, uv=uv, texture=texture, rgb=rgb, cmap=cmap, clim=clim,
                                log=log, points=points, lines=lines, background=(0.97, 0.97, 0.98), static=static)
        bar = ""
        if "clim" in info:
            lo, hi = info["clim"]
            notes.append(f"colour: {_esc(scalar_label or 'value')} from {_esc(_format_value(lo))} to "
                         f"{_esc(_format_value(hi))} ({_esc(cmap)}{', log scale' if log else ''})")
            from .scene import _colorbar_html

            bar = _colorbar_html(cmap, float(lo), float(hi), log=log, label=scalar_label or "value")
        if static:
            logger.warning("trame-vtk is not installed: the 3D view %r is a static picture", heading)
            notes.append("static picture: install trame-vtk for an interactive view")
            out = (f'<figure><img alt="{_esc(heading or "3D view")}" src="data:image/png;base64,'
                   f'{base64.b64encode(data).decode()}">{bar}<figcaption>{" · ".join(notes)}</figcaption></figure>')
            self._blocks.append(_Block("image", heading, out))
            return self
        k = len(self._scenes)
        self._scenes.append(base64.b64encode(data).decode())
        out = (f'<figure class="view3d"><div class="na-3d" id="{bid}" data-scene="{k}" style="height:{int(height)}px">'
               f"</div>{bar}<figcaption>{' · '.join(notes + ['drag to rotate, scroll to zoom, shift-drag to pan'])}"
               "</figcaption></figure>")
        self._blocks.append(_Block("mesh", heading, out))
        return self

    # -- output ------------------------------------------------------------
    def to_html(self) -> str:
        """The whole page as one string."""
        from .. import __version__

        toc, body = [], []
        open_section = False
        for b in self._blocks:
            if b.kind == "section":
                if open_section:
                    body.append("</section>")
                sid = f"s{len(toc) + 1}"
                toc.append(f'<li><a href="#{sid}">{_esc(b.heading)}</a></li>')
                body.append(f'<section id="{sid}"><h2>{_esc(b.heading)}</h2>{b.html}')
                open_section = True
                continue
            h = f"<h3>{_esc(b.heading)}</h3>" if b.heading else ""
            body.append(f'<div class="block {b.kind}">{h}{b.html}</div>')
        if open_section:
            body.append("</section>")
        head = []
        if self.command:
            head.append(f'<p class="cmd"><span>command</span><code>{_esc(self.command)}</code></p>')
        if self.parameters:
            rows = "".join(f"<tr><th scope='row'>{_esc(k)}</th><td>{_esc(_format_value(v))}</td></tr>"
                           for k, v in self.parameters.items())
            head.append(f'<details open><summary>parameters</summary><table class="params">{rows}</table></details>')
        when = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        viewer = ""
        if self._scenes:
            scenes = json.dumps(self._scenes)
            viewer = (
                "<script>window.global = window.global || {};\n"
                f"window.__naScenes = {scenes};\n"
                "window.__naContext = function () {\n"
                "  window.__naContextName = 'na' + (window.__naContexts = (window.__naContexts || 0) + 1);\n"
                "  return window.__naContextName;\n"
                "};\n"
                "window.loadDataSet = function () {\n"
                "  if (window.__naLoaded) return; window.__naLoaded = true;\n"
                "  document.querySelectorAll('.na-3d').forEach(function (el) {\n"
                "    var s = window.__naScenes[Number(el.dataset.scene)];\n"
                "    try { window.OfflineLocalView.load(el, { base64Str: s }); el.dataset.loaded = '1'; }\n"
                "    catch (e) { el.dataset.loaded = 'error'; el.textContent = '3D view failed: ' + e; throw e; }\n"
                "  });\n"
                "};\n</script>\n"
                f'<script type="module">{_viewer_script()}</script>'
            )
        return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{_esc(self.title)}</title>
<style>{_CSS}</style></head>
<body><header><h1>{_esc(self.title)}</h1>{''.join(head)}
{f'<nav><ol>{"".join(toc)}</ol></nav>' if len(toc) > 1 else ''}</header>
<main>{''.join(body)}</main>
<footer>neuralatlas {_esc(__version__)} · {when} · self-contained page: nothing is fetched from the network</footer>
{viewer}
</body></html>
"""

    def write(self, directory: str | os.PathLike) -> Path:
        """Write ``directory/report.html`` atomically (temporary file, then rename) and return its path."""
        path = Path(directory) / REPORT_FILENAME
        text = self.to_html()
        with atomic_path(path) as tmp:
            tmp.write_text(text, encoding="utf-8")
        logger.info("wrote %s (%.1f MB)", path, len(text) / 1e6)
        return path


_CSS = """
:root { --fg: #1d1f24; --muted: #61656f; --line: #d9dbe1; --bg: #fafafb; --accent: #b3261e; }
* { box-sizing: border-box; }
body { margin: 0; font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: var(--fg);
       background: var(--bg); }
header, main, footer { max-width: 1200px; margin: 0 auto; padding: 0 24px; }
header { padding-top: 20px; }
h1 { font-size: 26px; margin: 8px 0 12px; }
h2 { font-size: 21px; margin: 34px 0 8px; padding-bottom: 4px; border-bottom: 2px solid var(--line); }
h3 { font-size: 16px; margin: 20px 0 6px; }
p.cmd { display: flex; gap: 10px; align-items: baseline; margin: 6px 0; }
p.cmd span { color: var(--muted); font-size: 13px; }
code, pre { font: 13px/1.4 ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; background: #eef0f3;
            border-radius: 4px; padding: 1px 5px; }
pre { padding: 10px; overflow-x: auto; }
p.cmd code { white-space: pre-wrap; word-break: break-all; }
details summary { cursor: pointer; color: var(--muted); font-size: 13px; }
nav ol { margin: 6px 0 0; padding-left: 22px; columns: 2; }
nav a { color: var(--fg); }
table { border-collapse: collapse; margin: 6px 0; font-size: 14px; background: white; }
th, td { border: 1px solid var(--line); padding: 4px 10px; }
thead th { background: #f0f1f4; text-align: center; }
tbody th { text-align: left; font-weight: 600; background: #f7f7f9; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.params td { font-family: ui-monospace, monospace; font-size: 13px; }
.note, figcaption { color: var(--muted); font-size: 13px; margin: 4px 0; }
figure { margin: 8px 0; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); background: white; }
.na-3d { position: relative; width: 100%; border: 1px solid var(--line); background: #f7f7f9; overflow: hidden; }
footer { color: var(--muted); font-size: 12px; padding: 30px 24px 20px; }
"""
