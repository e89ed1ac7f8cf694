"""Entry point of the ``neuralatlas`` command.

Every sub-command parses its options, calls the Python API and prints a
summary (or JSON with ``--json``). Errors caused by the input are printed
as one line on stderr with exit code 2; ``--debug`` shows tracebacks.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

__all__ = ["main", "build_parser"]

EXIT_USER_ERROR = 2
EXIT_INTERNAL = 1


def _json_safe(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
    if isinstance(o, dict):
        return {k: _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    return o


def _print_json(doc: dict) -> None:
    print(json.dumps(_json_safe(doc), indent=2))


def _preview_path(out: Path) -> Path:
    return out.with_name(out.name[: -len(".npz")] + ".png") if out.name.endswith(".npz") else out.with_suffix(".png")


def _write_preview(surf, png: Path) -> Path:
    from ..viz import render_parameterization_preview

    s = surf.meta.get("summary", {})
    title = (f"{Path(surf.meta['provenance']['input']).name}: genus {s.get('genus')}, "
             f"sym. Dirichlet median {s.get('uv_sym_dirichlet_median', float('nan')):.2f}, "
             f"{s.get('uv_flipped_triangles')} flips")
    return render_parameterization_preview(surf.V, surf.F, surf.UV, png, seam_edges=surf.seam,
                                           boundary=surf.domain, title=title)


def _prepare_result(args, surf, out: Path, seconds: float) -> dict:
    doc = dict(surf.meta["summary"])
    doc["seconds"] = round(seconds, 3)
    doc["output"] = str(out)
    doc["cleaning"] = [step["message"] for step in surf.meta["cleaning"]]
    doc["cut_method"] = surf.meta["cut"]["method"]
    return doc


def cmd_prepare(args: argparse.Namespace) -> int:
    from ..preparation import prepare

    t0 = time.perf_counter()
    surf = prepare(args.mesh, boundary=args.boundary, texture=args.texture, slim_iterations=args.slim_iterations,
                   command=args.command_line)
    out = Path(args.output)
    surf.save(out)
    preview = None
    if not args.no_preview:
        preview = _write_preview(surf, _preview_path(out))
    doc = _prepare_result(args, surf, out, time.perf_counter() - t0)
    if preview is not None:
        doc["preview"] = str(preview)
    _report(args, doc, _prepare_text)
    return 0


def _prepare_text(doc: dict) -> str:
    lines = [
        f"prepared {doc['output']} in {doc['seconds']:.1f} s",
        f"  mesh      {doc['vertices']} vertices, {doc['faces']} faces (cut), genus {doc['genus']}, "
        f"{doc['boundary_loops_before']} boundary loops before, {doc['boundary_loops_after']} after, "
        f"χ = {doc['euler_characteristic_after']}",
        f"  cut       {doc['cut_method']}",
        f"  uv        {doc['uv_flipped_triangles']} flipped triangles, symmetric Dirichlet median "
        f"{doc['uv_sym_dirichlet_median']:.3f}, mean {doc['uv_sym_dirichlet_mean']:.3f}",
    ]
    for c in doc.get("cleaning", []):
        lines.append(f"  cleaning  {c}")
    if doc.get("preview"):
        lines.append(f"  preview   {doc['preview']}")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    from ..io.npzfile import read_npz

    arrays, meta = read_npz(args.file)
    doc = {"kind": meta.get("kind"), "version": meta.get("version"), "arrays": meta.get("arrays"),
           "summary": meta.get("summary"), "provenance": meta.get("provenance")}
    if args.json:
        _print_json(doc)
    else:
        print(f"{args.file}: neuralatlas {doc['kind']} (format version {doc['version']})")
        for k, v in (doc.get("summary") or {}).items():
            print(f"  {k:32s} {v}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ..data import data_path

    out = Path(args.output)
    ns = argparse.Namespace(**vars(args))
    ns.mesh = str(data_path("spot"))
    ns.output = str(out / "spot.prep.npz")
    ns.boundary, ns.texture, ns.slim_iterations, ns.no_preview = "circle", None, 20, False
    return cmd_prepare(ns)


def _report(args, doc: dict, text: Callable[[dict], str]) -> None:
    if args.json:
        _print_json(doc)
    else:
        print(text(doc))


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = argparse.ArgumentParser(prog="neuralatlas", description="Neural networks as maps of surfaces.")
    p.add_argument("--version", action="version", version=f"neuralatlas {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", help="log progress (INFO) to stderr")
    common.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    sp = sub.add_parser("prepare", parents=[common], help="mesh → cut, normalised, bijective disk parameterisation",
                        description="Clean a triangle mesh, cut it to a disk, scale it to area π and map it "
                                    "bijectively onto the unit disk (or a square, or a free boundary).")
    sp.add_argument("mesh", help="OBJ, PLY, OFF, STL, GLB or GLTF file")
    sp.add_argument("-o", "--output", required=True, help="output .npz file (a PNG preview is written next to it)")
    sp.add_argument("--boundary", choices=["circle", "square", "free"], default="circle")
    sp.add_argument("--texture", help="texture image for a mesh with UVs")
    sp.add_argument("--slim-iterations", type=int, default=20, help="SLIM refinement iterations (default 20)")
    sp.add_argument("--no-preview", action="store_true", help="skip the PNG preview")
    sp.add_argument("--json", action="store_true", help="print the result as JSON")
    sp.set_defaults(func=cmd_prepare)

    si = sub.add_parser("info", parents=[common], help="describe a neuralatlas result file")
    si.add_argument("file")
    si.add_argument("--json", action="store_true")
    si.set_defaults(func=cmd_info)

    sd = sub.add_parser("demo", parents=[common], help="run the main job on the embedded spot mesh")
    sd.add_argument("-o", "--output", default="out/demo", help="output folder (default out/demo)")
    sd.add_argument("--quick", action="store_true", help="the short version (same as the full one at this stage)")
    sd.add_argument("--json", action="store_true")
    sd.set_defaults(func=cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    from ..errors import NeuralAtlasError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = "neuralatlas " + shlex.join(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except NeuralAtlasError as exc:
        if args.debug:
            raise
        print(f"neuralatlas: error: {str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__}",
              file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("neuralatlas: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line unless --debug
        if args.debug:
            raise
        print(f"neuralatlas: internal error: {exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
              " (rerun with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
