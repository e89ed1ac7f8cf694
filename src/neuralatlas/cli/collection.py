"""``neuralatlas collection``: cycle-consistent maps between k ≥ 2 surfaces (and ``transfer DIR --from I --to J``)."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from .checks import MAX_STEPS, UsageError
from .common import (ExportFile, InputFile, OutputDir, OutputTransaction, Progress, add_cut_order_option,
                     add_cut_spread_option, add_device_option, add_export_options, add_seed_option, count, export_into,
                     map_for, ordered_cuts, positive, prepared_for_cut_spread, progress_enabled, report,
                     resolve_device, warn)

__all__ = ["register", "cmd_collection", "is_collection", "shape_index"]



def is_collection(path: str) -> bool:
    """True for a collection folder (or its collection.npz)."""
    from ..maps.collection import FILE_NAME

    p = Path(path)
    return (p.is_dir() and (p / FILE_NAME).is_file()) or p.name == FILE_NAME


def shape_index(col, value: str, option: str) -> int:
    """The shape ``value`` (an index or a name) of a collection; ``option`` names it in the error."""
    from ..errors import NeuralAtlasError

    names = col.names()
    if value in names:
        return names.index(value)
    try:
        i = int(value)
    except ValueError:
        i = -1
    if not 0 <= i < col.n_shapes:
        raise NeuralAtlasError(f"{option} {value}: not a shape of the collection (0..{col.n_shapes - 1} or "
                               f"{', '.join(names)})")
    return i


def _summary(m: dict) -> dict:
    keys = ("d_iso_median", "d_iso_mean", "flipped_fraction", "keypoint_error_rel", "heldout_keypoint_error_rel",
            "coverage", "cycle_error_rel_max", "cycle_error_rel_p99", "cycle_error_rel_mean", "seconds")
    return {k: m.get(k) for k in keys if m.get(k) is not None}


def _collection_rules(args) -> None:
    k = len(args.shapes)
    if k < 2:
        raise UsageError("give at least two meshes or fitted maps")
    for opt, files in (("--keypoints", args.keypoints), ("--cut-through", args.cut_through),
                       ("--heldout", args.heldout)):
        if files and len(files) != k:
            raise UsageError(f"{len(files)} {opt} files for {k} shapes: give one per shape, in order")
    if Path(args.output).suffix == ".npz":
        raise UsageError(f"{args.output}: the collection output is a folder (DIR/collection.npz, DIR/collection.png)")
    args.device = resolve_device(args.device)


def cmd_collection(args: argparse.Namespace) -> int:
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints
    from ..maps.collection import PICTURE_NAME, collection_preset, map_collection
    from ..viz.collection_sections import render_collection

    cuts = args.cut_through or args.keypoints
    out = Path(args.output)
    kps = [read_keypoints(p) for p in args.keypoints]
    counts = [len(x) for x in kps]
    if len(set(counts)) != 1:
        raise NeuralAtlasError("keypoint counts differ across shapes: " + ", ".join(
            f"{n} in {p}" for n, p in zip(counts, args.keypoints)))
    held = [read_keypoints(p) for p in args.heldout] if args.heldout else None
    if args.cut_through:
        cut_counts = [len(read_keypoints(p)) for p in args.cut_through]
        if len(set(cut_counts)) != 1:
            raise NeuralAtlasError("the shapes would be cut through different numbers of keypoints: " + ", ".join(
                f"{n} in {p}" for n, p in zip(cut_counts, args.cut_through)))
    over = {"energy": args.energy, "budget_s": args.budget}
    if args.steps is not None:
        over["steps"] = args.steps
    if args.shapes_per_step is not None:
        over["shapes_per_step"] = args.shapes_per_step
    if args.jacobians is not None:
        over["jacobians"] = args.jacobians
    if args.h_hidden is not None or args.h_layers is not None:
        from ..maps.surface_to_surface import pair_preset

        net = dict(pair_preset(args.preset).network)   # the preset's h (its Softplus β), resized
        net.update({key: v for key, v in (("hidden", args.h_hidden), ("layers", args.h_layers)) if v is not None})
        over["network"] = net
    cfg = collection_preset(args.preset, **over)
    t0 = time.perf_counter()
    notes: list[str] = []
    cuts = ordered_cuts(args.shapes, cuts, args.cut_order, notes)
    surfaces, spread = prepared_for_cut_spread(args.shapes, cuts, args.cut_spread, args.command_line, notes)
    maps = [map_for(p, c, args.fit_budget, args.seed, args.command_line, device=args.device, notes=notes,
                    cut_spread=args.cut_spread, surface=s) for p, c, s in zip(args.shapes, cuts, surfaces)]
    names = [Path(p).name.split(".")[0] for p in args.shapes]
    if len(set(names)) != len(names):
        names = [f"{i}_{n}" for i, n in enumerate(names)]
    with Progress("collection", enabled=progress_enabled(args), steps=args.steps, budget_s=args.budget) as bar:
        col = map_collection(maps, kps, cfg, seed=args.seed, heldout=held, baseline=args.baseline,
                             baseline_budget_s=args.baseline_budget, names=names, samples=args.samples,
                             callback=bar.step)
    col.meta["command"] = args.command_line
    if spread is not None:
        col.meta["cut_spread"] = spread
    m = col.meta["metrics"]
    doc = {"output": str(out), "file": str(out / "collection.npz"), "shapes": names, **_summary(m),
           "iterations": m["iterations"], "pairs_per_step": m["pairs_per_step"],
           "seconds_per_step": m["seconds_per_step"],
           "pairs": {key: {x: r.get(x) for x in ("d_iso_median", "flipped_fraction", "keypoint_error_rel",
                                                 "heldout_keypoint_error_rel") if x in r}
                     for key, r in m["pairs"].items()},
           "baselines": {name: {**_summary(b), "pairs": {key: {x: r.get(x) for x in (
               "d_iso_median", "flipped_fraction", "keypoint_error_rel", "heldout_keypoint_error_rel") if x in r}
               for key, r in b["pairs"].items()}} for name, b in (m.get("baselines") or {}).items()},
           "warnings": col.meta["warnings"], "cleaning": notes,
           **({"cut_spread": spread} if spread is not None else {})}
    for w in col.meta["warnings"]:
        warn(w)
    with OutputTransaction() as tx:
        stage = tx.folder(out)
        doc["file"] = str(tx.final(col.save(stage)))
        if not args.no_preview:
            doc["preview"] = str(tx.final(render_collection(col, stage / PICTURE_NAME)))
        if args.export:
            doc["exported"] = export_into(tx, col, args.export, checker=args.checker)
        if args.report:
            from .report import write_report_for

            doc["report"] = str(tx.final(write_report_for(col, tx.folder(args.report), args=args)))
    doc["total_seconds"] = round(time.perf_counter() - t0, 3)
    report(args, doc, _text)
    return 0


def _text(d: dict) -> str:
    def row(name, r):
        def f(key, fmt):
            v = r.get(key)
            return "-" if v is None else format(v, fmt)
        return (f"  {name:10s} {f('d_iso_median', '10.3f'):>10s} {f('flipped_fraction', '9.5f'):>9s} "
                f"{f('keypoint_error_rel', '.2e'):>10s} {f('heldout_keypoint_error_rel', '.2e'):>10s} "
                f"{f('cycle_error_rel_max', '.2e'):>10s}")
    lines = [f"collection of {len(d['shapes'])} shapes → {d['output']} in {d['seconds']:.1f} s "
             f"({d['iterations']} iterations, {d['pairs_per_step']} pairs per step)",
             f"  {'':10s} {'Diso med':>10s} {'flipped':>9s} {'kp err':>10s} {'held-out':>10s} {'cycle max':>10s}",
             row("ours", d)]
    for name, b in d.get("baselines", {}).items():
        lines.append(row(name, b))
    if d.get("preview"):
        lines.append(f"  picture   {d['preview']}")
    return "\n".join(lines)


def register(sub, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``collection`` sub-command to ``neuralatlas``'s sub-parsers."""
    from .report import add_report_option

    sc = sub.add_parser("collection", parents=[common], help="cycle-consistent low-distortion maps between k surfaces",
                        description="Optimise k maps g_i from one common domain to the shapes' disks so that every "
                                    "pairwise map F_i→j = φ_j ∘ g_j ∘ g_i⁻¹ ∘ φ_i⁻¹ has low distortion and meets the "
                                    "keypoints; cycle-consistent by construction. Writes DIR/collection.npz and "
                                    "DIR/collection.png; use `neuralatlas transfer DIR --from I --to J`.")
    sc.add_argument("shapes", nargs="+", metavar="MESH_OR_MAP", help="meshes or fitted maps (.npz), indexed 0..k-1")
    sc.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    sc.add_argument("--keypoints", nargs="+", required=True, metavar="FILE",
                    help="one keypoint file per shape, same count and order on every shape")
    sc.add_argument("--cut-through", nargs="+", metavar="FILE",
                    help="ordered keypoints to cut closed shapes through, one file per shape (default: --keypoints)")
    add_cut_order_option(sc)
    add_cut_spread_option(sc, auto=True)
    sc.add_argument("--heldout", nargs="+", metavar="FILE", help="keypoints only measured, one file per shape")
    sc.add_argument("--energy", choices=["iso", "conf"], default="iso")
    sc.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sc.add_argument("--jacobians", choices=["mesh", "fitted"],
                    help="J_φi in the distortion: the meshes' exact per-face Jacobians or the fitted maps' "
                         "(default: the preset's)")
    sc.add_argument("--budget", type=positive(), default=240.0, help="seconds for the g_i (default 240)")
    sc.add_argument("--steps", type=count(1, MAX_STEPS), help="exact number of steps, 1..1e7 (overrides --budget)")
    sc.add_argument("--shapes-per-step", type=count(2, 10_000),
                    help="shapes drawn per step, all their pairs used (default 4)")
    sc.add_argument("--h-hidden", type=count(1, 65_536), help="width of each h_i (default 128, the paper's)")
    sc.add_argument("--h-layers", type=count(1, 1_000), help="hidden layers of each h_i (default 4, the paper's)")
    sc.add_argument("--samples", type=count(1), default=50_000, help="surface samples per pair for the figures")
    sc.add_argument("--fit-budget", type=positive(), default=20.0, help="seconds per surface fit when given meshes")
    sc.add_argument("--baseline", choices=["pairwise", "proxy", "none"], default="pairwise",
                    help="independent pairwise maps composed around the cycles (default), proxy rotations only, "
                         "or none (the proxy is measured with pairwise too)")
    sc.add_argument("--baseline-budget", type=positive(),
                    help="seconds per pairwise baseline map (default: --budget split over the k(k-1) pairs)")
    add_seed_option(sc)
    add_device_option(sc)
    sc.add_argument("--no-preview", action="store_true", help="skip collection.png")
    sc.add_argument("--json", action="store_true")
    add_export_options(sc)
    add_report_option(sc)
    sc.set_defaults(func=cmd_collection, checks=[
        InputFile("shapes", "MESH_OR_MAP"), InputFile("keypoints"), InputFile("cut_through"), InputFile("heldout"),
        OutputDir("output", "-o/--output", files=("collection.npz", "collection.png")), ExportFile(), OutputDir("report", "--report", files=("report.html",)), _collection_rules])
    return sc
