"""``neuralatlas collection``: cycle-consistent maps between k ≥ 2 surfaces (and ``transfer DIR --from I --to J``)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["register", "cmd_collection", "transfer_from_collection", "is_collection"]


def is_collection(path: str) -> bool:
    """True for a collection folder (or its collection.npz)."""
    from ..maps.collection import FILE_NAME

    p = Path(path)
    return (p.is_dir() and (p / FILE_NAME).is_file()) or p.name == FILE_NAME


def _shape_index(col, value: str, option: str) -> int:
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


def transfer_from_collection(args: argparse.Namespace) -> int:
    """``transfer DIR --from I --to J --points FILE``: prints what the pairwise ``transfer`` prints."""
    from ..errors import NeuralAtlasError
    from ..maps.collection import SurfaceCollection
    from .main import _transfer_with_pair

    col = SurfaceCollection.load(args.map)
    src, dst = getattr(args, "from_shape", None), getattr(args, "to_shape", None)
    if src is None or dst is None:
        raise NeuralAtlasError(f"{args.map} is a collection of {col.n_shapes} shapes: give --from I and --to J "
                               f"(0..{col.n_shapes - 1})")
    src, dst = _shape_index(col, str(src), "--from"), _shape_index(col, str(dst), "--to")
    return _transfer_with_pair(col.pair(src, dst), args, {"from": src, "to": dst})


def _summary(m: dict) -> dict:
    keys = ("d_iso_median", "d_iso_mean", "flipped_fraction", "keypoint_error_rel", "heldout_keypoint_error_rel",
            "coverage", "cycle_error_rel_max", "cycle_error_rel_p99", "cycle_error_rel_mean", "seconds")
    return {k: m.get(k) for k in keys if m.get(k) is not None}


def cmd_collection(args: argparse.Namespace) -> int:
    from ..errors import NeuralAtlasError
    from ..io.keypoints import read_keypoints
    from ..maps.collection import PICTURE_NAME, collection_preset, map_collection, render_collection
    from .main import _map_for, _report

    k = len(args.shapes)
    if k < 2:
        raise NeuralAtlasError("give at least two meshes or fitted maps")
    if len(args.keypoints) != k:
        raise NeuralAtlasError(f"{len(args.keypoints)} --keypoints files for {k} shapes: give one per shape, in order")
    cuts = args.cut_through or args.keypoints
    if len(cuts) != k:
        raise NeuralAtlasError(f"{len(cuts)} --cut-through files for {k} shapes: give one per shape, in order")
    if args.heldout and len(args.heldout) != k:
        raise NeuralAtlasError(f"{len(args.heldout)} --heldout files for {k} shapes: give one per shape, in order")
    out = Path(args.output)
    if out.suffix == ".npz":
        raise NeuralAtlasError(f"{out}: the collection output is a folder (DIR/collection.npz, DIR/collection.png)")
    kps = [read_keypoints(p) for p in args.keypoints]
    counts = [len(x) for x in kps]
    if len(set(counts)) != 1:
        raise NeuralAtlasError("keypoint counts differ across shapes: " + ", ".join(
            f"{n} in {p}" for n, p in zip(counts, args.keypoints)))
    held = [read_keypoints(p) for p in args.heldout] if args.heldout else None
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
        net.update({k: v for k, v in (("hidden", args.h_hidden), ("layers", args.h_layers)) if v is not None})
        over["network"] = net
    cfg = collection_preset(args.preset, **over)
    t0 = time.perf_counter()
    maps = [_map_for(p, c, args.fit_budget, args.seed, args.command_line) for p, c in zip(args.shapes, cuts)]
    names = [Path(p).name.split(".")[0] for p in args.shapes]
    if len(set(names)) != len(names):
        names = [f"{i}_{n}" for i, n in enumerate(names)]
    col = map_collection(maps, kps, cfg, seed=args.seed, heldout=held, baseline=args.baseline,
                         baseline_budget_s=args.baseline_budget, names=names, samples=args.samples)
    col.meta["command"] = args.command_line
    path = col.save(out)
    m = col.meta["metrics"]
    doc = {"output": str(out), "file": str(path), "shapes": names, **_summary(m),
           "iterations": m["iterations"], "pairs_per_step": m["pairs_per_step"],
           "seconds_per_step": m["seconds_per_step"],
           "pairs": {key: {x: r.get(x) for x in ("d_iso_median", "flipped_fraction", "keypoint_error_rel",
                                                 "heldout_keypoint_error_rel") if x in r}
                     for key, r in m["pairs"].items()},
           "baselines": {name: {**_summary(b), "pairs": {key: {x: r.get(x) for x in (
               "d_iso_median", "flipped_fraction", "keypoint_error_rel", "heldout_keypoint_error_rel") if x in r}
               for key, r in b["pairs"].items()}} for name, b in (m.get("baselines") or {}).items()},
           "warnings": col.meta["warnings"]}
    for w in col.meta["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if not args.no_preview:
        doc["preview"] = str(render_collection(col, out / PICTURE_NAME))
    if args.report:
        from .report import write_report_for

        doc["report"] = str(write_report_for(col, args.report, args=args))
    doc["total_seconds"] = round(time.perf_counter() - t0, 3)
    _report(args, doc, _text)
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
    sc.add_argument("--heldout", nargs="+", metavar="FILE", help="keypoints only measured, one file per shape")
    sc.add_argument("--energy", choices=["iso", "conf"], default="iso")
    sc.add_argument("--preset", choices=["fast", "paper"], default="fast")
    sc.add_argument("--jacobians", choices=["mesh", "fitted"],
                    help="J_φi in the distortion: the meshes' exact per-face Jacobians or the fitted maps' "
                         "(default: the preset's)")
    sc.add_argument("--budget", type=float, default=240.0, help="seconds for the g_i (default 240)")
    sc.add_argument("--steps", type=int, help="exact number of steps (reproducible; overrides --budget)")
    sc.add_argument("--shapes-per-step", type=int, help="shapes drawn per step, all their pairs used (default 4)")
    sc.add_argument("--h-hidden", type=int, help="width of each h_i (default 128, the paper's)")
    sc.add_argument("--h-layers", type=int, help="hidden layers of each h_i (default 4, the paper's)")
    sc.add_argument("--samples", type=int, default=50_000, help="surface samples per pair for the figures")
    sc.add_argument("--fit-budget", type=float, default=20.0, help="seconds per surface fit when given meshes")
    sc.add_argument("--baseline", choices=["pairwise", "proxy", "none"], default="pairwise",
                    help="independent pairwise maps composed around the cycles (default), proxy rotations only, "
                         "or none (the proxy is measured with pairwise too)")
    sc.add_argument("--baseline-budget", type=float,
                    help="seconds per pairwise baseline map (default: --budget split over the k(k-1) pairs)")
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--no-preview", action="store_true", help="skip collection.png")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_collection)
    add_report_option(sc)
    return sc
