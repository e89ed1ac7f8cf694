"""The package's layering: cli → demo/viz → atlas/implicit/maps/batch → prepared → geometry/io → diffgeo.

A module may import from its own layer and the layers below, never from above, at any depth
(lazy imports inside functions count too). ``export`` (meshes users open) and ``errors``,
``device``, ``seeding``, ``data`` are shared helpers that every layer may use. The test
reads every module's ``import`` statements with ``ast`` (nothing is imported).
"""
import ast
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "neuralatlas"

# top-level subpackage or module → the packages it must never import (everything above it)
ABOVE = {
    "demo": {"cli"},
    "viz": {"cli", "demo"},
    "atlas": {"cli", "demo", "viz"},
    "implicit": {"cli", "demo", "viz"},
    "maps": {"cli", "demo", "viz", "atlas", "implicit", "batch"},
    "batch": {"cli", "demo", "viz"},
    "prepared": {"cli", "demo", "viz", "atlas", "implicit", "maps", "batch"},
    "preparation": {"cli", "demo", "viz", "atlas", "implicit", "maps", "batch"},
    "geometry": {"cli", "demo", "viz", "atlas", "implicit", "maps", "batch", "prepared", "preparation", "io"},
    "io": {"cli", "demo", "viz", "atlas", "implicit", "maps", "batch", "prepared", "preparation"},
    "metrics": {"cli", "demo", "viz", "atlas", "implicit", "maps", "batch", "prepared", "preparation"},
    "diffgeo": {"cli", "demo", "viz", "atlas", "implicit", "maps", "batch", "prepared", "preparation", "geometry",
                "io", "export"},
}


def imported_packages(path: Path) -> dict[str, int]:
    """Top-level neuralatlas packages a module imports (relative or absolute, at any depth) → first line."""
    rel = path.relative_to(SRC)
    here = list(rel.parts[:-1])                                # the module's package, relative to neuralatlas
    out: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.level:
            base = here[:len(here) - (node.level - 1)] if node.level - 1 <= len(here) else None
            if base is None:
                continue
            mod = base + (node.module.split(".") if node.module else [])
            names = [mod[0]] if mod else [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("neuralatlas."):
            names = [node.module.split(".")[1]]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".")[1] for a in node.names if a.name.startswith("neuralatlas.")]
        for n in names:
            out.setdefault(n.removesuffix(".py"), node.lineno)
    return out


def test_imported_packages_reads_relative_and_absolute_imports(tmp_path, monkeypatch):
    pkg = tmp_path / "neuralatlas" / "maps"
    pkg.mkdir(parents=True)
    f = pkg / "m.py"
    f.write_text("from .pair import x\nfrom ..viz.maps import y\nimport neuralatlas.cli.main\n"
                 "def f():\n    from ..atlas import z\n    from neuralatlas.demo import w\n")
    monkeypatch.setattr(sys.modules[__name__], "SRC", tmp_path / "neuralatlas")
    assert set(imported_packages(f)) == {"maps", "viz", "cli", "atlas", "demo"}


@pytest.mark.parametrize("layer", sorted(ABOVE))
def test_no_module_imports_from_a_layer_above_it(layer):
    top = SRC / layer
    files = sorted(top.rglob("*.py")) if top.is_dir() else [SRC / f"{layer}.py"]
    assert files and files[0].exists(), f"no module {layer}"
    bad = [f"{f.relative_to(SRC)}:{line} imports neuralatlas.{pkg}"
           for f in files for pkg, line in imported_packages(f).items() if pkg in ABOVE[layer]]
    assert not bad, "layering broken: " + "; ".join(bad)
