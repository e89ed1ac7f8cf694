"""``neuralatlas atlas`` and ``neuralatlas atlas-eval``: joint surface atlases from the command line."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

__all__ = ["register", "cmd_atlas", "cmd_atlas_eval"]


def _outputs_dir(out: Path) -> Path:
    stem = out.name[: -len(".npz")] if out.name.endswith(".npz") else out.stem
    return out.with_name(stem + "_meshes")


def write_atlas_outputs(atlas, directory: Path, *, texture_path: str | None = None, resolution: int = 128,
                        threshold: float = 0.2, pictures: bool = True) -> dict:
    """Per-shape textured OBJs of the thresholded domain and the density/shape PNGs in ``directory``."""
    from ..atlas.mesh import atlas_meshes, checkerboard, render_density, render_shapes, write_textured_obj

    directory.mkdir(parents=True, exist_ok=True)
    if texture_path:
        from PIL import Image

        from ..errors import NeuralAtlasError

        try:
            import numpy as np

            tex = np.asarray(Image.open(texture_path).convert("RGB"))
        except (OSError, ValueError) as exc:
            raise NeuralAtlasError(f"{texture_path}: cannot read the texture image ({exc})") from None
    else:
        tex = checkerboard()
    meshes = atlas_meshes(atlas, resolution=resolution, threshold=threshold)
    doc = {"meshes": [write_textured_obj(directory / f"{m.name}.obj", m, tex)["obj"] for m in meshes]}
    if pictures:
        doc["density_png"] = str(render_density(atlas, directory / "density.png", texture=tex, meshes=meshes))
        doc["shapes_png"] = str(render_shapes(meshes, directory / "shapes.png", texture=tex))
    return doc


def cmd_atlas(args: argparse.Namespace) -> int:
    from ..atlas.inputs import read_shape
    from ..atlas.train import atlas_config, fit_atlas
    from ..errors import NeuralAtlasError
    from .main import _print_json

    names = [Path(s).stem for s in args.shapes]
    if len(set(names)) != len(names):  # keep the names unique (they name the output meshes)
        names = [f"{k}_{n}" for k, n in enumerate(names)]
    shapes = [read_shape(p, name=n) for p, n in zip(args.shapes, names)]
    over = {}
    if args.budget is not None:
        over["budget_s"] = args.budget
    if args.steps is not None:
        over["steps"] = args.steps
    if args.points is not None:
        over["points"] = args.points
        over["components"] = args.points
    cfg = atlas_config(args.preset, args.method, **over)
    if args.budget is None and args.steps is None and len(shapes) > 1:
        cfg.budget_s = cfg.budget_s * min(len(shapes), 3)
    t0 = time.perf_counter()
    if args.distributed:  # torchrun --nproc-per-node N …: shapes sharded over ranks (atlas/distributed.py)
        from ..atlas.distributed import fit_atlas_torchrun

        atlas = fit_atlas_torchrun(shapes, cfg, seed=args.seed, command=args.command_line)
        if atlas is None:  # not rank 0: rank 0 writes the outputs
            return 0
    else:
        atlas = fit_atlas(shapes, cfg, seed=args.seed, command=args.command_line)
    out = Path(args.output)
    if not out.name.endswith(".npz"):
        raise NeuralAtlasError(f"{out}: the atlas output must be a .npz file")
    atlas.save(out)
    doc = {"output": str(out), "shapes": [s.name for s in shapes], "preset": cfg.name, "method": cfg.method,
           **atlas.train}
    if atlas.history:
        doc["final_losses"] = atlas.history[-1]
    if not args.no_mesh:
        doc.update(write_atlas_outputs(atlas, _outputs_dir(out), texture_path=args.texture,
                                       resolution=args.mesh_resolution, threshold=args.threshold))
    if args.report:
        from ..atlas.report import add_surface_atlas_sections
        from ..viz.report import Report

        rep = Report(f"surface atlas: {', '.join(names)}", command=args.command_line,
                     parameters={"preset": cfg.name, "method": cfg.method, "seed": args.seed,
                                 "budget_s": cfg.budget_s, "steps": cfg.steps})
        add_surface_atlas_sections(rep, atlas, mesh=not args.no_mesh)
        doc["report"] = str(rep.write(args.report))
    doc["total_seconds"] = round(time.perf_counter() - t0, 3)
    if args.json:
        _print_json(doc)
    else:
        print(f"atlas of {len(shapes)} shape(s) → {out} ({doc['steps']} steps, {doc['seconds']:.1f} s, "
              f"{cfg.name}/{cfg.method})")
        for k in ("meshes", "density_png", "shapes_png", "report"):
            if k in doc:
                print(f"  {k}: {doc[k]}")
    return 0


def cmd_atlas_eval(args: argparse.Namespace) -> int:
    from ..atlas.evaluate import evaluate_atlas
    from ..atlas.result import SurfaceAtlas
    from .main import _print_json

    atlas = SurfaceAtlas.load(args.atlas)
    doc = evaluate_atlas(atlas, points=args.points, keypoints=args.keypoints, seed=args.seed)
    if args.json:
        _print_json(doc)
        return 0
    print(f"{args.atlas}: {atlas.n_shapes} shape(s), units ×1e-2 (paper SHREC, full method, in brackets)")
    for k in ("chamfer", "emd", "normal_chamfer", "normal_emd", "correspondence_l2"):
        v = doc.get(k)
        print(f"  {k:18s} {'-' if v is None else f'{v:.3f}':>8s}   [{doc['paper_shrec'][k]}]")
    print(f"  {'chamfer_squared':18s} {doc['chamfer_squared']:8.3f}   (Eq. 6)")
    for r in doc["per_shape"]:
        print(f"  {r['shape']:18s} chamfer {r['chamfer']:.3f}  emd {r.get('emd', float('nan')):.3f}  "
              f"floor chamfer {r['floor']['chamfer']:.3f}")
    return 0


def register(sub, common) -> None:
    """Add the ``atlas`` and ``atlas-eval`` sub-commands to ``sub`` (argparse subparsers)."""
    from ..atlas.train import METHODS, PRESETS

    sa = sub.add_parser("atlas", parents=[common], help="learn a joint surface atlas of one shape or a collection",
                        description="Learn a 2D domain (a mixture of Gaussians), parametrisations φ and chart maps "
                                    "ψ for meshes of any topology or oriented point clouds (.xyz/.ply/.npz with "
                                    "normals); writes the atlas .npz and, next to it, textured OBJs and PNGs.")
    sa.add_argument("shapes", nargs="+", metavar="SHAPE", help="meshes or oriented point clouds")
    sa.add_argument("-o", "--output", required=True, help="output atlas .npz")
    sa.add_argument("--preset", choices=list(PRESETS), default="fast")
    sa.add_argument("--method", choices=list(METHODS), default="full",
                    help="full method, an ablation row of Table 1, or a baseline (default full)")
    sa.add_argument("--budget", type=float, help="seconds (default: 600 per shape up to 3 shapes for fast)")
    sa.add_argument("--steps", type=int, help="exact number of steps (reproducible; overrides --budget)")
    sa.add_argument("--points", type=int, help="points per step and mixture components (default: the preset's)")
    sa.add_argument("--seed", type=int, default=0)
    sa.add_argument("--texture", help="image drawn on the shared domain (default: a checkerboard)")
    sa.add_argument("--no-mesh", action="store_true", help="skip the OBJ/PNG outputs")
    sa.add_argument("--mesh-resolution", type=int, default=128, help="grid size for meshing the domain (default 128)")
    sa.add_argument("--threshold", type=float, default=0.2,
                    help="domain = density ≥ THRESHOLD × mean density of P's samples (default 0.2)")
    sa.add_argument("--report", metavar="DIR", help="also write DIR/report.html (pictures, losses, 3D views)")
    sa.add_argument("--distributed", action="store_true",
                    help="one atlas over the processes of a torchrun launch (torchrun --nproc-per-node N): shapes "
                         "sharded over ranks, φ, ψ and the domain shared with DDP (gloo on CPU)")
    sa.add_argument("--json", action="store_true")
    sa.set_defaults(func=cmd_atlas)

    se = sub.add_parser("atlas-eval", parents=[common], help="the paper's metrics of a learned atlas (×1e-2)")
    se.add_argument("atlas", help="atlas .npz from neuralatlas atlas")
    se.add_argument("--keypoints", nargs="+", metavar="FILE", help="one keypoint file per shape, in order (.vts)")
    se.add_argument("--points", type=int, default=2000, help="points per shape (default 2000, the paper's)")
    se.add_argument("--seed", type=int, default=0)
    se.add_argument("--json", action="store_true")
    se.set_defaults(func=cmd_atlas_eval)
