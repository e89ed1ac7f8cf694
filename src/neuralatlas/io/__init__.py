"""File formats: the self-describing ``.npz`` container shared by all results."""
from __future__ import annotations

from .npzfile import atomic_path, read_meta, read_npz, write_npz
from .provenance import ProvenanceError, arrays_sha256, resolve_input

__all__ = ["atomic_path", "read_meta", "read_npz", "write_npz", "ProvenanceError", "arrays_sha256", "resolve_input"]
