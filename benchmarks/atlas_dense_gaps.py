"""The dense gaps (:func:`benchmarks.atlas_config_probe.dense_gaps`) of the table's kept atlases.

    .venv/bin/python benchmarks/atlas_dense_gaps.py [--collections teddy ant] [--threads 1]
        [--out benchmarks/results/atlas_dense_gaps.jsonl]

    .venv/bin/python benchmarks/atlas_dense_gaps.py --picture OUT.png ATLAS.npz [ATLAS.npz ...]

No training: for every cell of ``atlas_cells.jsonl`` whose atlas is kept under
``benchmarks/cache/atlas_cells/``, one record (the cell's key and atlas file, commit, machine,
load, the three gap figures) is appended to ``--out``; atlases already measured there are skipped.
``--picture`` draws, for each given atlas, 20 000 samples of its first input shape coloured by their
distance to 200 000 reconstructed points (four views, one row per atlas): where φ's image has gaps.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
from benchmarks.atlas_benchmark import RESULTS, measure_kept_atlases  # noqa: E402
from benchmarks.atlas_config_probe import dense_gaps  # noqa: E402


def gap_picture(paths: list[Path], out: Path, *, n_rec: int = 200_000, n_in: int = 20_000, vmax: float = 6.0) -> Path:
    """One row per atlas: shape 0's input samples coloured by their distance (×10⁻²) to the reconstruction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy.spatial import cKDTree

    from neuralatlas.atlas.result import SurfaceAtlas

    views = [(10, -90, "front"), (10, 0, "side"), (10, 90, "back"), (80, -90, "top")]
    fig = plt.figure(figsize=(12, 3.0 * len(paths)))
    for r, path in enumerate(paths):
        atlas = SurfaceAtlas.load(path)
        _, _, X, _ = atlas.sample(0, n_rec, seed=7919)
        Y, _ = atlas.shapes[0].sample(n_in, np.random.default_rng(0))
        d = 100 * cKDTree(X).query(Y)[0]
        for c, (el, az, name) in enumerate(views):
            ax = fig.add_subplot(len(paths), len(views), len(views) * r + c + 1, projection="3d")
            sc = ax.scatter(Y[:, 0], Y[:, 1], Y[:, 2], c=d, s=1.2, cmap="magma_r", vmin=0, vmax=vmax, linewidths=0)
            ax.view_init(el, az)
            ax.set_axis_off()
            ax.set_box_aspect(np.ptp(Y, axis=0), zoom=1.5)
            if c == 0:
                label = Path(path).name.replace(".atlas.npz", "").replace("collection__", "").split("__1800s")[0]
                ax.set_title(f"{label.replace('__', ' ')}: mean {d.mean():.2f}", loc="left", fontsize=10)
    fig.subplots_adjust(left=0.0, right=0.88, bottom=0.0, top=0.95, wspace=0.0, hspace=0.08)
    fig.colorbar(sc, cax=fig.add_axes([0.9, 0.2, 0.015, 0.6]), label="distance to the reconstruction (×10⁻²)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=Path, default=RESULTS / "atlas_cells.jsonl")
    ap.add_argument("--collections", nargs="+", default=["teddy", "ant"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS / "atlas_dense_gaps.jsonl")
    ap.add_argument("--picture", type=Path, default=None, metavar="PNG")
    ap.add_argument("atlases", nargs="*", type=Path, help="with --picture: the atlases to draw")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    if a.picture is not None:
        if not a.atlases:
            ap.error("--picture needs at least one atlas file")
        print(gap_picture(a.atlases, a.picture))
        return 0
    measure_kept_atlases(lambda atlas, r: dense_gaps(atlas, seed=r["seed"]), cells=a.cells, out=a.out,
                         collections=a.collections, threads=a.threads,
                         show=("gap_in_to_rec", "gap_rec_to_in", "gap_floor"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
