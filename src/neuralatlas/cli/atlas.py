"""``neuralatlas atlas`` and ``neuralatlas atlas-eval``: joint surface atlases from the command line."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from .checks import MAX_RESOLUTION, MAX_STEPS
from .common import (ExportFile, InputFile, OutputDir, OutputFile, OutputTransaction, Progress, add_device_option,
                     add_export_options, add_seed_option, count, deprecated_alias, export_into, finite, positive,
                     print_json, progress_enabled, resolve_device)

__all__ = ["register", "cmd_atlas", "cmd_atlas_eval", "write_atlas_outputs", "ATLAS_PRESETS", "ATLAS_METHODS",
           "ATLAS_CHAMFERS"]

#: the names of neuralatlas.atlas.train.PRESETS, METHODS and atlas.losses.CHAMFER_VARIANTS (spelled out so
#: that building the parser does not import torch; tests/cli/test_cli.py checks they agree)
ATLAS_PRESETS = ("fast", "paper", "fast-warm")
ATLAS_METHODS = ("full", "phi-psi-n-r-p", "phi-n-r-p", "phi-n-r", "phi-n", "phi", "atlasnet-1", "atlasnet-10",
                 "atlasnet2-1", "atlasnet2-10", "dsr-10")
ATLAS_CHAMFERS = ("squared", "sqrt")


def _outputs_dir(out: Path) -> Path:
    stem = out.name[: -len(".npz")] if out.name.endswith(".npz") else out.stem
    return out.with_name(stem + "_meshes")


def read_texture(texture_path: str | None):
    """The ``--texture`` image as an RGB array (a checkerboard without one); one-line error when unreadable."""
    from ..atlas.mesh import checkerboard

    if not texture_path:
        return checkerboard()
    from PIL import Image

    from ..errors import NeuralAtlasError

    try:
        import numpy as np

        with Image.open(texture_path) as im:
            tex = np.asarray(im.convert("RGB"))
    except Exception as exc:  # PIL raises many kinds for a bad image
        raise NeuralAtlasError(f"{texture_path}: cannot read the texture image ({exc.__class__.__name__})") from None
    if min(tex.shape[:2]) < 2:
        raise NeuralAtlasError(f"{texture_path}: the texture image is smaller than 2 × 2 pixels")
    return tex


def write_atlas_outputs(atlas, directory: Path, *, texture=None, resolution: int = 128,
                        threshold: float = 0.2, pictures: bool = True) -> dict:
    """Per-shape textured OBJs of the thresholded domain and the density/shape PNGs in ``directory``.

    ``texture``: an RGB array, or a path read with :func:`read_texture` (default: a checkerboard).
    """
    from ..atlas.mesh import atlas_meshes, render_density, render_shapes, write_textured_obj

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tex = texture if texture is not None and not isinstance(texture, (str, Path)) else read_texture(texture)
    meshes = atlas_meshes(atlas, resolution=resolution, threshold=threshold)
    doc = {"meshes": [write_textured_obj(directory / f"{m.name}.obj", m, tex)["obj"] for m in meshes]}
    if pictures:
        doc["density_png"] = str(render_density(atlas, directory / "density.png", texture=tex, meshes=meshes))
        doc["shapes_png"] = str(render_shapes(meshes, directory / "shapes.png", texture=tex))
    return doc


def _atlas_rules(args) -> None:
    args.device = resolve_device(args.device)


def cmd_atlas(args: argparse.Namespace) -> int:
    from ..atlas.inputs import read_shape
    from ..atlas.train import atlas_config, fit_atlas

    tex = read_texture(args.texture) if args.texture or not args.no_mesh else None  # bad image: fails before training
    names = [Path(s).stem for s in args.shapes]
    if len(set(names)) != len(names):  # keep the names unique (they name the output meshes)
        names = [f"{k}_{n}" for k, n in enumerate(names)]
    shapes = [read_shape(p, name=n) for p, n in zip(args.shapes, names)]
    over = {}
    if args.budget is not None:
        over["budget_s"] = args.budget
    if args.steps is not None:
        over["steps"] = args.steps
    if args.samples is not None:
        over["points"] = args.samples
        over["components"] = args.samples
    if args.device != "cpu":
        over["device"] = args.device
    if args.chamfer is not None:
        over["chamfer"] = args.chamfer
    cfg = atlas_config(args.preset, args.method, **over)
    clouds = [sh.source for sh in shapes if sh.kind != "mesh"] if cfg.dsr else []
    if clouds:  # DSR's total-area term needs every shape's area: fail before training
        from ..errors import NeuralAtlasError

        raise NeuralAtlasError(f"{clouds[0]}: --method {cfg.method} needs meshes (DSR's total-area term uses "
                               "the surface's area), and this is a point cloud")
    if args.budget is None and args.steps is None and len(shapes) > 1:
        cfg.budget_s = cfg.budget_s * min(len(shapes), 3)
    t0 = time.perf_counter()
    if args.distributed:  # torchrun --nproc-per-node N …: shapes sharded over ranks (atlas/distributed.py)
        from ..atlas.distributed import fit_atlas_torchrun

        atlas = fit_atlas_torchrun(shapes, cfg, seed=args.seed, command=args.command_line)
        if atlas is None:  # not rank 0: rank 0 writes the outputs
            return 0
    else:
        with Progress("atlas", enabled=progress_enabled(args), steps=cfg.steps, budget_s=cfg.budget_s) as bar:
            atlas = fit_atlas(shapes, cfg, seed=args.seed, command=args.command_line, progress=bar.step)
    out = Path(args.output)
    doc = {"output": str(out), "shapes": [s.name for s in shapes], "preset": cfg.name, "method": cfg.method,
           **atlas.train}
    if atlas.history:
        doc["final_losses"] = atlas.history[-1]
    with OutputTransaction() as tx:
        atlas.save(tx.path(out))
        if not args.no_mesh:
            files = write_atlas_outputs(atlas, tx.folder(_outputs_dir(out)), texture=tex,
                                        resolution=args.mesh_resolution, threshold=args.threshold)
            doc.update({k: ([str(tx.final(p)) for p in v] if isinstance(v, list) else str(tx.final(v)))
                        for k, v in files.items()})
        if args.export:
            # the same meshes as the _meshes folder: its --mesh-resolution, and the --texture image when given
            doc["exported"] = export_into(tx, atlas, args.export, checker=args.checker,
                                          resolution=args.mesh_resolution,
                                          texture=tex if (args.texture and tex is not None) else None)
        if args.report:
            from ..atlas.report import add_surface_atlas_sections
            from ..viz.report import Report

            rep = Report(f"surface atlas: {', '.join(names)}", command=args.command_line,
                         parameters={"preset": cfg.name, "method": cfg.method, "seed": args.seed,
                                     "budget_s": cfg.budget_s, "steps": cfg.steps})
            add_surface_atlas_sections(rep, atlas, mesh=not args.no_mesh)
            doc["report"] = str(tx.final(rep.write(tx.folder(args.report))))
    doc["total_seconds"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print_json(doc)
    else:
        print(f"atlas of {len(shapes)} shape(s) → {out} ({doc['steps']} steps, {doc['seconds']:.1f} s, "
              f"{cfg.name}/{cfg.method})")
        for k, label in (("meshes", "meshes"), ("density_png", "density"), ("shapes_png", "shapes"),
                         ("exported", "exported"), ("report", "report")):
            if k in doc:  # the same "  label     path" lines as prepare/fit, not a Python list
                v = doc[k]
                print(f"  {label:9s} {', '.join(map(str, v)) if isinstance(v, (list, tuple)) else v}")
    return 0


def cmd_atlas_eval(args: argparse.Namespace) -> int:
    from ..atlas.evaluate import evaluate_atlas
    from ..atlas.result import SurfaceAtlas

    atlas = SurfaceAtlas.load(args.atlas)
    doc = evaluate_atlas(atlas, points=args.samples, keypoints=args.keypoints, seed=args.seed,
                         device=args.device if args.device != "cpu" else None)
    if args.json:
        print_json(doc)
        return 0
    collection = atlas.n_shapes > 1  # the paper's SHREC figures are for collections only
    print(f"{args.atlas}: {atlas.n_shapes} shape(s), units ×1e-2"
          + (" (paper SHREC, full method, in brackets)" if collection else ""))
    for k in ("chamfer", "emd", "normal_chamfer", "normal_emd", "correspondence_l2", "correspondence_l2_surface"):
        v = doc.get(k)
        paper = doc["paper_shrec"].get(k) if collection else None
        print(f"  {k:26s} {'-' if v is None else f'{v:.3f}':>8s}" + (f"   [{paper}]" if paper is not None else ""))
    if doc.get("lr_swap_fraction") is not None:
        print(f"  {'lr_swap_fraction':26s} {doc['lr_swap_fraction']:8.3f}   (keypoints sent to the wrong side)")
    if doc.get("correspondence_l2_squared") is not None:
        print(f"  {'correspondence_l2_squared':26s} {doc['correspondence_l2_squared']:8.3f}   (mean squared distance)")
    print(f"  {'chamfer_squared':26s} {doc['chamfer_squared']:8.3f}   (Eq. 6)")
    if doc.get("emd_uniform") is not None:
        print(f"  {'emd_uniform':26s} {doc['emd_uniform']:8.3f}   (EMD of area-uniform reconstructed samples)")
    for r in doc["per_shape"]:
        print(f"  {r['shape']:26s} chamfer {r['chamfer']:.3f}  emd {r.get('emd', float('nan')):.3f}  "
              f"floor chamfer {r['floor']['chamfer']:.3f}")
    return 0


def register(sub, common) -> None:
    """Add the ``atlas`` and ``atlas-eval`` sub-commands to ``sub`` (argparse subparsers)."""
    PRESETS, METHODS = ATLAS_PRESETS, ATLAS_METHODS
    sa = sub.add_parser("atlas", parents=[common], help="learn a joint surface atlas of one shape or a collection",
                        description="Learn a 2D domain (a mixture of Gaussians), parametrisations φ and chart maps "
                                    "ψ for meshes of any topology or oriented point clouds (.xyz/.ply/.npz with "
                                    "normals); writes the atlas .npz and, next to it, textured OBJs and PNGs.")
    sa.add_argument("shapes", nargs="+", metavar="SHAPE", help="meshes or oriented point clouds")
    sa.add_argument("-o", "--output", required=True, help="output atlas .npz")
    sa.add_argument("--preset", choices=list(PRESETS), default="fast")
    sa.add_argument("--method", choices=list(METHODS), default="full",
                    help="full method, an ablation row of Table 1, or a baseline (default full)")
    sa.add_argument("--budget", type=positive(), help="seconds (default: 600 per shape up to 3 shapes for fast)")
    sa.add_argument("--steps", type=count(1, MAX_STEPS), help="exact number of steps, 1..1e7 (reproducible; "
                                                             "overrides --budget)")
    sa.add_argument("--samples", type=count(1, 10_000_000),
                    help="points per step and mixture components (default: the preset's)")
    deprecated_alias(sa, "--points", "--samples", "samples", type=count(1, 10_000_000))
    sa.add_argument("--chamfer", choices=list(ATLAS_CHAMFERS),
                    help="reconstruction distance: sqrt = plain nearest-neighbour distances (the released code's; "
                         "fast's default), squared = Eq. 6 (paper's default)")
    add_seed_option(sa)
    add_device_option(sa)
    sa.add_argument("--texture", help="image drawn on the shared domain (default: a checkerboard)")
    sa.add_argument("--no-mesh", action="store_true", help="skip the OBJ/PNG outputs")
    sa.add_argument("--mesh-resolution", type=count(2, MAX_RESOLUTION), default=128,
                    help="grid size for meshing the domain, 2..8192 (default 128); for AtlasNet's unit squares, "
                         "of the texture they tile")
    sa.add_argument("--threshold", type=finite(0.0, 1e6), default=0.2,
                    help="domain = density ≥ THRESHOLD × mean density of P's samples (default 0.2)")
    sa.add_argument("--report", metavar="DIR", help="also write DIR/report.html (pictures, losses, 3D views)")
    sa.add_argument("--distributed", action="store_true",
                    help="one atlas over the processes of a torchrun launch (torchrun --nproc-per-node N): shapes "
                         "sharded over ranks, φ, ψ and the domain shared with DDP (gloo on CPU)")
    sa.add_argument("--json", action="store_true")
    add_export_options(sa)
    sa.set_defaults(func=cmd_atlas, checks=[
        InputFile("shapes", "SHAPE"), InputFile("texture"), OutputFile(suffixes=(".npz",)),
        lambda a: setattr(a, "mesh_dir", None if a.no_mesh else str(_outputs_dir(Path(a.output)))),
        OutputDir("mesh_dir", "-o/--output (its _meshes folder)"), ExportFile(), OutputDir("report", "--report", files=("report.html",)),
        _atlas_rules])

    se = sub.add_parser("atlas-eval", parents=[common], help="the paper's metrics of a learned atlas (×1e-2)")
    se.add_argument("atlas", help="atlas .npz from neuralatlas atlas")
    se.add_argument("--keypoints", nargs="+", metavar="FILE", help="one keypoint file per shape, in order (.vts)")
    se.add_argument("--samples", type=count(1, 10_000_000), default=2000,
                    help="points per shape (default 2000, the paper's)")
    deprecated_alias(se, "--points", "--samples", "samples", type=count(1, 10_000_000))
    add_seed_option(se)
    add_device_option(se)
    se.add_argument("--json", action="store_true")
    se.set_defaults(func=cmd_atlas_eval, checks=[InputFile("atlas", "ATLAS"), InputFile("keypoints"), _atlas_rules])
