"""``neuralatlas implicit``, ``render`` and ``prune``: textured neural implicit surfaces from the command line."""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from .checks import MAX_RESOLUTION, MAX_STEPS, MAX_THREADS
from .common import (read_image, InputFile, OutputDir, OutputFile, OutputTransaction, Progress, add_device_option,
                     add_seed_option, call_with_device, count, deprecated_alias, finite, positive, preview_path,
                     print_json, progress_enabled, resolve_device)

__all__ = ["register", "cmd_implicit", "cmd_render", "cmd_prune"]


def _out(doc: dict, args, text: str) -> None:
    if args.json:
        print_json(doc)
    else:
        print(text)


def _loadavg():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        return None


def _round(d):
    if isinstance(d, float):
        return float(f"{d:.6g}")
    if isinstance(d, dict):
        return {k: _round(v) for k, v in d.items()}
    return d


def _write_report(surf, args, directory=None):
    from ..implicit.report import add_implicit_surface_sections
    from ..viz.report import Report

    rep = Report(f"neuralatlas {args.command}: {Path(args.output).name}", command=args.command_line,
                 parameters={k: v for k, v in vars(args).items() if k not in ("func", "command_line", "checks")})
    add_implicit_surface_sections(rep, surf)
    return rep.write(directory or args.report)


def cmd_implicit(args: argparse.Namespace) -> int:
    from ..implicit import fit_implicit, preset, render

    overrides = {}
    if args.budget is not None:
        overrides["budget_s"] = args.budget
    if args.steps is not None:
        overrides["steps"] = args.steps
    if args.no_baselines:
        overrides["baselines"] = False
    if args.samples is not None:
        overrides["sdf_points"] = overrides["uv_points"] = args.samples
    cfg = preset(args.preset, **overrides)
    t0 = time.perf_counter()
    with Progress("implicit", enabled=progress_enabled(args), budget_s=cfg.budget_s if args.steps is None else None
                  ) as bar:
        surf = call_with_device(fit_implicit, args.device, args.mesh, cfg, texture=args.texture, atlas=args.atlas,
                                seed=args.seed, threads=args.threads, command=args.command_line,
                                progress=bar.message if bar.enabled else None)
    seconds = time.perf_counter() - t0
    surf.meta["seconds"]["total"] = round(seconds, 3)
    out = Path(args.output)
    with OutputTransaction() as tx:
        tmp = tx.path(out)
        surf.save(tmp)
        m = surf.metrics
        doc = {"output": str(out), "preset": cfg.name,
               **{k: m[k] for k in ("sdf_surface_error_rel", "sdf_surface_error_max_rel", "chamfer_rel", "chart_accuracy",
                                    "uv_mae", "uv_mae_true_chart", "color_mae", "charts", "bytes", "sdf_bytes",
                                    "input_bytes", "texture_bytes", "compression_ratio")},
               "file_bytes": tmp.stat().st_size, "seconds": round(seconds, 3),
               "seconds_sdf": surf.meta["training"]["sdf"]["seconds"],
               "atlas": surf.meta["provenance"]["atlas"], "texture_is_default": surf.meta["texture_is_default"],
               "baselines": m["baselines"], "load_average": _loadavg()}
        if not args.no_preview:
            from PIL import Image

            png = preview_path(out)
            r = render(surf, size=(256, 256), view=tuple(args.view), threads=args.threads)
            Image.fromarray(r.image).save(tx.path(png), format="PNG")
            doc["preview"] = str(png)
        if args.export_obj:
            target = Path(args.export_obj)
            doc["mesh"] = str(tx.final(surf.export_obj(tx.folder(target.parent) / target.name)))
        if args.report:
            doc["report"] = str(tx.final(_write_report(surf, args, tx.folder(args.report))))
    doc = _round(doc)
    b = doc["baselines"]
    text = "\n".join([
        f"implicit surface {doc['output']} in {doc['seconds']:.1f} s ({doc['charts']} charts, atlas from {doc['atlas']})",
        f"  geometry  surface error {doc['sdf_surface_error_rel']:.2e} (max {doc['sdf_surface_error_max_rel']:.2e}), "
        f"Chamfer {doc['chamfer_rel']:.2e} (relative to the diagonal)",
        f"  ours      chart accuracy {doc['chart_accuracy']:.3f}, uv MAE {doc['uv_mae']:.4f}, colour MAE "
        f"{doc['color_mae']:.4f}",
        *(f"  {k:9s} uv MAE {v['uv_mae'] if v['uv_mae'] is None else round(v['uv_mae'], 4)}, colour MAE "
          f"{v['color_mae']:.4f}" for k, v in b.items()),
        f"  size      {doc['bytes']} bytes of weights vs {doc['input_bytes']} bytes of OBJ "
        f"(1:{doc['compression_ratio']:.1f})",
    ] + ([f"  preview   {doc['preview']}"] if doc.get("preview") else []))
    _out(doc, args, text)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from PIL import Image

    from ..implicit import ImplicitSurface, render

    surf = ImplicitSurface.load(args.result)
    tex = read_image(args.texture, "texture") if args.texture else None
    nmap = read_image(args.normal_map, "normal map") if args.normal_map else None
    r = call_with_device(render, args.device, surf, view=tuple(args.view), size=tuple(args.size), texture=tex,
                         normal_map=nmap, mode=args.mode, threads=args.threads)
    out = Path(args.output)
    with OutputTransaction() as tx:
        Image.fromarray(r.image).save(tx.path(out), format="PNG")
    doc = {"output": str(out), "seconds": round(r.seconds, 3), "size": list(args.size), "view": list(args.view),
           "mode": args.mode, "hit_fraction": round(float(r.hit.mean()), 4), "steps": r.steps,
           "normal_mapping": nmap is not None, "texture_edited": tex is not None, "load_average": _loadavg()}
    _out(doc, args, f"rendered {out} ({args.size[0]} × {args.size[1]}) in {r.seconds:.2f} s")
    return 0


