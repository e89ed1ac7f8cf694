"""Two surfaces: ``map`` (a keypoint-constrained low-distortion map) and ``transfer`` (points, dense, texture)."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from .checks import MAX_STEPS, UsageError
from .common import (Distinct, ExportFile, InputFile, InputPath, OutputDir, OutputFile, OutputTransaction, Progress,
                     add_cut_order_option, add_cut_spread_option, add_device_option, add_export_options,
                     add_seed_option, count, deprecated_alias, export_into, map_for, ordered_cuts, positive,
                     prepared_for_cut_spread, preview_path, print_json, progress_enabled, report, resolve_device,
                     warn)

__all__ = ["register", "cmd_map", "cmd_transfer", "transfer_with_pair"]


# ----------------------------------------------------------------------------
# map
# ----------------------------------------------------------------------------
def _map_rules(args) -> None:
    if (args.target is None) == (args.tgt is None):
        raise UsageError("give either a target mesh/map TGT or --target catenoid|enneper|peano")
    if bool(args.keypoints_src) != bool(args.keypoints_tgt):
        raise UsageError("give both --keypoints-src and --keypoints-tgt, or neither")
    if bool(args.heldout_src) != bool(args.heldout_tgt):
        raise UsageError("give both --heldout-src and --heldout-tgt, or neither")
    if args.target is not None and (args.keypoints_tgt or args.cut_through_tgt or args.heldout_tgt):
        raise UsageError("--target names an analytic surface: its keypoints cannot be given as files")
    if args.cut_spread is not None and not (args.keypoints_src or args.cut_through_src):
        raise UsageError("--cut-spread shapes a cut through keypoints: give --keypoints-src/-tgt or "
                         "--cut-through-src/-tgt")
    args.device = resolve_device(args.device)


def cmd_map(args: argparse.Namespace) -> int:
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints
    from ..maps.analytic import analytic_target
    from ..maps.pair import map_surfaces
    from ..maps.surface_to_surface import pair_preset

    t0 = time.perf_counter()
    # every input is read before any surface is fitted
    kps = read_keypoints(args.keypoints_src) if args.keypoints_src else None
    kpt = read_keypoints(args.keypoints_tgt) if args.keypoints_tgt else None
    if kps is not None and len(kps) != len(kpt):
        raise NeuralAtlasError(f"keypoint counts differ: {len(kps)} in {args.keypoints_src}, "
                               f"{len(kpt)} in {args.keypoints_tgt}")
    held = (read_keypoints(args.heldout_src), read_keypoints(args.heldout_tgt)) if args.heldout_src else None
    if args.target is None and not any(str(p).endswith(".npz") for p in (args.src, args.tgt)):
        # two meshes to cut: the cuts' keypoint counts are checked before either is prepared
        files = [args.cut_through_src or args.keypoints_src, args.cut_through_tgt or args.keypoints_tgt]
        counts = [len(read_keypoints(f)) if f else 0 for f in files]
        if counts[0] != counts[1]:
            raise NeuralAtlasError(f"the two meshes would be cut through different numbers of keypoints "
                                   f"({counts[0]} and {counts[1]}): give the same rows for the source and the target")
    cfg = pair_preset(args.preset, energy=args.energy, budget_s=args.budget,
                      **({"steps": args.steps} if args.steps is not None else {}),
                      **({"jacobians": args.jacobians} if args.jacobians else {}))
    notes: list[str] = []
    cut_src, cut_tgt = args.cut_through_src or args.keypoints_src, args.cut_through_tgt or args.keypoints_tgt
    if args.cut_spread is not None and any(str(p).endswith(".npz") for p in (args.src, args.tgt)):
        warn("--cut-spread only shapes the cut of a mesh: a prepared surface or fitted map is cut already"
             + ("" if args.cut_spread != "auto" else "; auto compares two meshes, so the meshes keep α = 0"))
    surfaces, spread = [None, None], None
    if args.target is None:
        cut_src, cut_tgt = ordered_cuts([args.src, args.tgt], [cut_src, cut_tgt], args.cut_order, notes)
        surfaces, spread = prepared_for_cut_spread([args.src, args.tgt], [cut_src, cut_tgt], args.cut_spread,
                                                   args.command_line, notes)
    src = map_for(args.src, cut_src, args.fit_budget, args.seed, args.command_line, device=args.device, notes=notes,
                  cut_spread=args.cut_spread, surface=surfaces[0])
    tgt = (analytic_target(args.target) if args.target else
           map_for(args.tgt, cut_tgt, args.fit_budget, args.seed, args.command_line, device=args.device, notes=notes,
                   cut_spread=args.cut_spread, surface=surfaces[1]))
    with Progress("map", enabled=progress_enabled(args), steps=args.steps, budget_s=args.budget) as bar:
        pair = map_surfaces(src, tgt, kps, kpt, cfg, seed=args.seed, heldout=held, callback=bar.step)
    pair.meta["command"] = args.command_line
    if spread is not None:
        pair.meta["cut_spread"] = spread
    doc = {"output": args.output, **pair.meta["metrics"], "warnings": pair.meta["warnings"], "cleaning": notes,
           **({"cut_spread": spread} if spread is not None else {})}
    for w in pair.meta["warnings"]:
        warn(w)
    with OutputTransaction() as tx:
        pair.save(tx.path(args.output))
        if not args.no_preview:
            from ..viz.maps import render_pair

            render_pair(pair, tx.path(preview_path(Path(args.output))))
            doc["preview"] = str(preview_path(Path(args.output)))
        if args.export:
            doc["exported"] = export_into(tx, pair, args.export, checker=args.checker)
        if args.report:
            from .report import write_report_for

            doc["report"] = str(tx.final(write_report_for(pair, tx.folder(args.report), args=args)))
    doc["total_seconds"] = round(time.perf_counter() - t0, 3)
    report(args, doc, _map_text)
    return 0


def _map_text(d: dict) -> str:
    def row(name, r):
        kp = r.get("keypoint_error_rel")
        return (f"  {name:8s} {r['d_iso_median']:10.3f} {r['d_iso_mean']:10.3f} {r['d_conf_median']:10.3f} "
                f"{100 * r['flipped_fraction']:8.3f}% {'-' if kp is None else f'{kp:.2e}':>10s} {r['coverage']:8.3f}")

    def vrow(name, r):
        if r.get("vm_sd_mean") is None:
            return f"  {name:8s} (not measured)"
        return (f"  {name:8s} {r['vm_sd_median']:10.3f} {r['vm_sd_mean']:10.3f} {r['vm_sd_p99']:10.1f} "
                f"{100 * r['vm_flipped_area']:8.3f}% {100 * r['vm_collapsed_area']:9.3f}% {r['vm_coverage']:8.3f}")

    lines = [f"mapped {d['output']} in {d['seconds']:.1f} s ({d['iterations']} iterations)",
             "  samples through the map:",
             f"  {'':8s} {'Diso med':>10s} {'Diso mean':>10s} {'Dconf med':>10s} {'flipped':>9s} "
             f"{'kp err':>10s} {'coverage':>8s}", row("ours", d), row("proxy", d["proxy"])]
    if d.get("vm_sd_mean") is not None:  # the inter-surface metric of the vertex map (unit-area shapes)
        lines += ["  vertex map (source triangles onto their vertices' images, unit area):",
                  f"  {'':8s} {'SD med':>10s} {'SD mean':>10s} {'SD p99':>10s} {'flipped':>9s} {'collapsed':>10s} "
                  f"{'coverage':>8s}", vrow("ours", d), vrow("proxy", d["proxy"])]
    vs = d.get("vertex_start")
    if vs and len(vs.get("candidates", {})) > 1:
        scores = ", ".join(f"{k} {v['objective']:.4g}" for k, v in vs["candidates"].items())
        lines.append(f"  vertices  stage started from the {vs['map']} map (objective at the start: {scores})")
    if d.get("lr_reductions"):
        lines.append(f"  guard     {d['lr_reductions']} step(s) undone, step size halved each time")
    return "\n".join(lines + [f"  cleaning  {c}" for c in d.get("cleaning", [])])


# ----------------------------------------------------------------------------
# transfer
# ----------------------------------------------------------------------------
def cmd_transfer(args: argparse.Namespace) -> int:
    from ..io.npzfile import read_meta
    from ..maps.pair import SurfacePair
    from .collection import is_collection

    if is_collection(args.map):  # a collection folder: --from I --to J
        return _transfer_from_collection(args)
    if read_meta(args.map).get("kind") == "surface_atlas":  # q = φ_J(ψ_I(p))
        return _transfer_atlas(args)
    return transfer_with_pair(SurfacePair.load(args.map), args, {})


def _transfer_from_collection(args: argparse.Namespace) -> int:
    from ..errors import NeuralAtlasError
    from ..maps.collection import SurfaceCollection
    from .collection import shape_index

    col = SurfaceCollection.load(args.map)
    src, dst = args.from_shape, args.to_shape
    if src is None or dst is None:
        raise NeuralAtlasError(f"{args.map} is a collection of {col.n_shapes} shapes: give --from I and --to J "
                               f"(0..{col.n_shapes - 1})")
    src, dst = shape_index(col, str(src), "--from"), shape_index(col, str(dst), "--to")
    return transfer_with_pair(col.pair(src, dst), args, {"from": src, "to": dst})


def _transfer_rules(args) -> None:
    if Path(args.map).is_dir() and not (Path(args.map) / "collection.npz").is_file():
        raise UsageError(f"{args.map}: is a folder without a collection.npz, expected a map pair, an atlas or a "
                         "collection folder")
    if args.points is None and args.dense is None and args.texture_out is None:
        raise UsageError("give --points FILE, --dense OUT.npz or --texture-out DIR")
    if args.texture_out is not None and Path(args.texture_out).suffix.lower() in (".obj", ".glb", ".ply", ".png") \
            and not Path(args.texture_out).is_dir():
        raise UsageError(f"{args.texture_out}: --texture-out is a folder (it gets transfer.obj/.mtl/.png/.glb); "
                         "give a folder name")
    if args.texture is not None and args.texture_out is None:
        raise UsageError("--texture IMAGE is baked into --texture-out DIR: give that folder too")
    if args.texture is not None:  # a bad image fails before any work
        from .common import read_image

        args.texture_image = read_image(args.texture, "texture")[..., :3]


def transfer_with_pair(pair, args: argparse.Namespace, doc: dict) -> int:
    """--points / --dense / --texture-out through one pair map (also a collection's induced pair)."""
    from ..io.keypoints import read_keypoints
    from ..io.npzfile import write_npz

    dense, texture_out = getattr(args, "dense", None), getattr(args, "texture_out", None)
    if args.points is not None:
        doc["points"] = pair.transfer(read_keypoints(args.points))
    with OutputTransaction() as tx:
        if dense is not None:
            c = pair.dense_correspondence()
            write_npz(tx.path(dense), kind="correspondence", version=1, arrays=c,
                      descriptions={"source_vertex": "#N source input-vertex ids",
                                    "target_xyz": "#N by 3 target points (target's original coordinates)",
                                    "target_face": "#N target input-face ids",
                                    "target_vertices": "#N by 3 input-vertex ids of those faces",
                                    "barycentric": "#N by 3 barycentric coordinates w.r.t. target_vertices"},
                      meta={"map": args.map, **{k: v for k, v in doc.items() if k in ("from", "to")}})
            doc["dense"] = dense
        if texture_out is not None:
            image = getattr(args, "texture_image", None)
            written = pair.transfer_texture(tx.folder(texture_out), texture=image)
            doc["texture"] = _final_paths(tx, written)
    _print_transfer(doc, args)
    return 0


def _final_paths(tx, o):
    if isinstance(o, dict):
        return {k: _final_paths(tx, v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_final_paths(tx, v) for v in o]
    if isinstance(o, (str, Path)):
        return str(tx.final(o))
    return o


def _print_transfer(doc: dict, args: argparse.Namespace) -> None:
    if args.json or "points" not in doc:
        print_json(doc)
    else:
        for p in doc["points"]:
            print(" ".join(f"{x:.9g}" for x in p["xyz"]))


def _transfer_atlas(args: argparse.Namespace) -> int:
    from ..atlas.result import SurfaceAtlas, transfer_keypoints
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints

    atlas = SurfaceAtlas.load(args.map)
    src, dst = args.from_shape, args.to_shape
    if src is None or dst is None:
        raise NeuralAtlasError(f"{args.map} is an atlas of {len(atlas.shapes)} shapes: give --from I and --to J")
    if args.points is None:
        raise NeuralAtlasError("an atlas transfers --points FILE (--dense and --texture-out are for maps)")
    i, j = atlas.shape_index(str(src)), atlas.shape_index(str(dst))
    doc = {"from": i, "to": j, "points": transfer_keypoints(atlas, i, j, read_keypoints(args.points))}
    _print_transfer(doc, args)
    return 0


# ----------------------------------------------------------------------------
# the parsers
# ----------------------------------------------------------------------------
def register(sub, common) -> None:
    """Add ``map`` and ``transfer``."""
    from .report import add_report_option

    sm = sub.add_parser("map", parents=[common], help="keypoint-constrained low-distortion map between two surfaces",
                        description="Optimise h: Ω → Ω so that f ∘ φ = ψ ∘ h minimises the distortion of f (Eq. 8).")
    sm.add_argument("src", help="source mesh or fitted map (.npz)")
    sm.add_argument("tgt", nargs="?", help="target mesh or fitted map (or use --target)")
    sm.add_argument("-o", "--output", required=True, help="output pair .npz (a PNG preview is written next to it)")
    sm.add_argument("--target", choices=["catenoid", "enneper", "peano"], help="an analytic target surface")
    sm.add_argument("--keypoints-src", metavar="FILE", help="keypoints of the source (vertex ids, x y z or .vts)")
    sm.add_argument("--keypoints-tgt", metavar="FILE", help="the corresponding keypoints of the target")
    sm.add_argument("--cut-through-src", metavar="FILE",
                    help="ordered keypoints to cut a closed source through (default: --keypoints-src)")
    sm.add_argument("--cut-through-tgt", metavar="FILE",
                    help="ordered keypoints to cut a closed target through (default: --keypoints-tgt)")
    deprecated_alias(sm, "--cut-src", "--cut-through-src", "cut_through_src")
    deprecated_alias(sm, "--cut-tgt", "--cut-through-tgt", "cut_through_tgt")
    add_cut_order_option(sm)
    add_cut_spread_option(sm, auto=True)
    sm.add_argument("--heldout-src", metavar="FILE", help="keypoints used only to measure the error")
    sm.add_argument("--heldout-tgt", metavar="FILE")
    sm.add_argument("--energy", choices=["iso", "conf"], default="iso")
    sm.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sm.add_argument("--jacobians", choices=["mesh", "fitted"],
                    help="J_φ, J_ψ in the distortion: the meshes' exact per-face Jacobians (the map transfer "
                         "delivers; fast's default) or the fitted maps' (the paper's formulation; paper's default)")
    sm.add_argument("--budget", type=positive(), default=120.0, help="seconds for h (default 120)")
    sm.add_argument("--fit-budget", type=positive(), default=20.0,
                    help="seconds per surface fit when given meshes (default 20)")
    sm.add_argument("--steps", type=count(1, MAX_STEPS),
                    help="exact number of steps for h, 1..1e7, in each stage of the preset (the fast preset: the "
                         "MLP stage, then as many in the vertex stage)")
    add_seed_option(sm)
    add_device_option(sm)
    sm.add_argument("--no-preview", action="store_true")
    sm.add_argument("--json", action="store_true")
    add_export_options(sm)
    add_report_option(sm)
    sm.set_defaults(func=cmd_map, checks=[
        InputFile("src", "SRC"), InputFile("tgt", "TGT"),
        *(InputFile(d) for d in ("keypoints_src", "keypoints_tgt", "cut_through_src", "cut_through_tgt",
                                 "heldout_src", "heldout_tgt")),
        OutputFile(suffixes=(".npz",), also=lambda a, p: [] if a.no_preview else [preview_path(p)]),
        ExportFile(), OutputDir("report", "--report", files=("report.html",)), _map_rules])

    st = sub.add_parser("transfer", parents=[common], help="send source points through a map",
                        description="Send points of the source through a map pair, a collection (--from I --to J) "
                                    "or an atlas; or write every source vertex's target point (--dense), or the "
                                    "source mesh carrying the target's texture (--texture-out).")
    st.add_argument("map", help="a map pair .npz, a collection folder or an atlas .npz")
    st.add_argument("--points", metavar="FILE", help="vertex ids, x y z points or .vts of the source")
    st.add_argument("--dense", metavar="OUT.npz", help="write every source vertex's target point to this .npz")
    st.add_argument("--texture-out", metavar="DIR",
                    help="write the source mesh with the target's texture baked into its UVs (OBJ+MTL+PNG, GLB)")
    st.add_argument("--texture", metavar="IMAGE",
                    help="the target texture to bake (default: the target's own, else a checkerboard)")
    st.add_argument("--from", dest="from_shape", metavar="I", help="source shape of a collection (index or name)")
    st.add_argument("--to", dest="to_shape", metavar="J", help="target shape of a collection (index or name)")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_transfer, checks=[
        InputPath("map", "MAP"), InputFile("points"), InputFile("texture"), OutputFile("dense", "--dense", suffixes=(".npz",)),
        OutputDir("texture_out", "--texture-out"), Distinct("map", "points", "dense", "texture_out"),
        _transfer_rules])
