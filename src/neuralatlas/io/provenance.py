"""Checking files against what they claim: content digests and provenance paths.

* :func:`arrays_sha256` is the digest of a set of named arrays (names, dtypes,
  shapes and bytes), e.g. of the prepared surface a checkpoint was made for;
* :func:`resolve_input` returns the input path recorded in a result's
  ``provenance`` only when the file there still has the recorded SHA-256.

A path found inside a file is data written by whoever made the file: it is
never opened unless its bytes are the ones the file claims.
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import NeuralAtlasError

__all__ = ["arrays_sha256", "resolve_input", "ProvenanceError"]


class ProvenanceError(NeuralAtlasError):
    """A path recorded in a file is missing or its content is not the one recorded."""


def arrays_sha256(arrays: Mapping[str, np.ndarray], names=None) -> str:
    """Hex SHA-256 of named arrays (each array's name, dtype, shape and C-order bytes, sorted by name).

    names : the keys to include (default: all). Missing keys are an error (KeyError).
    """
    h = hashlib.sha256()
    for name in sorted(arrays if names is None else names):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def resolve_input(meta: Mapping, *, key: str = "input", sha_key: str = "sha256", what: str = "input mesh",
                  option: str = "--mesh", source: str = "") -> Path:
    """The file recorded as ``meta['provenance'][key]``, if its SHA-256 is ``meta['provenance'][sha_key]``.

    Parameters
    ----------
    meta : a result's metadata (with a ``provenance`` dict).
    key, sha_key : the provenance entries holding the path and its hex SHA-256.
    what, option : words for the error message ("pass it with --mesh").
    source : the result file's name, prefixed to error messages.

    Returns
    -------
    Path : the resolved (absolute) path.

    Raises
    ------
    ProvenanceError
        No path or no digest recorded, no file at the path, or a file whose digest differs.
    """
    from ..geometry.io import file_sha256

    where = f"{source}: " if source else ""
    prov = meta.get("provenance") if isinstance(meta, Mapping) else None
    if not isinstance(prov, Mapping):
        raise ProvenanceError(f"{where}the file records no provenance for its {what}; pass it with {option}")
    path, digest = prov.get(key), prov.get(sha_key)
    if not isinstance(path, str) or not path:
        raise ProvenanceError(f"{where}the file records no path for its {what}; pass it with {option}")
    if not isinstance(digest, str) or len(digest) != 64:
        raise ProvenanceError(f"{where}the file records no SHA-256 for its {what} ({path!r}), so the path "
                              f"cannot be trusted; pass the {what} with {option}")
    p = Path(path)
    if not p.is_absolute():
        raise ProvenanceError(f"{where}the recorded {what} path {path!r} is relative; pass the {what} with {option}")
    if not p.is_file():
        raise ProvenanceError(f"{where}the {what} is no longer at {path!r}; pass it with {option}")
    try:
        actual = file_sha256(p)
    except OSError as exc:
        raise ProvenanceError(f"{where}cannot read the recorded {what} {path!r} ({exc.strerror}); "
                              f"pass it with {option}") from None
    if actual != digest.lower():
        raise ProvenanceError(f"{where}the file at {path!r} is not the {what} this result was made from "
                              f"(SHA-256 differs); pass the right one with {option}")
    return p

