"""File formats: the self-describing ``.npz`` container shared by all results."""
from __future__ import annotations

from .npzfile import atomic_path, read_meta, read_npz, write_npz

__all__ = ["atomic_path", "read_meta", "read_npz", "write_npz"]
