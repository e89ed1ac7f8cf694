"""The ``neuralatlas`` command line: a thin layer over the Python API."""
from __future__ import annotations

from .main import main

__all__ = ["main"]
