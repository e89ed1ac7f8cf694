"""The container of every neuralatlas result: one ``.npz`` file, no pickles.

A file holds named numpy arrays plus one JSON document under the key
``__meta__`` (stored as uint8 bytes). The JSON always has

* ``format``: ``"neuralatlas"``
* ``kind``: what the file is (``"prepared_surface"``, ...)
* ``version``: the kind's format version (an integer)
* ``arrays``: for every array, its shape, dtype and a one-line description
* ``written``: when and by which neuralatlas version the file was written
  (``{"at": ISO 8601 UTC, "by": "neuralatlas X.Y.Z"}``; absent in files of older versions)

so a file can be understood with nothing but numpy and a JSON reader::

    z = np.load(path, allow_pickle=False)
    meta = json.loads(bytes(z["__meta__"]).decode())

Files are written to a temporary file next to the target and renamed, so
a crash never leaves a half-written result.
"""
from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import FormatError

__all__ = ["MAGIC", "write_npz", "read_npz", "validate_meta", "atomic_path", "read_meta"]

MAGIC = "neuralatlas"


class atomic_path:
    """Context manager yielding a temporary path that replaces ``path`` on success.

    >>> with atomic_path("out.png") as tmp:  # doctest: +SKIP
    ...     write_something(tmp)
    """

    def __init__(self, path: str | Path, suffix: str | None = None):
        self.path = Path(path)
        self.suffix = suffix if suffix is not None else self.path.suffix

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=self.suffix + ".tmp")
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self.tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; results are ordinary files
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def write_npz(path: str | Path, *, kind: str, version: int, arrays: Mapping[str, np.ndarray],
              descriptions: Mapping[str, str], meta: Mapping[str, Any]) -> Path:
    """Write arrays and JSON metadata atomically to ``path``.

    Every array must have a description; arrays of dtype object are refused.
    """
    path = Path(path)
    described = {}
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.dtype == object:
            raise TypeError(f"array {name!r} has dtype object; refusing to pickle")
        if name not in descriptions:
            raise KeyError(f"array {name!r} has no description")
        described[name] = {"shape": list(a.shape), "dtype": str(a.dtype), "description": descriptions[name]}
    doc = {"format": MAGIC, "kind": kind, "version": int(version), "arrays": described, **meta,
           "written": _written_stamp()}
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["__meta__"] = np.frombuffer(json.dumps(doc, indent=1, default=_json_default).encode(), dtype=np.uint8)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **payload)
    return path


def _written_stamp() -> dict:
    import datetime as _dt

    from .. import __version__

    return {"at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "by": f"neuralatlas {__version__}"}


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_meta(path: str | Path) -> dict:
    """Only the JSON metadata of a neuralatlas file."""
    return read_npz(path)[1]


def validate_meta(meta: Any, arrays: Mapping[str, np.ndarray], *, where: str = "") -> dict:
    """Check the metadata schema of a neuralatlas file; returns ``meta``.

    ``format`` is ``"neuralatlas"``; ``kind`` a non-empty string; ``version`` a non-negative integer;
    ``arrays`` an object mapping every stored array's name to ``{"shape": [int ≥ 0, ...], "dtype": str,
    "description": str}`` matching the stored array; optional ``provenance`` and ``config`` are objects.

    Raises
    ------
    FormatError
        The first violation, in one line (``where`` prefixed).
    """
    pre = f"{where}: " if where else ""
    if not isinstance(meta, dict) or meta.get("format") != MAGIC:
        raise FormatError(f"{pre}not a neuralatlas file")

    def bad(what: str) -> FormatError:
        return FormatError(f"{pre}corrupted file (metadata: {what})")

    kind = meta.get("kind")
    if not isinstance(kind, str) or not kind:
        raise bad("'kind' must be a non-empty string")
    version = meta.get("version")
    if not _is_int(version) or version < 0:
        raise bad(f"'version' must be a non-negative integer, got {_short(version)}")
    specs = meta.get("arrays")
    if not isinstance(specs, dict):
        raise bad(f"'arrays' must be an object, got {type(specs).__name__ if specs is not None else 'nothing'}")
    for name, spec in specs.items():
        if not isinstance(spec, dict):
            raise bad(f"the spec of array {_short(name)} must be an object")
        shape, dtype, desc = spec.get("shape"), spec.get("dtype"), spec.get("description", "")
        if not isinstance(shape, list) or not all(_is_int(d) and d >= 0 for d in shape):
            raise bad(f"array {_short(name)} has no valid 'shape' (a list of non-negative integers)")
        if not isinstance(dtype, str):
            raise bad(f"array {_short(name)} has no valid 'dtype' (a string)")
        if not isinstance(desc, str):
            raise bad(f"the 'description' of array {_short(name)} must be a string")
        if name not in arrays:
            raise FormatError(f"{pre}corrupted file (array {name!r} missing)")
        a = arrays[name]
        if list(a.shape) != shape or str(a.dtype) != dtype:
            raise FormatError(f"{pre}corrupted file (array {name!r} does not match its metadata)")
    extra = [k for k in arrays if k not in specs]
    if extra:
        raise FormatError(f"{pre}corrupted file (array {_short(extra[0])} is not described in the metadata)")
    for key in ("provenance", "config"):
        if key in meta and meta[key] is not None and not isinstance(meta[key], dict):
            raise bad(f"{key!r} must be an object")
    return meta


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def read_npz(path: str | Path, *, kind: str | None = None, max_version: int | None = None
             ) -> tuple[dict[str, np.ndarray], dict]:
    """Read and validate a neuralatlas file.

    Returns ``(arrays, meta)``: name → array, and the JSON metadata checked by :func:`validate_meta`.

    Raises
    ------
    FormatError
        Missing file or a directory, not a zip/npz, no metadata, metadata that is not JSON or breaks
        the schema, another tool's file, wrong kind, a newer format version, or arrays that do not
        match the metadata. Always one line naming the file.
    """
    path = Path(path)
    if path.is_dir():
        raise FormatError(f"{path}: is a directory, expected a neuralatlas .npz file")
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    try:
        if not zipfile.is_zipfile(path):
            raise FormatError(f"{path}: not a neuralatlas file (not an .npz archive)")
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise FormatError(f"{path}: not a neuralatlas file (no metadata)")
            raw = z["__meta__"]
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise FormatError(f"{path}: corrupted file (metadata is not a byte string)")
            meta = json.loads(raw.tobytes().decode("utf-8"))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
    except FormatError:
        raise
    except RecursionError:
        raise FormatError(f"{path}: corrupted file (metadata nested too deeply)") from None
    except Exception as exc:
        raise FormatError(f"{path}: corrupted file ({exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    validate_meta(meta, arrays, where=str(path))
    if kind is not None and meta["kind"] != kind:
        raise FormatError(f"{path}: is a {meta['kind']!r} file, expected {kind!r}")
    if max_version is not None and meta["version"] > max_version:
        raise FormatError(f"{path}: format version {meta['version']} is newer than this neuralatlas "
                          f"(reads up to {max_version}); upgrade neuralatlas")
    return arrays, meta
