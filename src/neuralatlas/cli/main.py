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
    if args.report:
        from .report import write_report_for

        doc["report"] = str(write_report_for(surf, args.report, args=args))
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


def _load_or_prepare(path: str, command_line: str | None):
    """A prepared surface from a ``.npz`` result, or prepared from a mesh file."""
    from ..io.npzfile import read_meta
    from ..prepared import PreparedSurface
    from ..preparation import prepare

    if path.endswith(".npz"):
        kind = read_meta(path).get("kind")
        if kind != "prepared_surface":
            from ..errors import FormatError

            raise FormatError(f"{path}: is a {kind!r} file, expected a mesh or a prepared surface")
        return PreparedSurface.load(path)
    return prepare(path, command=command_line)


def _load_map(path: str):
    from ..maps.surface_map import NeuralSurfaceMap

    return NeuralSurfaceMap.load(path)


def _error_png(phi, out: Path) -> Path:
    from ..viz.maps import render_error_map

    return render_error_map(phi, _preview_path(out))


def cmd_fit(args: argparse.Namespace) -> int:
    from ..maps import evaluate_map, fit_surface_map, peak_rss_mb, preset

    t0 = time.perf_counter()
    surf = _load_or_prepare(args.input, args.command_line)
    overrides = {"budget_s": args.budget}
    if args.steps is not None:
        overrides["steps"] = args.steps
    cfg = preset(args.preset, **overrides)
    phi = fit_surface_map(surf, cfg, seed=args.seed, device=args.device, progress=not args.json,
                          checkpoint=args.checkpoint, resume=args.resume)
    fit_seconds = time.perf_counter() - t0
    metrics = evaluate_map(phi)
    phi.meta["metrics"] = metrics
    phi.meta["command"] = args.command_line
    out = Path(args.output)
    phi.save(out)
    doc = {"output": str(out), "preset": args.preset, **metrics,
           "seconds": round(fit_seconds, 3), "iterations": phi.meta["fit"]["iterations"],
           "stop_reason": phi.meta["fit"]["stop_reason"], "file_bytes": out.stat().st_size,
           "peak_rss_mb": peak_rss_mb()}
    if not args.no_preview:
        doc["preview"] = str(_error_png(phi, out))
    if args.report:
        from .report import write_report_for

        doc["report"] = str(write_report_for(phi, args.report, args=args))
    _report(args, doc, _fit_text)
    return 0


def _fit_text(doc: dict) -> str:
    return "\n".join([
        f"fit {doc['output']} ({doc.get('preset', '')}) in {doc['seconds']:.1f} s, {doc['iterations']} iterations",
        f"  error     mean {doc['mean_error_rel']:.2e}, p95 {doc['p95_error_rel']:.2e}, max {doc['max_error_rel']:.2e}"
        " (of the bounding-box diagonal)",
        f"  normals   mean {doc['normal_error_deg_mean']:.2f}°, p95 {doc['normal_error_deg_p95']:.2f}°",
        f"  chamfer   {doc['chamfer_rel']:.2e}",
        f"  model     {doc['parameters']} parameters, {doc['bytes']} bytes; peak RSS {doc['peak_rss_mb']} MB",
    ] + ([f"  preview   {doc['preview']}"] if doc.get("preview") else []))


def cmd_eval(args: argparse.Namespace) -> int:
    from ..maps import evaluate_map, peak_rss_mb

    t0 = time.perf_counter()
    phi = _load_map(args.map)
    metrics = evaluate_map(phi, samples=args.samples, resolution=args.resolution)
    fit = phi.meta.get("fit", {})
    doc = {"output": args.map, **metrics, "seconds": fit.get("seconds"), "iterations": fit.get("iterations"),
           "eval_seconds": round(time.perf_counter() - t0, 3), "peak_rss_mb": peak_rss_mb()}
    _report(args, doc, _fit_text)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from ..maps import export_mesh, write_obj

    phi = _load_map(args.map)
    V, F, UV = export_mesh(phi, resolution=args.resolution, space="input")
    write_obj(args.output, V, F, UV)
    doc = {"output": args.output, "vertices": int(V.shape[0]), "faces": int(F.shape[0])}
    _report(args, doc, lambda d: f"exported {d['output']}: {d['vertices']} vertices, {d['faces']} faces")
    return 0


