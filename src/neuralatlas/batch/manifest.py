"""Manifests: which meshes a batch processes (a folder, a glob, or a CSV / JSON-lines table).

A table has one row per shape with the columns ``mesh`` (required; relative
paths are relative to the table's folder), ``name`` (default: the file's stem),
``keypoints`` (ordered keypoints: the shape is cut through them, and they
constrain its maps), ``texture`` (an image for a mesh with UVs) and ``target``
(the name of another shape this one is mapped onto). Everything is checked
here, before any work: files exist, names are unique, targets are names.
"""
from __future__ import annotations

import csv
import glob as _glob
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from ..errors import NeuralAtlasError
from ..geometry.io import SUPPORTED_EXTENSIONS

__all__ = ["ManifestError", "Item", "Manifest", "read_manifest", "COLUMNS"]

COLUMNS = ("mesh", "name", "keypoints", "texture", "target")


class ManifestError(NeuralAtlasError):
    """The manifest cannot be read, names a missing file, or is inconsistent."""


@dataclass(frozen=True)
class Item:
    """One shape of a batch: ``mesh`` (absolute path) and its optional per-row files."""

    name: str
    mesh: str
    keypoints: Optional[str] = None
    texture: Optional[str] = None
    target: Optional[str] = None


@dataclass(frozen=True)
class Manifest:
    """The shapes of a batch (``items``, in order) and the ``pairs`` (source name, target name) to map."""

    items: tuple[Item, ...]
    pairs: tuple[tuple[str, str], ...] = ()
    source: str = ""
    names: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "names", {it.name: it for it in self.items})

    def __len__(self) -> int:
        return len(self.items)

    def item(self, name: str) -> Item:
        return self.names[name]


def _is_mesh(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in SUPPORTED_EXTENSIONS


def _rows_from_table(path: Path) -> list[dict]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: cannot read the manifest ({exc.__class__.__name__})") from None
    rows = []
    if path.suffix.lower() == ".csv":
        reader = csv.DictReader(line for line in text.splitlines() if line.strip() and not line.startswith("#"))
        if reader.fieldnames is None or "mesh" not in [c.strip() for c in reader.fieldnames]:
            raise ManifestError(f"{path}: a CSV manifest needs a header with a 'mesh' column")
        for ln, r in enumerate(reader, start=2):
            if None in r:
                raise ManifestError(f"{path}:{ln}: more cells than header columns")
            rows.append((ln, {k.strip(): (v or "").strip() for k, v in r.items()}))
    else:  # JSON lines
        for ln, line in enumerate(text.splitlines(), start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                r = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ManifestError(f"{path}:{ln}: not a JSON object ({exc.msg})") from None
            if not isinstance(r, dict):
                raise ManifestError(f"{path}:{ln}: each line must be a JSON object")
            rows.append((ln, {k: ("" if v is None else str(v)) for k, v in r.items()}))
    out = []
    for ln, r in rows:
        bad = sorted(set(r) - set(COLUMNS))
        if bad:
            raise ManifestError(f"{path}:{ln}: unknown column {bad[0]!r}; columns are {', '.join(COLUMNS)}")
        if not r.get("mesh"):
            raise ManifestError(f"{path}:{ln}: the row has no mesh")
        out.append((ln, r))
    return out


def _resolve(base: Path, value: str, where: str, what: str) -> str:
    p = Path(value).expanduser()
    p = p if p.is_absolute() else base / p
    if not p.is_file():
        raise ManifestError(f"{where}: no such {what} file {value!r}")
    return str(p.resolve())


def read_manifest(source: str | Path, *, template: Optional[str] = None,
                  pairs: Sequence[tuple[str, str]] = ()) -> Manifest:
    """Read and check a manifest.

    ``source``: a folder (its mesh files, sorted), a glob pattern (``data/*.obj``) or a
    ``.csv`` / ``.jsonl`` table (see the module docstring). ``template``: map every other
    shape onto this one (a name of the manifest). ``pairs``: more (source, target) names.

    Raises ManifestError (one line) for anything that would make the batch fail later.
    """
    src = str(source)
    p = Path(src).expanduser()
    rows: list[tuple[str, dict]] = []
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if _is_mesh(q))
        if not files:
            raise ManifestError(f"{src}: no mesh files ({', '.join(SUPPORTED_EXTENSIONS)}) in the folder")
        rows = [(str(q), {"mesh": str(q.resolve())}) for q in files]
        base = p
    elif p.is_file() and p.suffix.lower() in (".csv", ".jsonl", ".ndjson"):
        base = p.parent
        rows = [(f"{src}:{ln}", r) for ln, r in _rows_from_table(p)]
        if not rows:
            raise ManifestError(f"{src}: the manifest has no rows")
    elif p.is_file() and p.suffix.lower() in SUPPORTED_EXTENSIONS:
        base, rows = p.parent, [(src, {"mesh": str(p.resolve())})]
    elif any(c in src for c in "*?["):
        files = sorted(Path(q) for q in _glob.glob(str(p), recursive=True) if _is_mesh(Path(q)))
        if not files:
            raise ManifestError(f"{src}: the pattern matches no mesh files")
        base, rows = Path.cwd(), [(str(q), {"mesh": str(q.resolve())}) for q in files]
    elif p.exists():
        raise ManifestError(f"{src}: not a folder, a glob, a mesh or a .csv/.jsonl manifest")
    else:
        raise ManifestError(f"{src}: no such manifest, folder or pattern")

    items, seen = [], {}
    for where, r in rows:
        mesh = _resolve(base, r["mesh"], where, "mesh")
        if Path(mesh).suffix.lower() not in SUPPORTED_EXTENSIONS:
            raise ManifestError(f"{where}: {r['mesh']!r} is not a mesh file ({', '.join(SUPPORTED_EXTENSIONS)})")
        name = r.get("name") or Path(mesh).stem
        if name in seen:
            raise ManifestError(f"{where}: the name {name!r} is used twice (also {seen[name]}); add a name column")
        seen[name] = where
        kp = _resolve(base, r["keypoints"], where, "keypoints") if r.get("keypoints") else None
        tex = _resolve(base, r["texture"], where, "texture") if r.get("texture") else None
        items.append(Item(name=name, mesh=mesh, keypoints=kp, texture=tex, target=r.get("target") or None))
    names = {it.name for it in items}
    all_pairs = [(it.name, it.target) for it in items if it.target]
    if template is not None:
        if template not in names:
            raise ManifestError(f"--template {template!r} is not a shape of the manifest "
                                f"({', '.join(sorted(names)[:5])}{', …' if len(names) > 5 else ''})")
        all_pairs += [(it.name, template) for it in items if it.name != template]
    all_pairs += [tuple(q) for q in pairs]
    uniq = []
    for a, b in all_pairs:
        for n in (a, b):
            if n not in names:
                raise ManifestError(f"map pair {a!r} → {b!r}: {n!r} is not a shape of the manifest")
        if a == b:
            raise ManifestError(f"map pair {a!r} → {b!r}: a shape cannot be mapped onto itself")
        if (a, b) not in uniq:
            uniq.append((a, b))
    by_name = {it.name: it for it in items}
    for a, b in uniq:  # keypoints constrain a map only when both shapes have them
        ka, kb = by_name[a].keypoints, by_name[b].keypoints
        if (ka is None) != (kb is None):
            raise ManifestError(f"map pair {a!r} → {b!r}: {a if ka is None else b!r} has no keypoints "
                                "(give both or neither)")
    return Manifest(items=tuple(items), pairs=tuple(uniq), source=src)