def cmd_prune(args: argparse.Namespace) -> int:
    from ..implicit import ImplicitSurface, PruneConfig, prune_implicit

    surf = ImplicitSurface.load(args.result)
    cfg = PruneConfig(amount=args.amount, rounds=args.rounds, retrain_s=args.retrain_budget, steps=args.steps)
    t0 = time.perf_counter()
    with Progress("prune", enabled=progress_enabled(args)) as bar:
        pruned, rows = call_with_device(prune_implicit, args.device, surf, cfg, mesh=args.mesh, seed=args.seed,
                                        threads=args.threads, progress=bar.message if bar.enabled else None)
    out = Path(args.output)
    report = None
    with OutputTransaction() as tx:
        tmp = tx.path(out)
        pruned.save(tmp)
        file_bytes = tmp.stat().st_size
        if args.report:
            report = tx.final(_write_report(pruned, args, tx.folder(args.report)))
    doc = _round({"output": str(out), "amount": args.amount, "sparsity": pruned.sparsity(),
                  "bytes": pruned.bytes(), "bytes_sparse": pruned.bytes(sparse=True), "file_bytes": file_bytes,
                  "rounds": rows, "seconds": round(time.perf_counter() - t0, 3), "load_average": _loadavg()})
    if report is not None:
        doc["report"] = str(report)
    _out(doc, args, f"pruned {out}: {100 * doc['sparsity']:.0f}% of the weights are zero, "
                    f"{doc['bytes_sparse']} bytes sparse; chart accuracy {rows[-1]['chart_accuracy']:.3f}, "
                    f"uv MAE {rows[-1]['uv_mae']:.4f} (before: {rows[0]['chart_accuracy']:.3f}, {rows[0]['uv_mae']:.4f})")
    return 0


def _device_rule(args) -> None:
    args.device = resolve_device(args.device)


def _threads(p) -> None:
    p.add_argument("--threads", type=count(0, MAX_THREADS), default=1,
                   help="torch threads (default 1: fastest on a busy CPU; 0 = torch's default)")


def _view(p) -> None:
    p.add_argument("--view", type=finite(-3600.0, 3600.0), nargs=2, default=[30.0, 15.0], metavar=("AZ", "EL"),
                   help="camera azimuth and elevation in degrees")


