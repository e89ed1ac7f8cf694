"""The summary page of a batch: one self-contained HTML file linking every result."""
from __future__ import annotations

import html
import os
import time
from pathlib import Path
from typing import Optional

__all__ = ["write_summary", "KEY_METRICS"]

# the figures shown per job kind (all metrics stay in results.jsonl)
KEY_METRICS = {
    "prepare": ("vertices", "faces", "genus", "uv_sym_dirichlet_median", "uv_flipped_triangles"),
    "fit": ("mean_error_rel", "p95_error_rel", "normal_error_deg_mean", "chamfer_rel", "iterations"),
    "parametrize": ("d_iso_median", "d_conf_median", "flipped_triangles", "slim_free.d_iso_median"),
    "implicit": ("sdf_surface_error_rel", "chamfer_rel", "chart_accuracy", "uv_mae"),
    "map": ("d_iso_median", "flipped_fraction", "keypoint_error_rel", "coverage"),
}

_CSS = """body{font:14px/1.45 system-ui,sans-serif;margin:24px auto;max-width:1200px;padding:0 20px;color:#1d1f24}
table{border-collapse:collapse;width:100%}th,td{border-bottom:1px solid #d9dbe1;padding:4px 8px;text-align:left;
vertical-align:top}td.num{text-align:right;font-variant-numeric:tabular-nums}tr.failed td,tr.skipped td{background:#fdecea}
tr.interrupted td,tr.not_run td{background:#fff7e0}code{background:#eef0f3;padding:1px 4px;border-radius:3px}
.counts span{margin-right:16px}"""


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "–" if v is None else str(v)


def write_summary(result, *, manifest=None, options=None, command: Optional[str] = None) -> Path:
    """Write ``OUT/summary.html`` (atomically) for a :class:`~neuralatlas.batch.runner.BatchResult`."""
    from ..io.npzfile import atomic_path

    out = Path(result.output)
    e = html.escape
    c = result.counts
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>neuralatlas batch: {e(out.name)}</title>"
             f"<style>{_CSS}</style></head><body><h1>neuralatlas batch: {e(str(out))}</h1>"]
    if command:
        parts.append(f"<p><code>{e(command)}</code></p>")
    parts.append("<p class='counts'>" + "".join(f"<span><b>{e(k)}</b> {v}</span>" for k, v in c.items())
                 + f"<span><b>driver seconds</b> {result.seconds:.1f}</span>"
                 + ("<span><b>interrupted</b></span>" if result.interrupted else "") + "</p>")
    if manifest is not None:
        parts.append(f"<p>manifest <code>{e(manifest.source)}</code>: {len(manifest)} shapes, "
                     f"{len(manifest.pairs)} map pairs. Table: <a href='results.jsonl'>results.jsonl</a>. "
                     f"Written {time.strftime('%Y-%m-%d %H:%M:%S %Z')}.</p>")
    if options is not None:
        parts.append(f"<p>options <code>{e(repr(options))}</code></p>")
    for kind in KEY_METRICS:
        rows = [r for r in result.rows if r["kind"] == kind]
        if not rows:
            continue
        cols = KEY_METRICS[kind]
        parts.append(f"<h2>{e(kind)} ({len(rows)})</h2><table><thead><tr><th>shape</th><th>status</th>"
                     "<th>seconds</th>" + "".join(f"<th>{e(k)}</th>" for k in cols) + "<th>result</th></tr></thead><tbody>")
        for r in rows:
            link = "–"
            if r.get("output"):
                rel = os.path.relpath(r["output"], out)
                link = f"<a href='{e(rel)}'>{e(rel)}</a>"
            status = r["status"] + (" (cached)" if r.get("cached") else "")
            cells = "".join(f"<td class='num'>{e(_fmt(r.get('metrics', {}).get(k)))}</td>" for k in cols)
            err = f"<br><small>{e(r['error'])}</small>" if r.get("error") else ""
            parts.append(f"<tr class='{e(r['status'])}'><td>{e(r['name'])}</td><td>{e(status)}{err}</td>"
                         f"<td class='num'>{_fmt(r.get('seconds'))}</td>{cells}<td>{link}</td></tr>")
        parts.append("</tbody></table>")
    parts.append("</body></html>\n")
    path = out / "summary.html"
    with atomic_path(path) as tmp:
        tmp.write_text("".join(parts), encoding="utf-8")
    return path
