"""One surface: ``prepare``, ``fit``, ``eval``, ``export`` and ``parametrize``."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from .checks import MAX_RESOLUTION, MAX_SLIM_ITERATIONS, MAX_STEPS
from .common import (ExportFile, InputFile, OutputDir, OutputFile, OutputTransaction, Progress,
                     add_cut_spread_option, add_device_option, add_export_options, add_seed_option, cleaning_notes,
                     count, export_into, load_map,
                     load_or_prepare, positive, preview_path, progress_enabled, report, resolve_device)

__all__ = ["register", "cmd_prepare", "cmd_fit", "cmd_eval", "cmd_export", "cmd_parametrize"]


def _preview_unless(args, path: Path):
    return [] if getattr(args, "no_preview", False) else [preview_path(path)]


def _report_into(tx: OutputTransaction, result, args, **kw) -> str:
    from .report import write_report_for

    written = write_report_for(result, tx.folder(args.report), args=args, **kw)
    return str(Path(args.report) / Path(written).name)


# ----------------------------------------------------------------------------
# prepare
# ----------------------------------------------------------------------------
def _write_preview(surf, png: Path) -> Path:
    from ..viz import render_parameterization_preview

    s = surf.meta.get("summary", {})
    title = (f"{Path(surf.meta['provenance']['input']).name}: genus {s.get('genus')}, "
             f"sym. Dirichlet median {s.get('uv_sym_dirichlet_median', float('nan')):.2f}, "
             f"{s.get('uv_flipped_triangles')} flips")
    return render_parameterization_preview(surf.V, surf.F, surf.UV, png, seam_edges=surf.seam,
                                           boundary=surf.domain, title=title)


def cmd_prepare(args: argparse.Namespace) -> int:
    from ..preparation import prepare

    t0 = time.perf_counter()
    surf = prepare(args.mesh, boundary=args.boundary, texture=args.texture, slim_iterations=args.slim_iterations,
                   command=args.command_line, cut_through=args.cut_through,
                   **({"cut_spread": args.cut_spread} if args.cut_spread is not None else {}))
    out = Path(args.output)
    doc = dict(surf.meta["summary"])
    with OutputTransaction() as tx:
        surf.save(tx.path(out))
        if not args.no_preview:
            _write_preview(surf, tx.path(preview_path(out)))
            doc["preview"] = str(preview_path(out))
        if args.export:
            doc["exported"] = export_into(tx, surf, args.export, checker=args.checker)
        if args.report:
            doc["report"] = _report_into(tx, surf, args)
    doc["seconds"] = round(time.perf_counter() - t0, 3)
    doc["output"] = str(out)
    doc["cleaning"] = cleaning_notes(surf)
    doc["cut_method"] = surf.meta["cut"]["method"]
    report(args, doc, _prepare_text)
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


# ----------------------------------------------------------------------------
# fit, eval, export
# ----------------------------------------------------------------------------
def cmd_fit(args: argparse.Namespace) -> int:
    from ..maps import evaluate_map, fit_surface_map, peak_rss_mb, preset
    from ..viz.maps import render_error_map

    t0 = time.perf_counter()
    notes: list[str] = []
    surf = load_or_prepare(args.input, args.command_line, notes)
    overrides = {"budget_s": args.budget}
    if args.steps is not None:
        overrides["steps"] = args.steps
    cfg = preset(args.preset, **overrides)
    phi = fit_surface_map(surf, cfg, seed=args.seed, device=args.device, progress=progress_enabled(args),
                          checkpoint=args.checkpoint, resume=args.resume)
    fit_seconds = time.perf_counter() - t0
    metrics = evaluate_map(phi)
    phi.meta["metrics"] = metrics
    phi.meta["command"] = args.command_line
    out = Path(args.output)
    doc = {"output": str(out), "preset": args.preset, **metrics,
           "seconds": round(fit_seconds, 3), "iterations": phi.meta["fit"]["iterations"],
           "stop_reason": phi.meta["fit"]["stop_reason"], "cleaning": notes}
    with OutputTransaction() as tx:
        tmp = tx.path(out)
        phi.save(tmp)
        doc["file_bytes"] = tmp.stat().st_size
        doc["peak_rss_mb"] = peak_rss_mb()
        if not args.no_preview:
            render_error_map(phi, tx.path(preview_path(out)))
            doc["preview"] = str(preview_path(out))
        if args.report:
            doc["report"] = _report_into(tx, phi, args)
    report(args, doc, _fit_text)
    return 0


def _fit_text(doc: dict) -> str:
    return "\n".join([
        f"fit {doc['output']} ({doc.get('preset', '')}) in {doc['seconds']:.1f} s, {doc['iterations']} iterations",
        f"  error     mean {doc['mean_error_rel']:.2e}, p95 {doc['p95_error_rel']:.2e}, max {doc['max_error_rel']:.2e}"
        " (of the bounding-box diagonal)",
        f"  normals   mean {doc['normal_error_deg_mean']:.2f}°, p95 {doc['normal_error_deg_p95']:.2f}°",
        f"  chamfer   {doc['chamfer_rel']:.2e}",
        f"  model     {doc['parameters']} parameters, {doc['bytes']} bytes; peak RSS {doc['peak_rss_mb']} MB",
    ] + ([f"  preview   {doc['preview']}"] if doc.get("preview") else [])
      + [f"  cleaning  {c}" for c in doc.get("cleaning", [])])


def cmd_eval(args: argparse.Namespace) -> int:
    from ..maps import evaluate_map, peak_rss_mb

    t0 = time.perf_counter()
    phi = load_map(args.map, device=args.device)
    metrics = evaluate_map(phi, samples=args.samples, resolution=args.resolution, seed=args.seed)
    fit = phi.meta.get("fit", {})
    doc = {"output": args.map, **metrics, "seconds": fit.get("seconds"), "iterations": fit.get("iterations"),
           "eval_seconds": round(time.perf_counter() - t0, 3), "peak_rss_mb": peak_rss_mb()}
    report(args, doc, _fit_text)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """``export RESULT -o FILE``: any result as a mesh with UVs (neuralatlas.export.export_result)."""
    from .. import load
    from ..io.npzfile import read_meta

    out = Path(args.output)
    kind = read_meta(args.result).get("kind") if not Path(args.result).is_dir() else "surface_collection"
    result = load(args.result)
    surface = load(args.surface) if args.surface else None
    from ..export import result_meshes

    meshes = result_meshes(result, checker=args.checker, resolution=args.resolution, surface=surface)
    with OutputTransaction() as tx:
        files = export_into(tx, result, out, meshes=meshes)
    doc = {"output": str(out), "kind": kind, "files": files,
           "vertices": int(sum(len(m.V) for m in meshes)), "faces": int(sum(len(m.F) for m in meshes))}
    if len(meshes) > 1:
        doc["shapes"] = [{"name": m.name, "vertices": int(len(m.V)), "faces": int(len(m.F))} for m in meshes]
    report(args, doc, lambda d: f"exported {d['output']} ({', '.join(d['files'])})")
    return 0


# ----------------------------------------------------------------------------
# parametrize
# ----------------------------------------------------------------------------
def cmd_parametrize(args: argparse.Namespace) -> int:
    from ..maps.parametrize import ParametrizeConfig, parametrize

    phi = load_map(args.map, device=args.device)
    cfg = ParametrizeConfig(energy=args.energy, boundary=args.boundary, budget_s=args.budget, steps=args.steps,
                            source_jacobian=args.source_jacobian,
                            **({"discretisation": args.discretisation} if args.discretisation else {}))
    t0 = time.perf_counter()
    with Progress("parametrize", enabled=progress_enabled(args), steps=args.steps, budget_s=args.budget) as bar:
        res = parametrize(phi, cfg, seed=args.seed, callback=bar.step)
    res.meta["command"] = args.command_line
    m = res.meta["metrics"]
    doc = {"output": args.output, "energy": args.energy, "boundary": args.boundary, **m}
    with OutputTransaction() as tx:
        res.save(tx.path(args.output))
        if args.export:
            doc["exported"] = export_into(tx, res, args.export, checker=args.checker, surface=phi)
        if args.report:
            doc["report"] = _report_into(tx, res, args, phi=phi)
    doc["total_seconds"] = round(time.perf_counter() - t0, 3)
    report(args, doc, _param_text)
    return 0


def _param_text(d: dict) -> str:
    rows = [("ours (neural h)", d), ("SLIM free boundary", d["slim_free"]), ("input (SLIM, circle)", d["input"])]
    lines = [f"parametrized {d['output']} ({d['energy']}, {d['boundary']} boundary) in {d['seconds']:.1f} s",
             f"  {'':22s} {'d_iso median':>12s} {'d_iso mean':>11s} {'d_conf median':>13s} {'flips':>6s}"]
    for name, r in rows:
        lines.append(f"  {name:22s} {r['d_iso_median']:12.3f} {r['d_iso_mean']:11.3f} {r['d_conf_median']:13.3f} "
                     f"{r['flipped_triangles']:6d}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------
# the parsers
# ----------------------------------------------------------------------------
def _device_rule(args) -> None:
    args.device = resolve_device(args.device)


def register(sub, common) -> None:
    """Add ``prepare``, ``fit``, ``eval``, ``export`` and ``parametrize``."""
    from .report import add_report_option

    report_dir = OutputDir("report", "--report", files=("report.html",))
    sp = sub.add_parser("prepare", parents=[common], help="mesh → cut, normalised, bijective disk parameterisation",
                        description="Clean a triangle mesh, cut it to a disk, scale it to area π and map it "
                                    "bijectively onto the unit disk (or a square, or a free boundary).")
    sp.add_argument("mesh", help="OBJ, PLY, OFF, STL, GLB or GLTF file")
    sp.add_argument("-o", "--output", required=True, help="output .npz file (a PNG preview is written next to it)")
    sp.add_argument("--boundary", choices=["circle", "square", "free"], default="circle")
    sp.add_argument("--texture", help="texture image for a mesh with UVs")
    sp.add_argument("--cut-through", metavar="FILE",
                    help="ordered keypoints (vertex ids, x y z points or .vts) to cut a closed genus-0 mesh through; "
                         "they land on the circle at equal angles (circle boundary only)")
    add_cut_spread_option(sp)
    sp.add_argument("--slim-iterations", type=count(0, MAX_SLIM_ITERATIONS), default=20,
                    help="SLIM refinement iterations, 0..1e5 (default 20)")
    sp.add_argument("--no-preview", action="store_true", help="skip the PNG preview")
    sp.add_argument("--json", action="store_true", help="print the result as JSON")
    add_export_options(sp)
    add_report_option(sp)
    sp.set_defaults(func=cmd_prepare, checks=[
        InputFile("mesh", "MESH"), InputFile("texture"), InputFile("cut_through"),
        OutputFile(suffixes=(".npz",), also=_preview_unless), ExportFile(), report_dir,
        lambda a: _no_cut_with(a)])

    sf = sub.add_parser("fit", parents=[common], help="overfit a neural surface map φ: Ω → R³ (Eq. 1)",
                        description="Fit a neural surface map to a mesh (prepared on the fly) or a prepared surface.")
    sf.add_argument("input", metavar="MESH_OR_PREPARED")
    sf.add_argument("-o", "--output", required=True, help="output map .npz (an error PNG is written next to it)")
    sf.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sf.add_argument("--budget", type=positive(), default=60.0, help="wall-clock budget in seconds (default 60)")
    sf.add_argument("--steps", type=count(1, MAX_STEPS),
                    help="exact number of optimisation steps, 1..1e7 (reproducible; overrides --budget)")
    add_seed_option(sf)
    add_device_option(sf)
    sf.add_argument("--checkpoint", help="write a resumable checkpoint here every 30 s")
    sf.add_argument("--resume", help="resume from a checkpoint")
    sf.add_argument("--no-preview", action="store_true")
    sf.add_argument("--json", action="store_true")
    add_report_option(sf)
    sf.set_defaults(func=cmd_fit, checks=[
        InputFile("input", "MESH_OR_PREPARED"), InputFile("resume"),
        OutputFile(suffixes=(".npz",), also=_preview_unless),
        OutputFile("checkpoint", "--checkpoint", when=lambda a: a.checkpoint != a.resume),
        report_dir, _device_rule])

    se = sub.add_parser("eval", parents=[common], help="accuracy of a fitted map against its surface")
    se.add_argument("map")
    se.add_argument("--samples", type=count(1), default=100_000, help="surface samples (default 100000)")
    se.add_argument("--resolution", type=count(2, MAX_RESOLUTION), default=256,
                    help="export resolution used for the Chamfer distance")
    add_seed_option(se, 12345)
    add_device_option(se)
    se.add_argument("--json", action="store_true")
    se.set_defaults(func=cmd_eval, checks=[InputFile("map", "MAP"), _device_rule])

    sx = sub.add_parser("export", parents=[common], help="mesh with UVs of any result (OBJ+MTL+PNG, GLB or PLY)",
                        description="Write a result as a mesh with its UVs in [0, 1]²: a fitted map's φ over a "
                                    "triangulated disk, a prepared surface or parameterisation with its UVs, a map "
                                    "pair's source with the target's UVs, an atlas's or collection's shapes.")
    sx.add_argument("result", metavar="RESULT", help="a neuralatlas .npz result (or collection folder)")
    sx.add_argument("-o", "--output", required=True, help="output .obj (+ .mtl/.png), .glb or .ply")
    sx.add_argument("--resolution", type=count(2, MAX_RESOLUTION),
                    help="grid points across the domain of a map, atlas, collection or implicit surface, or the "
                         "texture side of a pair (default: the result's own)")
    sx.add_argument("--surface", metavar="MAP_OR_PREPARED",
                    help="the fitted map or prepared surface a parameterisation was computed on")
    sx.add_argument("--checker", action="store_true", help="texture the mesh with a checkerboard")
    sx.add_argument("--json", action="store_true")
    sx.set_defaults(func=cmd_export, checks=[InputFile("result", "RESULT", dir_ok=True), InputFile("surface"),
                                             ExportFile("output", "-o/--output")])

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
    spz.add_argument("--budget", type=positive(), default=120.0, help="seconds of optimisation (default 120)")
    spz.add_argument("--steps", type=count(1, MAX_STEPS), help="exact number of steps, 1..1e7 (overrides --budget)")
    add_seed_option(spz)
    add_device_option(spz)
    spz.add_argument("--json", action="store_true")
    add_export_options(spz)
    add_report_option(spz)
    spz.set_defaults(func=cmd_parametrize, checks=[InputFile("map", "MAP"), OutputFile(suffixes=(".npz",)),
                                                   ExportFile(), report_dir, _device_rule])


def _no_cut_with(args) -> None:
    from .checks import UsageError

    if args.cut_through and args.boundary != "circle":
        raise UsageError("--cut-through works with --boundary circle only")
    if args.cut_spread is not None and not args.cut_through:
        raise UsageError("--cut-spread shapes a cut through keypoints: give --cut-through too")
