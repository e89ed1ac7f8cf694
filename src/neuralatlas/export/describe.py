"""What a result file is: :func:`describe` (a JSON-ready dict) and :func:`format_description` (text).

Only the JSON metadata and the ``.npy`` headers inside the ``.npz`` are read (no array data, no
network is built), so describing a large file is instant. A collection folder is described by
its ``collection.npz`` plus the list of the files beside it.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..io.npzfile import MAGIC

__all__ = ["KINDS", "describe", "format_description"]

KINDS = {
    "prepared_surface": "a prepared surface: the mesh cut to a disk, normalised, bijectively mapped onto the domain "
                        "(neuralatlas prepare)",
    "neural_surface_map": "a neural surface map φ: domain → surface overfit to a prepared surface (neuralatlas fit)",
    "neural_parameterization": "a neural parameterisation: a planar map h giving the surface low-distortion UVs "
                               "(neuralatlas parametrize)",
    "surface_map_pair": "a surface-to-surface map f: S → T with f ∘ φ = ψ ∘ H, its two surface maps and keypoints "
                        "(neuralatlas map)",
    "surface_collection": "a collection of surfaces in correspondence through a common domain (neuralatlas collection)",
    "surface_atlas": "a learned atlas: a shared domain with a parametrisation φᵢ (and chart ψᵢ) per shape "
                     "(neuralatlas atlas)",
    "implicit_surface": "a textured neural implicit surface: SDF, chart classifier and UV networks "
                        "(neuralatlas implicit)",
    "correspondence": "a dense correspondence: every source vertex → a target face and barycentrics "
                      "(neuralatlas transfer --dense)",
    "fit_checkpoint": "a checkpoint of a running fit (neuralatlas fit --checkpoint), to resume it",
}


def _headers(zf: zipfile.ZipFile) -> dict:
    """name → (shape, dtype) from each ``.npy`` header (reads a few bytes of every member)."""
    out = {}
    for info in zf.infolist():
        if not info.filename.endswith(".npy"):
            continue
        with zf.open(info) as f:
            major, _ = np.lib.format.read_magic(f)
            shape, _, dtype = (np.lib.format.read_array_header_1_0(f) if major == 1
                               else np.lib.format.read_array_header_2_0(f))
        out[info.filename[:-4]] = (list(shape), str(dtype))
    return out


def _read(path: Path) -> tuple[dict, dict]:
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FormatError(f"{path}: not a neuralatlas file (not an .npz archive)")
    try:
        with zipfile.ZipFile(path) as zf:
            if "__meta__.npy" not in zf.namelist():
                raise FormatError(f"{path}: not a neuralatlas file (no metadata)")
            with zf.open("__meta__.npy") as f:
                meta = json.loads(bytes(np.lib.format.read_array(f, allow_pickle=False)).decode("utf-8"))
            headers = _headers(zf)
    except FormatError:
        raise
    except Exception as exc:
        raise FormatError(f"{path}: corrupted file ({exc.__class__.__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != MAGIC:
        raise FormatError(f"{path}: not a neuralatlas file")
    return meta, headers


def _first(*values):
    for v in values:
        if v not in (None, "", {}, []):
            return v
    return None


def _provenance(meta: dict) -> dict:
    """The file's provenance, or the one of the surface(s) it embeds."""
    p = dict(meta.get("provenance") or {})
    for key in ("surface", "src", "tgt"):
        sub = meta.get(key) or {}
        for sp in (sub.get("provenance") or {}, (sub.get("surface") or {}).get("provenance") or {}):
            if sp.get("input"):
                p.setdefault(f"{key}_input" if key != "surface" else "input", sp.get("input"))
            if sp.get("tool_version"):
                p.setdefault("tool_version", sp.get("tool_version"))
    if meta.get("map_provenance"):
        p.setdefault("map", meta["map_provenance"])
    for i, sh in enumerate(meta.get("shapes") or []):
        sp = (sh.get("surface") or {}).get("provenance") if isinstance(sh, dict) else None
        if sp:
            p.setdefault("inputs", []).append(sp.get("input"))
            p.setdefault("tool_version", sp.get("tool_version"))
    return {k: v for k, v in p.items() if v not in (None, "", [], {})}


def _config(meta: dict):
    return _first(meta.get("config"), (meta.get("fit") or {}).get("config"))


def _metrics(meta: dict):
    return _first(meta.get("metrics"), meta.get("summary"))


