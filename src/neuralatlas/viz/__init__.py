"""Visualisation helpers (previews of parameterisations)."""
from __future__ import annotations

from neuralatlas.viz.preview import render_parameterization_preview

__all__ = ["render_parameterization_preview"]