def register(sub, common) -> None:
    """Add the ``implicit``, ``render`` and ``prune`` sub-commands to an argparse sub-parser set."""
    si = sub.add_parser("implicit", parents=[common], help="neural implicit surface with a chart-decomposed UV map",
                        description="Overfit an SDF network (OverfitSDF) to a mesh, plus a chart classifier and a "
                                    "chart-conditioned UV network (and the OverfitColor / single-UV baselines).")
    si.add_argument("mesh", help="triangle mesh (watertight, or with small holes); its UV atlas is used, else xatlas")
    si.add_argument("--texture", help="texture image overriding the mesh's own (the mesh must have UVs)")
    si.add_argument("-o", "--output", required=True, help="output .npz (a 256² preview PNG is written next to it)")
    si.add_argument("--preset", choices=["fast", "paper"], default="fast")
    si.add_argument("--budget", type=positive(), help="seconds for sampling and all fits (fast: 90, paper: 1800)")
    si.add_argument("--steps", type=count(1, MAX_STEPS), help="exact steps per network, 1..1e7 (reproducible; "
                                                             "overrides --budget)")
    si.add_argument("--samples", type=count(1, 100_000_000),
                    help="training samples per network (fast: 150000, paper: 10^6)")
    deprecated_alias(si, "--points", "--samples", "samples", type=count(1, 100_000_000))
    si.add_argument("--atlas", choices=["auto", "file", "xatlas", "disk"], default="auto",
                    help="UV atlas: the file's, else xatlas, else the prepared disk map (auto); or force one")
    si.add_argument("--no-baselines", action="store_true", help="skip OverfitColor and the single UV net")
    add_seed_option(si)
    add_device_option(si)
    _threads(si)
    _view(si)
    si.add_argument("--export-obj", metavar="FILE",
                    help="also write the marching-cubes mesh with predicted UVs (OBJ+MTL+PNG)")
    si.add_argument("--report", metavar="DIR", help="also write DIR/report.html (renders, baselines, sizes)")
    si.add_argument("--no-preview", action="store_true")
    si.add_argument("--json", action="store_true")
    si.set_defaults(func=cmd_implicit, checks=[
        InputFile("mesh", "MESH"), InputFile("texture"),
        OutputFile(suffixes=(".npz",), also=lambda a, p: [] if a.no_preview else [preview_path(p)]),
        OutputFile("export_obj", "--export-obj", suffixes=(".obj",),
                   also=lambda a, p: [p.with_suffix(".mtl"), p.with_suffix(".png")]),
        OutputDir("report", "--report", files=("report.html",)), _device_rule])

    sr = sub.add_parser("render", parents=[common], help="sphere-trace an implicit surface (diffuse/normal mapping)")
    sr.add_argument("result", metavar="OUT", help="an implicit surface .npz")
    sr.add_argument("-o", "--output", required=True, help="output PNG")
    sr.add_argument("--texture", help="texture image replacing the stored one (texture editing)")
    sr.add_argument("--normal-map", help="tangent-space normal map in the same atlas")
    _view(sr)
    sr.add_argument("--size", type=count(1, MAX_RESOLUTION), nargs=2, default=[512, 512], metavar=("W", "H"),
                    help="image size in pixels, 1..8192 each (default 512 512)")
    sr.add_argument("--mode", choices=["ours", "overfit_color", "single_uv", "normals", "shape"], default="ours")
    _threads(sr)
    add_device_option(sr)
    sr.add_argument("--json", action="store_true")
    sr.set_defaults(func=cmd_render, checks=[
        InputFile("result", "OUT"), InputFile("texture"), InputFile("normal_map"),
        OutputFile(suffixes=(".png",)), _device_rule])

    sp = sub.add_parser("prune", parents=[common], help="magnitude pruning with retraining of an implicit surface")
    sp.add_argument("result", metavar="OUT", help="an implicit surface .npz")
    sp.add_argument("--amount", type=finite(0.0, 1.0, hi_open=True), required=True,
                    help="final fraction of zero weights, in [0, 1)")
    sp.add_argument("-o", "--output", required=True)
    sp.add_argument("--rounds", type=count(1, 1000), default=3)
    sp.add_argument("--retrain-budget", type=positive(), default=20.0, help="seconds of retraining per round")
    sp.add_argument("--steps", type=count(1, MAX_STEPS), help="exact retraining steps per network and round")
    sp.add_argument("--mesh", help="the input mesh (default: the path recorded in OUT)")
    add_seed_option(sp)
    add_device_option(sp)
    _threads(sp)
    sp.add_argument("--report", metavar="DIR", help="also write DIR/report.html with the per-round table")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_prune, checks=[
        InputFile("result", "OUT"), InputFile("mesh"), OutputFile(suffixes=(".npz",)),
        OutputDir("report", "--report", files=("report.html",)), _device_rule])