def describe(path: str | Path) -> dict:
    """Everything a result file says about itself, without loading its arrays.

    Returns ``{"path", "kind", "format_version", "what", "command", "neuralatlas_version", "created",
    "config", "metrics", "provenance", "history_steps", "arrays": [{"name", "shape", "dtype",
    "description"}]}``; for a folder (a collection output) also ``"members"`` (every file in it, with
    the kind of each neuralatlas file). Raises :class:`~neuralatlas.errors.FormatError` for anything else.
    """
    path = Path(path)
    if path.is_dir():
        from ..maps.collection import FILE_NAME

        main = path / FILE_NAME
        if not main.is_file():
            raise FormatError(f"{path}: a folder without {FILE_NAME} (not a collection output)")
        doc = describe(main)
        members = []
        for p in sorted(path.iterdir()):
            if p.name.startswith(".") or not p.is_file():
                continue
            m = {"name": p.name, "bytes": p.stat().st_size}
            if p.suffix == ".npz" and p != main:
                try:
                    m["kind"] = _read(p)[0].get("kind")
                except FormatError:
                    m["kind"] = None
            elif p == main:
                m["kind"] = doc["kind"]
            members.append(m)
        doc["path"], doc["members"] = str(path), members
        return doc
    meta, headers = _read(path)
    kind = meta.get("kind")
    prov = _provenance(meta)
    written = meta.get("written") if isinstance(meta.get("written"), dict) else {}
    arrays = []
    for name, spec in (meta.get("arrays") or {}).items():
        shape, dtype = headers.get(name, (spec.get("shape"), spec.get("dtype")))
        if name not in headers or shape != list(spec.get("shape", [])) or dtype != spec.get("dtype"):
            raise FormatError(f"{path}: corrupted file (array {name!r} missing or not matching its metadata)")
        arrays.append({"name": name, "shape": shape, "dtype": dtype, "description": spec.get("description", "")})
    doc = {
        "path": str(path), "kind": kind, "format_version": meta.get("version"),
        "what": KINDS.get(kind, f"a neuralatlas {kind!r} file"),
        "command": _first(meta.get("command"), prov.get("command"), (meta.get("provenance") or {}).get("command")),
        "neuralatlas_version": _first(prov.get("tool_version"), prov.get("neuralatlas"),
                                      str(written.get("by") or "").removeprefix("neuralatlas ") or None),
        "created": _first(prov.get("created"), written.get("at")),
        "config": _config(meta), "metrics": _metrics(meta), "provenance": prov,
        "history_steps": len(meta["history"]) if isinstance(meta.get("history"), list) else None,
        "arrays": arrays,
    }
    if kind == "surface_collection":
        doc["shapes"] = meta.get("names") or [f"shape{i}" for i in range(int(meta.get("n_shapes", 0)))]
    return doc


def _flat(d, prefix: str = "", depth: int = 0) -> list[tuple[str, object]]:
    out = []
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and depth < 2:
            out += _flat(v, key + ".", depth + 1)
        else:
            out.append((key, v))
    return out


def _value(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    s = json.dumps(v, default=str) if isinstance(v, (list, dict)) else str(v)
    return s if len(s) <= 100 else s[:97] + "..."


def format_description(doc: dict) -> str:
    """The text that ``neuralatlas info FILE`` prints for :func:`describe`'s dict."""
    lines = [f"{doc['path']}: neuralatlas {doc['kind']} (format version {doc['format_version']})",
             f"  {doc['what']}"]
    for label, key in (("command", "command"), ("made by", "neuralatlas_version"), ("created", "created")):
        v = doc.get(key)
        lines.append(f"  {label:10s} {v if v else 'not recorded'}" if key != "neuralatlas_version" else
                     f"  {label:10s} {'neuralatlas ' + str(v) if v else 'not recorded'}")
    if doc.get("shapes"):
        lines.append(f"  shapes     {', '.join(map(str, doc['shapes']))}")
    for title, key in (("config", "config"), ("metrics", "metrics"), ("provenance", "provenance")):
        items = _flat(doc.get(key))
        if items:
            lines.append(f"{title}:")
            lines += [f"  {k:38s} {_value(v)}" for k, v in items]
    if doc.get("history_steps"):
        lines.append(f"history: {doc['history_steps']} entries")
    lines.append(f"arrays ({len(doc['arrays'])}):")
    arrays = doc["arrays"]
    shown = arrays if len(arrays) <= 40 else arrays[:40]
    for a in shown:
        shape = "×".join(map(str, a["shape"])) or "scalar"
        lines.append(f"  {a['name']:32s} {shape:>14s} {a['dtype']:8s} {a['description']}")
    if len(arrays) > len(shown):
        lines.append(f"  … and {len(arrays) - len(shown)} more (--json lists all)")
    if doc.get("members"):
        lines.append(f"members ({len(doc['members'])}):")
        lines += [f"  {m['name']:32s} {m['bytes']:>12d} B  {m.get('kind') or ''}" for m in doc["members"]]
    return "\n".join(lines)