def cmd_parametrize(args: argparse.Namespace) -> int:
    from ..maps.parametrize import ParametrizeConfig, parametrize

    phi = _load_map(args.map)
    cfg = ParametrizeConfig(energy=args.energy, boundary=args.boundary, budget_s=args.budget, steps=args.steps,
                            source_jacobian=args.source_jacobian,
                            **({"discretisation": args.discretisation} if args.discretisation else {}))
    t0 = time.perf_counter()
    res = parametrize(phi, cfg, seed=args.seed, progress=not args.json)
    res.meta["command"] = args.command_line
    res.save(args.output)
    m = res.meta["metrics"]
    doc = {"output": args.output, "energy": args.energy, "boundary": args.boundary, **m,
           "total_seconds": round(time.perf_counter() - t0, 3)}
    if args.report:
        from .report import write_report_for

        doc["report"] = str(write_report_for(res, args.report, args=args, phi=phi))
    _report(args, doc, _param_text)
    return 0


def _param_text(d: dict) -> str:
    rows = [("ours (neural h)", d), ("SLIM free boundary", d["slim_free"]), ("input (SLIM, circle)", d["input"])]
    lines = [f"parametrized {d['output']} ({d['energy']}, {d['boundary']} boundary) in {d['seconds']:.1f} s",
             f"  {'':22s} {'d_iso median':>12s} {'d_iso mean':>11s} {'d_conf median':>13s} {'flips':>6s}"]
    for name, r in rows:
        lines.append(f"  {name:22s} {r['d_iso_median']:12.3f} {r['d_iso_mean']:11.3f} {r['d_conf_median']:13.3f} "
                     f"{r['flipped_triangles']:6d}")
    return "\n".join(lines)


def _map_for(path: str, cut: str | None, fit_budget: float, seed: int, command_line: str | None):
    """A fitted map from a map file, or prepared (cut through ``cut``) and fitted from a mesh."""
    from ..io.npzfile import read_meta
    from ..maps import fit_surface_map, preset
    from ..preparation import prepare

    if path.endswith(".npz"):
        kind = read_meta(path).get("kind")
        if kind == "neural_surface_map":
            return _load_map(path)
        if kind == "prepared_surface":
            from ..prepared import PreparedSurface

            surf = PreparedSurface.load(path)
        else:
            from ..errors import FormatError

            raise FormatError(f"{path}: is a {kind!r} file, expected a mesh or a fitted map")
    else:
        surf = prepare(path, cut_through=cut, command=command_line)
    return fit_surface_map(surf, preset("fast", budget_s=fit_budget), seed=seed)


