"""The container of every neuralatlas result: one ``.npz`` file, no pickles.

A file holds named numpy arrays plus one JSON document under the key
``__meta__`` (stored as uint8 bytes). The JSON always has

* ``format``: ``"neuralatlas"``
* ``kind``: what the file is (``"prepared_surface"``, ...)
* ``version``: the kind's format version (an integer)
* ``arrays``: for every array, its shape, dtype and a one-line description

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

__all__ = ["MAGIC", "write_npz", "read_npz", "atomic_path", "read_meta"]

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
    doc = {"format": MAGIC, "kind": kind, "version": int(version), "arrays": described, **meta}
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["__meta__"] = np.frombuffer(json.dumps(doc, indent=1, default=_json_default).encode(), dtype=np.uint8)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **payload)
    return path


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


def read_npz(path: str | Path, *, kind: str | None = None, max_version: int | None = None
             ) -> tuple[dict[str, np.ndarray], dict]:
    """Read and validate a neuralatlas file.

    Raises
    ------
    FormatError
        Missing file, not a zip/npz, no metadata, another tool's file, wrong
        kind, a newer format version, or arrays that do not match the metadata.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FormatError(f"{path}: not a neuralatlas file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise FormatError(f"{path}: not a neuralatlas file (no metadata)")
            meta = json.loads(bytes(z["__meta__"]).decode("utf-8"))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
    except FormatError:
        raise
    except Exception as exc:
        raise FormatError(f"{path}: corrupted file ({exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    if not isinstance(meta, dict) or meta.get("format") != MAGIC:
        raise FormatError(f"{path}: not a neuralatlas file")
    if kind is not None and meta.get("kind") != kind:
        raise FormatError(f"{path}: is a {meta.get('kind')!r} file, expected {kind!r}")
    if max_version is not None and int(meta.get("version", 0)) > max_version:
        raise FormatError(f"{path}: format version {meta.get('version')} is newer than this neuralatlas "
                          f"(reads up to {max_version}); upgrade neuralatlas")
    for name, spec in meta.get("arrays", {}).items():
        if name not in arrays:
            raise FormatError(f"{path}: corrupted file (array {name!r} missing)")
        if list(arrays[name].shape) != list(spec["shape"]) or str(arrays[name].dtype) != spec["dtype"]:
            raise FormatError(f"{path}: corrupted file (array {name!r} does not match its metadata)")
    return arrays, meta