def cmd_map(args: argparse.Namespace) -> int:
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints
    from ..maps.analytic import analytic_target
    from ..maps.pair import map_surfaces
    from ..maps.surface_to_surface import pair_preset

    if (args.target is None) == (args.tgt is None):
        raise NeuralAtlasError("give either a target mesh/map or --target catenoid|enneper|peano")
    t0 = time.perf_counter()
    kps = read_keypoints(args.keypoints_src) if args.keypoints_src else None
    kpt = read_keypoints(args.keypoints_tgt) if args.keypoints_tgt else None
    if (kps is None) != (kpt is None):
        raise NeuralAtlasError("give both --keypoints-src and --keypoints-tgt, or neither")
    if kps is not None and len(kps) != len(kpt):
        raise NeuralAtlasError(f"keypoint counts differ: {len(kps)} in {args.keypoints_src}, "
                               f"{len(kpt)} in {args.keypoints_tgt}")
    src = _map_for(args.src, args.cut_src or args.keypoints_src, args.fit_budget, args.seed, args.command_line)
    tgt = (analytic_target(args.target) if args.target else
           _map_for(args.tgt, args.cut_tgt or args.keypoints_tgt, args.fit_budget, args.seed, args.command_line))
    held = None
    if args.heldout_src or args.heldout_tgt:
        if not (args.heldout_src and args.heldout_tgt):
            raise NeuralAtlasError("give both --heldout-src and --heldout-tgt")
        held = (read_keypoints(args.heldout_src), read_keypoints(args.heldout_tgt))
    cfg = pair_preset(args.preset, energy=args.energy, budget_s=args.budget,
                      **({"steps": args.steps} if args.steps is not None else {}),
                      **({"jacobians": args.jacobians} if args.jacobians else {}))
    pair = map_surfaces(src, tgt, kps, kpt, cfg, seed=args.seed, heldout=held)
    pair.meta["command"] = args.command_line
    pair.save(args.output)
    doc = {"output": args.output, **pair.meta["metrics"], "warnings": pair.meta["warnings"],
           "total_seconds": round(time.perf_counter() - t0, 3)}
    for w in pair.meta["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if not args.no_preview:
        from ..viz.maps import render_pair

        doc["preview"] = str(render_pair(pair, _preview_path(Path(args.output))))
    if args.report:
        from .report import write_report_for

        doc["report"] = str(write_report_for(pair, args.report, args=args))
    _report(args, doc, _map_text)
    return 0


def _map_text(d: dict) -> str:
    def row(name, r):
        kp = r.get("keypoint_error_rel")
        return (f"  {name:8s} {r['d_iso_median']:10.3f} {r['d_iso_mean']:10.3f} {r['d_conf_median']:10.3f} "
                f"{100 * r['flipped_fraction']:8.3f}% {'-' if kp is None else f'{kp:.2e}':>10s} {r['coverage']:8.3f}")
    return "\n".join([f"mapped {d['output']} in {d['seconds']:.1f} s ({d['iterations']} iterations)",
                      f"  {'':8s} {'Diso med':>10s} {'Diso mean':>10s} {'Dconf med':>10s} {'flipped':>9s} "
                      f"{'kp err':>10s} {'coverage':>8s}", row("ours", d), row("proxy", d["proxy"])])


def cmd_transfer(args: argparse.Namespace) -> int:
    from ..io.npzfile import read_meta
    from ..maps.pair import SurfacePair
    from .collection import is_collection, transfer_from_collection

    if is_collection(args.map):  # a collection folder: --from I --to J (cli/collection.py)
        return transfer_from_collection(args)
    if read_meta(args.map).get("kind") == "surface_atlas":  # q = φ_J(ψ_I(p))
        return _transfer_atlas(args)
    return _transfer_with_pair(SurfacePair.load(args.map), args, {})


def _transfer_with_pair(pair, args: argparse.Namespace, doc: dict) -> int:
    """--points / --dense / --texture-out through one pair map (also a collection's induced pair)."""
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints
    from ..io.npzfile import write_npz

    dense, texture_out = getattr(args, "dense", None), getattr(args, "texture_out", None)
    if args.points is None and dense is None and texture_out is None:
        raise NeuralAtlasError("give --points FILE, --dense OUT.npz or --texture-out DIR")
    if args.points is not None:
        doc["points"] = pair.transfer(read_keypoints(args.points))
    if dense is not None:
        c = pair.dense_correspondence()
        write_npz(dense, kind="correspondence", version=1, arrays=c,
                  descriptions={"source_vertex": "#N source input-vertex ids", "target_xyz": "#N by 3 target points "
                                "(target's original coordinates)", "target_face": "#N target input-face ids",
                                "target_vertices": "#N by 3 input-vertex ids of those faces",
                                "barycentric": "#N by 3 barycentric coordinates w.r.t. target_vertices"},
                  meta={"map": args.map, **{k: v for k, v in doc.items() if k in ("from", "to")}})
        doc["dense"] = dense
    if texture_out is not None:
        doc["texture"] = pair.transfer_texture(texture_out)
    _print_transfer(doc, args)
    return 0


def _print_transfer(doc: dict, args: argparse.Namespace) -> None:
    if args.json or "points" not in doc:
        _print_json(doc)
    else:
        for p in doc["points"]:
            print(" ".join(f"{x:.9g}" for x in p["xyz"]))


def _transfer_atlas(args: argparse.Namespace) -> int:
    from ..atlas.result import SurfaceAtlas, transfer_keypoints
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints

    atlas = SurfaceAtlas.load(args.map)
    src, dst = getattr(args, "from_shape", None), getattr(args, "to_shape", None)
    if src is None or dst is None:
        raise NeuralAtlasError(f"{args.map} is an atlas of {len(atlas.shapes)} shapes: give --from I and --to J")
    if args.points is None:
        raise NeuralAtlasError("an atlas transfers --points FILE (--dense and --texture-out are for maps)")
    i, j = atlas.shape_index(str(src)), atlas.shape_index(str(dst))
    doc = {"from": i, "to": j, "points": transfer_keypoints(atlas, i, j, read_keypoints(args.points))}
    _print_transfer(doc, args)
    return 0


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
    """prepare → fit → parametrize → map → transfer on the embedded spot mesh; DIR/report.html (neuralatlas.demo)."""
    from ..demo import demo_preset, demo_text, run_demo

    res = run_demo(args.output, demo_preset("quick" if args.quick else "full"), progress=not args.json,
                   command=args.command_line)
    _report(args, res.to_dict(), demo_text)
    return 0


def _report(args, doc: dict, text: Callable[[dict], str]) -> None:
    if args.json:
        _print_json(doc)
    else:
        out = text(doc)
        if doc.get("report") and str(doc["report"]) not in out:  # written by --report DIR
            out += f"\n  report    {doc['report']}"
        print(out)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__
    from .report import add_report_option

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
    add_report_option(sp)

    si = sub.add_parser("info", parents=[common], help="describe a neuralatlas result file")
    si.add_argument("file")
    si.add_argument("--json", action="store_true")
    si.set_defaults(func=cmd_info)

    sf = sub.add_parser("fit", parents=[common], help="overfit a neural surface map φ: Ω → R³ (Eq. 1)",
                        description="Fit a neural surface map to a mesh (prepared on the fly) or a prepared surface.")
    sf.add_argument("input", metavar="MESH_OR_PREPARED")
    sf.add_argument("-o", "--output", required=True, help="output map .npz (an error PNG is written next to it)")
    sf.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sf.add_argument("--budget", type=float, default=60.0, help="wall-clock budget in seconds (default 60)")
    sf.add_argument("--steps", type=int, help="exact number of optimisation steps (reproducible; overrides --budget)")
    sf.add_argument("--seed", type=int, default=0)
    sf.add_argument("--device", help="cpu or cuda (default: cuda when available)")
    sf.add_argument("--checkpoint", help="write a resumable checkpoint here every 30 s")
    sf.add_argument("--resume", help="resume from a checkpoint")
    sf.add_argument("--no-preview", action="store_true")
    sf.add_argument("--json", action="store_true")
    sf.set_defaults(func=cmd_fit)
    add_report_option(sf)

    se = sub.add_parser("eval", parents=[common], help="accuracy of a fitted map against its surface")
    se.add_argument("map")
    se.add_argument("--samples", type=int, default=100_000)
    se.add_argument("--resolution", type=int, default=256, help="export resolution used for the Chamfer distance")
    se.add_argument("--json", action="store_true")
    se.set_defaults(func=cmd_eval)

    sx = sub.add_parser("export", parents=[common], help="mesh of φ over a triangulated disk (OBJ with UVs)")
    sx.add_argument("map")
    sx.add_argument("-o", "--output", required=True)
    sx.add_argument("--resolution", type=int, default=256)
    sx.add_argument("--json", action="store_true")
    sx.set_defaults(func=cmd_export)

    spz = sub.add_parser("parametrize", parents=[common], help="neural UV map h minimising the true distortion",
                         description="Optimise h: Ω → R² so that f(φ(p)) = h(p) minimises symmetric Dirichlet "
                                     "(iso) or conformal (conf) distortion with a fold barrier; compare with SLIM.")
    spz.add_argument("map", help="a fitted map (.npz from neuralatlas fit)")
    spz.add_argument("-o", "--output", required=True)
    spz.add_argument("--energy", choices=["iso", "conf"], default="iso")
    spz.add_argument("--boundary", choices=["free", "circle", "square"], default="free")
    spz.add_argument("--source-jacobian", choices=["mesh", "fitted"], default="mesh",
                     help="J_φ in the distortion: the prepared mesh's exact per-face Jacobian (default) or the "
                          "fitted map's (the paper's formulation)")
    spz.add_argument("--discretisation", choices=["samples", "faces"],
                     help="where the distortion is evaluated: random surface samples (the paper) or the prepared "
                          "mesh's triangles, the PL map the result is judged by (default: ParametrizeConfig's)")
    spz.add_argument("--budget", type=float, default=120.0, help="seconds of optimisation (default 120)")
    spz.add_argument("--steps", type=int)
    spz.add_argument("--seed", type=int, default=0)
    spz.add_argument("--json", action="store_true")
    spz.set_defaults(func=cmd_parametrize)
    add_report_option(spz)

    sm = sub.add_parser("map", parents=[common], help="keypoint-constrained low-distortion map between two surfaces",
                        description="Optimise h: Ω → Ω so that f ∘ φ = ψ ∘ h minimises the distortion of f (Eq. 8).")
    sm.add_argument("src", help="source mesh or fitted map (.npz)")
    sm.add_argument("tgt", nargs="?", help="target mesh or fitted map (or use --target)")
    sm.add_argument("-o", "--output", required=True)
    sm.add_argument("--target", choices=["catenoid", "enneper", "peano"], help="an analytic target surface")
    sm.add_argument("--keypoints-src")
    sm.add_argument("--keypoints-tgt")
    sm.add_argument("--cut-src", help="ordered keypoints to cut a closed source through (default: --keypoints-src)")
    sm.add_argument("--cut-tgt", help="ordered keypoints to cut a closed target through (default: --keypoints-tgt)")
    sm.add_argument("--heldout-src", help="keypoints used only to measure the error")
    sm.add_argument("--heldout-tgt")
    sm.add_argument("--energy", choices=["iso", "conf"], default="iso")
    sm.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sm.add_argument("--jacobians", choices=["mesh", "fitted"],
                    help="J_φ, J_ψ in the distortion: the meshes' exact per-face Jacobians (the map transfer "
                         "delivers; fast's default) or the fitted maps' (the paper's formulation; paper's default)")
    sm.add_argument("--budget", type=float, default=120.0, help="seconds for h (default 120)")
    sm.add_argument("--fit-budget", type=float, default=20.0, help="seconds per surface fit when given meshes")
    sm.add_argument("--steps", type=int)
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--no-preview", action="store_true")
    sm.add_argument("--json", action="store_true")
    sm.set_defaults(func=cmd_map)
    add_report_option(sm)

    st = sub.add_parser("transfer", parents=[common], help="send source points through a map")
    st.add_argument("map")
    st.add_argument("--points", help="vertex ids, x y z points or .vts of the source")
    st.add_argument("--dense", help="write every source vertex's target point to this .npz")
    st.add_argument("--texture-out", help="write the source mesh carrying the target's texture (OBJ+MTL+PNG) here")
    st.add_argument("--from", dest="from_shape", metavar="I", help="source shape of a collection (index or name)")
    st.add_argument("--to", dest="to_shape", metavar="J", help="target shape of a collection (index or name)")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_transfer)

    sd = sub.add_parser("demo", parents=[common], help="the whole pipeline on the embedded spot mesh → DIR/report.html",
                        description="prepare → fit → parametrize → surface-to-surface map (with keypoints) onto a "
                                    "deformed spot → texture transfer, then a self-contained DIR/report.html.")
    sd.add_argument("-o", "--output", default="out/demo", help="output folder (default out/demo)")
    sd.add_argument("--quick", action="store_true", help="short budgets (about 2 minutes instead of 10)")
    sd.add_argument("--json", action="store_true")
    sd.set_defaults(func=cmd_demo)
    __import__("neuralatlas.cli.atlas", fromlist=["register"]).register(sub, common)  # atlas, atlas-eval
    __import__("neuralatlas.cli.implicit", fromlist=["register"]).register(sub, common)  # implicit, render, prune
    __import__("neuralatlas.cli.report", fromlist=["register"]).register(sub, common)  # report
    __import__("neuralatlas.cli.collection", fromlist=["register"]).register(sub, common)  # collection
    __import__("neuralatlas.cli.batch", fromlist=["register"]).register(sub, common)  # batch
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
